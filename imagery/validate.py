"""One validation for every value that comes from outside: a config file, a checkpoint's metadata,
a results file, an argument of the API.

A value is checked once, where it enters, and refused in one line that names the field
(``where``, a dotted name such as ``skills[0].epochs``).  The checks of one value
(:func:`integer`, :func:`number`, :func:`boolean`, :func:`choice`; a list of events:
:func:`imagery.events.events_list`)
raise ``error(message)`` (ValueError unless the caller names its own: :class:`ConfigError`,
:class:`~imagery.limits.LimitError`, a function that prefixes the file, ...); :func:`is_integer` and
:func:`is_number` and :func:`same` are the predicates they are made of.  :func:`from_dict` checks a JSON object against a
dataclass: exactly its fields, each by its annotated type, then the dataclass's own
``__post_init__``; configs (:mod:`imagery.config`), a checkpoint's skills, training and
history entries (:mod:`imagery.infant`) are read through it.

A bool is never an integer or a number here (``True == 1`` in Python, not in a file), and no
number is NaN or infinite.  This module imports nothing of the model, so every room may use it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import TYPE_CHECKING, Any, Callable, Collection, TypeGuard, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["ConfigError", "MAX_SHOWN", "show", "is_integer", "is_number", "same", "integer", "number", "boolean", "choice",
           "choice_field", "check_choices", "from_dict"]

T = TypeVar("T", bound="DataclassInstance")
V = TypeVar("V")

#: Longest excerpt of a bad value echoed in an error message.
MAX_SHOWN = 80


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the field."""


def show(value: object) -> str:
    """``repr(value)``, cut to :data:`MAX_SHOWN` characters (a 10 MB bad key is not echoed in full)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def _bounds(low: float | None, high: float | None, note: str) -> str:
    if low is not None and high is not None:
        return f" >= {low} and <= {high}{note}"
    if low is not None:
        return f" >= {low}{note}"
    return f" <= {high}{note}" if high is not None else ""


#: What the checks raise: an exception class, or a function of the message that makes one.
Error = Callable[[str], Exception]


def is_integer(value: object, low: int | None = None, high: int | None = None) -> TypeGuard[int]:
    """Whether ``value`` is an int (not a bool) within [``low``, ``high``] (either end may be None)."""
    return (not isinstance(value, bool) and isinstance(value, int)
            and (low is None or value >= low) and (high is None or value <= high))


def same(value: Any, expected: Any) -> bool:
    """``value == expected`` with the same types throughout (``True`` is not 1, nor 4.0 the integer 4),
    item by item in a tuple or list."""
    if isinstance(expected, (tuple, list)):
        return (type(value) is type(expected) and len(value) == len(expected)
                and all(same(a, b) for a, b in zip(value, expected)))
    return type(value) is type(expected) and value == expected


def integer(value: object, where: str, low: int | None = None, high: int | None = None, error: Error = ValueError,
            note: str = "") -> int:
    """``value`` if it is an int (not a bool) within [``low``, ``high``] (either end may be None);
    ``note`` says where a bound comes from (`` (imagery.limits)``)."""
    if not is_integer(value, low, high):
        raise error(f"{where} must be an integer{_bounds(low, high, note)}, got {show(value)}")
    return value


def is_number(value: object, low: float | None = None, high: float | None = None) -> TypeGuard[int | float]:
    """Whether ``value`` is a finite int or float (not a bool) within [``low``, ``high``]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer beyond float range
        return False
    return finite and (low is None or value >= low) and (high is None or value <= high)


def number(value: object, where: str, low: float | None = None, high: float | None = None, error: Error = ValueError,
           note: str = "") -> float:
    """``value`` as a float if it is a finite int or float (not a bool) within [``low``, ``high``]."""
    if not is_number(value, low, high):
        raise error(f"{where} must be a finite number{_bounds(low, high, note)}, got {show(value)}")
    return float(value)


