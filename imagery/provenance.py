"""Where a result was computed: the versions and the CPU kernels that decide its last bits.

torch picks its CPU kernels at run time by the processor's instruction set
(``torch.backends.cpu.get_cpu_capability()``: AVX512, AVX2, DEFAULT, ...), and
vectorised reductions and transcendental functions round differently in each.  So
an infant is reproduced **bit for bit** only on the same build (torch, numpy,
pymunk, the physics backend) and the same kind of CPU; elsewhere the same seed
gives the same skills and events, with parameters equal within a tolerance
(:data:`RTOL`, measured below), and population results within their intervals.

Every checkpoint (its ``machine`` metadata) and every run folder's results file
(``machine``) records :func:`machine`, so a reader can tell which case applies
(:func:`same_build`).

Measured on one 14-month infant (``tests/test_shipped.py``): between AVX512 and
AVX2, 118 of 350 DMP parameters differ, by at most 5.3e-6 relative; between AVX2
and ``ATEN_CPU_CAPABILITY=default``, 264, by at most 2.6e-5.  Skills, events,
competences and the maps' read-outs to 4 decimals are identical in all three.  Since
the rake slides on the table, AVX512 against ``default``: the DMP parameters
within 1.7e-5 relative, C1, C2 and C4 equal, and 7 of C3's 26,600 prototype entries
(in what three units saw after a movement) off by up to 1.0e-3, which is 3 % of the
entry but 2.3e-5 of the map's largest entry (44.5): hence :func:`tolerance`.
"""

from __future__ import annotations

import platform
from typing import Any

__all__ = ["RTOL", "ATOL", "tolerance", "machine", "same_build", "BUILD_KEYS"]

#: Relative tolerance on a float tensor reproduced on another CPU or build (40x the
#: largest difference measured between CPU capabilities, module docstring).
RTOL = 1e-3
#: Absolute tolerance, for entries near zero (SOM prototypes of ~1e-5 differ by ~2e-8).
ATOL = 1e-6


def tolerance(want: Any) -> tuple[float, float]:
    """(rtol, atol) within which a float tensor ``want`` is reproduced on another CPU or build:
    :data:`RTOL` of each entry or of the tensor's largest entry, and :data:`ATOL` at least (an
    entry near zero of a map whose entries reach tens is judged against the map's scale)."""
    return RTOL, (max(ATOL, RTOL * float(want.abs().max())) if want.numel() else ATOL)


#: The entries of :func:`machine` that must agree for results to be bit for bit.
BUILD_KEYS = ("imagery", "torch", "numpy", "pymunk", "physics", "machine", "system", "cpu_capability")


def machine() -> dict[str, str]:
    """This process's build and CPU: package versions, platform, torch's CPU capability, physics backend."""
    import numpy
    import pymunk
    import torch

    from . import __version__
    from .world.stepping import COMPILED

    return {
        "imagery": __version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "pymunk": pymunk.version,
        "python": platform.python_version(),
        "system": platform.system(),
        "machine": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "physics": "compiled" if COMPILED else "reference",
    }


def same_build(a: dict, b: dict) -> bool:
    """Whether two :func:`machine` records promise bit-identical results (every :data:`BUILD_KEYS` entry equal)."""
    return all(a.get(key) is not None and a.get(key) == b.get(key) for key in BUILD_KEYS)
