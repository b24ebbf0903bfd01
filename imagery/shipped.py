"""The shipped checkpoints: one developed infant per age, for notebooks and quick looks.

The package ships ``infant-{age}m.safetensors`` for the ages 14,
16, 18, 20 and 22 months (2 to 6 IM detectors): each is an
:class:`~imagery.infant.Infant` with the default
:class:`~imagery.config.InfantConfig` and seed 0, after stage A (play) and no
stage B training.  They are regenerated, bit for bit, by::

    python -m imagery.shipped [FOLDER]

(``FOLDER`` defaults to :data:`FOLDER`), or from Python with :func:`regenerate`.
They live in the repository's top-level ``checkpoints/`` and are installed as package
data, ``imagery/checkpoints/`` (setup.py maps the one onto the other), so :func:`path`
finds them after a plain ``pip install .`` as after an editable install or from a
clone (then :data:`FOLDER` is the repository's ``checkpoints/``, where regenerating
writes them).
Development runs with one torch thread, so the result does not depend on the
machine's core count.
Regenerate them whenever a change to the model changes what an infant learns
(``tests/test_shipped.py`` says when: it re-develops the 14-month infant and
compares it with the shipped file, tensor by tensor).

>>> from imagery import shipped
>>> from imagery.infant import Infant
>>> infant = Infant.load(shipped.path(22))
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Iterable

import torch

from .config import AGES, InfantConfig, check_age

__all__ = ["AGES", "SEED", "FOLDER", "path", "regenerate", "main"]

#: The seed of every shipped infant.
SEED = 0
_PACKAGE = Path(__file__).resolve().parent
#: Where the shipped infants are: the installed package's ``checkpoints/`` (package data) or,
#: in a clone and an editable install, the repository's top-level ``checkpoints/``.
#:
#: :meta hide-value:
FOLDER = _PACKAGE / "checkpoints" if (_PACKAGE / "checkpoints").is_dir() else _PACKAGE.parent / "checkpoints"


def _age(age: object) -> int:
    return check_age(age)


def path(age: int, folder: str | Path | None = None) -> Path:
    """Path of the shipped checkpoint of the ``age``-month infant (in ``folder``, default :data:`FOLDER`)."""
    return (FOLDER if folder is None else Path(folder)) / f"infant-{_age(age)}m.safetensors"


def regenerate(folder: str | Path = FOLDER, seed: int = SEED, ages: Iterable[int] = tuple(AGES),
               progress: Callable[[int, Path], object] | None = None) -> list[Path]:
    """Develop one infant per age (default config, ``seed``) and save it in ``folder``; returns the paths.

    ``progress(age, path)`` is called after each infant is saved.  Each file is
    written atomically (:meth:`Infant.save`), so an interrupted run leaves the
    previous files intact.
    """
    from .infant import Infant

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # reproducible whatever the number of cores (and fastest for these small tensors)
    try:
        paths = []
        for age in ages:
            infant = Infant(_age(age), seed, InfantConfig()).develop()
            paths.append(infant.save(path(age, folder)))
            if progress is not None:
                progress(age, paths[-1])
        return paths
    finally:
        torch.set_num_threads(threads)


def main(argv: list[str] | None = None) -> int:
    """``python -m imagery.shipped [FOLDER]``: regenerate the shipped checkpoints."""
    import time

    argv = sys.argv[1:] if argv is None else argv
    usage = f"usage: python -m imagery.shipped [FOLDER]\n\nRegenerate the shipped infants (ages {', '.join(map(str, AGES))} months, seed {SEED}) in FOLDER (default {FOLDER})."
    if argv and argv[0] in ("-h", "--help"):
        print(usage)
        return 0
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        print(usage, file=sys.stderr)
        return 2
    folder = Path(argv[0]) if argv else FOLDER
    start = time.perf_counter()

    def report(age: int, written: Path) -> None:
        print(f"{written}  ({time.perf_counter() - start:.1f} s)", flush=True)

    regenerate(folder, progress=report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