def boolean(value: object, where: str, error: Error = ValueError) -> bool:
    """``value`` if it is true or false (not 0 or 1, not "yes")."""
    if not isinstance(value, bool):
        raise error(f"{where} must be true or false, got {show(value)}")
    return value


def choice(value: object, choices: Collection[V], where: str, error: Error = ValueError, unit: str = "") -> V:
    """``value`` if it is one of ``choices`` and of its type (``True`` is not the choice 1, nor 4.0 the choice 4)."""
    if not any(same(value, c) for c in choices):
        raise error(f"{where} must be one of {', '.join(map(str, choices))}{unit}, got {show(value)}")
    return typing.cast(V, value)  # one of the choices, of its type


def choice_field(default: V, choices: tuple[V, ...]) -> V:
    """A config field that takes one of ``choices`` (a named reading): its default and its choices,
    defined once, beside the field's meaning (its ``#:`` comment); :func:`check_choices` reads them."""
    if not any(same(default, c) for c in choices):
        raise TypeError(f"the default {default!r} is not one of {choices}")
    return dataclasses.field(default=default, metadata={"choices": choices})


def check_choices(config: Any, owner: str) -> None:
    """Every :func:`choice_field` of dataclass ``config`` holds one of its choices, or
    :class:`ConfigError` naming ``owner.field``."""
    for f in dataclasses.fields(config):
        if "choices" in f.metadata:
            choice(getattr(config, f.name), f.metadata["choices"], f"{owner}.{f.name}" if owner else f.name, ConfigError)


def _convert(tp: Any, value: Any, where: str, complete: bool = False) -> Any:
    """``value`` read as type ``tp`` (a dataclass, a union, a tuple, float, int, bool or str); ``complete``:
    a dataclass within must hold every field (:func:`from_dict`)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table of options, got {show(value)}")
        return from_dict(tp, value, where, complete)  # type: ignore[arg-type]  # a field's type: a class
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in typing.get_args(tp):
            if option is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(option, value, where, complete)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {show(value)}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]", complete) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]", complete) for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:  # no option of the model means anything at NaN or infinity
        return number(value, where, error=ConfigError)
    if tp is int:
        return integer(value, where, error=ConfigError)
    if tp is bool:
        return boolean(value, where, error=ConfigError)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {show(value)}")
        return value
    return value


def from_dict(cls: type[T], data: object, where: str = "", complete: bool = False) -> T:
    """Build dataclass ``cls`` from ``data``; unknown, mistyped or invalid fields raise :class:`ConfigError`
    naming the dotted field.  A config may leave fields out (their defaults); a record (``complete``:
    a checkpoint's entry or config, written whole) must hold every field, in every dataclass within, so
    that a file never takes a default it was not written with.  A class with a static ``migrate(data,
    where)`` (:class:`~imagery.config.InfantConfig`: :func:`imagery.retired.migrate`) reads ``data``
    through it first."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__} must be a table of options, got {show(data)}")
    migrate = getattr(cls, "migrate", None)  # a config class that had fields earlier versions wrote
    if migrate is not None:
        data = migrate(data, where)
    unknown = sorted(set(data) - names, key=str)
    if unknown:
        name = str(unknown[0])
        name = name if len(name) <= MAX_SHOWN else name[: MAX_SHOWN - 3] + "..."  # never echo a huge key in full
        raise ConfigError(f"unknown option {prefix}{name} (valid: {', '.join(sorted(names))})")
    missing = sorted(names - set(data)) if complete else []
    if missing:
        raise ConfigError(f"{where or cls.__name__} lacks {', '.join(missing)}")
    values = {name: _convert(hints[name], value, prefix + name, complete) for name, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError, ArithmeticError) as error:
        text = str(error)
        first = text.split(" ", 1)[0]
        if first in names:  # the class's own check, naming its field
            raise ConfigError(f"{prefix}{text}" if prefix else f"{cls.__name__}.{text}") from None
        if isinstance(error, ConfigError) and not first.startswith(f"{cls.__name__}."):
            raise  # named in full by the class (``development.epochs``)
        raise ConfigError(f"{where or cls.__name__}: {text}") from None
