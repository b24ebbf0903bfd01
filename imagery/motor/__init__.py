"""Motor skills: DMPs (Eqs. 7.2-7.5) explored and refined by PI^BB (Eqs. 7.6-7.8)."""

from imagery.motor.dmp import (
    DMP,
    FINAL_PHASE,
    basis_activations,
    basis_centres,
    basis_widths,
    critically_damped,
    fit_dmp,
    forcing_term,
    normalised_basis,
    pack_parameters,
    phase,
    spring_damper_propagators,
    unpack_parameters,
)
from imagery.motor.pibb import PIBB, PIBBConfig, decay_covariance, sample, update, weights_from_costs

__all__ = [
    "DMP",
    "FINAL_PHASE",
    "PIBB",
    "PIBBConfig",
    "basis_activations",
    "basis_centres",
    "basis_widths",
    "critically_damped",
    "decay_covariance",
    "fit_dmp",
    "forcing_term",
    "normalised_basis",
    "pack_parameters",
    "phase",
    "sample",
    "spring_damper_propagators",
    "unpack_parameters",
    "update",
    "weights_from_costs",
]
