"""What the process's environment chooses, read without importing torch (the CLI checks it
before anything else): ``IMAGERY_PHYSICS``, which physics the table runs
(:data:`imagery.world.stepping.COMPILED`)."""

from __future__ import annotations

import os

__all__ = ["physics_choice", "NOT_BUILT"]

#: The message when ``IMAGERY_PHYSICS=compiled`` finds no compiled loop.
NOT_BUILT = "IMAGERY_PHYSICS=compiled, but imagery.world._stepping was not built (no C compiler at install?)"


def physics_choice() -> str:
    """``IMAGERY_PHYSICS``: '' (unset: the compiled loop where it was built), 'compiled' (required)
    or 'reference' (the numpy and Python physics); anything else raises ValueError."""
    wanted = os.environ.get("IMAGERY_PHYSICS", "")
    if wanted not in ("", "compiled", "reference"):
        raise ValueError(f"IMAGERY_PHYSICS must be 'compiled' or 'reference' (or unset), got {wanted!r}")
    return wanted
