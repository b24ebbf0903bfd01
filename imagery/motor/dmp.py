"""Discrete dynamic movement primitives in joint space, batched and differentiable.

Formulation of Schaal (2006) / Ijspeert et al. (2013), as written in the seed:

    y'' = alpha_y (beta_y (g - y) - y') + f(x)                              (Eq. 7.2)
    f(x) = sum_i psi_i(x) w_i / sum_i psi_i(x) * x * (g - y0)               (Eq. 7.3)
    psi_i(x) = exp(-h_i (x - c_i)^2)                                         (Eq. 7.4)
    x' = -alpha_x x,  x(0) = 1                                               (Eq. 7.5)

Time is in seconds.  The phase spans the movement (alpha_x = -ln 0.01 / duration, which is
Ijspeert's tau x' = -alpha_x' x with tau = duration).  The transformation system has its
own temporal scaling ``tau`` (Ijspeert et al. 2013):

    tau^2 y'' = alpha_y (beta_y (g - y) - tau y') + f(x)

tau = 1 (the default) is the seed's Eq. 7.2 in plain seconds, whose spring-damper at
alpha_y = 25 /s reaches its goal in about 0.3 s; tau = duration makes it span the movement.

Integration is exact for the linear part: the spring-damper is a constant-coefficient
ODE, so over one step of length dt its state maps through the matrix exponential, with
the forcing held constant over the step at its value at the step's midpoint phase
(second-order accurate in dt, where a left-end hold would lag by dt/2). Unrolling that
linear recurrence turns a whole rollout into one free response plus one
lower-triangular Toeplitz matmul over the forcing, so there is no Python loop over time
steps, samples or joints, and zero weights reproduce the analytic critically damped
solution to rounding error.

The functional core is the free functions; `DMP` holds the options and the
precomputed time grid, basis and propagators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..limits import MAX_DMP_BASIS, MAX_DMP_JOINTS, MAX_DMP_STEPS
from ..validate import integer, number

# Phase value reached at the end of the movement when alpha_x is left to its default.
FINAL_PHASE = 0.01


def _check_positive_float(name: str, value: object) -> None:
    if number(value, name) <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_tensor(name: str, value: object, trailing: tuple[int, ...], expected: str) -> None:
    """Check a floating tensor's trailing shape and finiteness (one reduction per argument)."""
    if not isinstance(value, Tensor) or not value.is_floating_point():
        raise ValueError(f"{name} must be a floating-point torch.Tensor of shape {expected}")
    n = len(trailing)
    if value.dim() < n or tuple(value.shape[value.dim() - n :]) != trailing:
        raise ValueError(f"{name} must have shape {expected}, got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def phase(t: Tensor, alpha_x: float) -> Tensor:
    """Canonical phase x(t) = exp(-alpha_x t), the solution of Eq. 7.5 with x(0) = 1."""
    return torch.exp(-alpha_x * t)


def basis_centres(n_basis: int, alpha_x: float, duration: float) -> Tensor:
    """Centres c_i = x(t_i) for t_i evenly spaced over [0, duration] (float64, descending).

    Spacing the centres evenly in time rather than in phase gives every part of the
    movement the same number of basis functions, although x decays exponentially.
    """
    return phase(torch.linspace(0.0, duration, n_basis, dtype=torch.float64), alpha_x)


def basis_widths(centres: Tensor) -> Tensor:
    """Widths h_i = 1 / (c_{i+1} - c_i)^2, the last one copied from its neighbour.

    With this choice each Gaussian has fallen to exp(-1/4) halfway to its next
    neighbour and to exp(-1) at that neighbour's centre (the convention of DFKI's
    movement_primitives), so the normalised basis has no gaps anywhere in [c_N, c_1].
    """
    h = 1.0 / torch.diff(centres) ** 2
    return torch.cat([h, h[-1:]])


def basis_activations(x: Tensor, centres: Tensor, widths: Tensor) -> Tensor:
    """Gaussian activations psi_i(x) = exp(-h_i (x - c_i)^2), Eq. 7.4: (...,) -> (..., n_basis)."""
    return torch.exp(-widths * (x[..., None] - centres) ** 2)


def normalised_basis(x: Tensor, centres: Tensor, widths: Tensor) -> Tensor:
    """psi_i(x) / sum_j psi_j(x), the shape profile of Eq. 7.3: (...,) -> (..., n_basis)."""
    psi = basis_activations(x, centres, widths)
    return psi / psi.sum(dim=-1, keepdim=True)


def forcing_term(psi_norm: Tensor, x: Tensor, y0: Tensor, goal: Tensor, weights: Tensor) -> Tensor:
    """Forcing term of Eq. 7.3 at T phase values, for all batch elements and joints at once.

    psi_norm (T, n_basis) normalised basis, x (T,) phase, y0 and goal (..., n_joints),
    weights (..., n_joints, n_basis) -> (..., T, n_joints).
    """
    profile = (weights @ psi_norm.T).transpose(-1, -2)
    return profile * x[:, None] * (goal - y0)[..., None, :]


def spring_damper_propagators(
    alpha_y: float, beta_y: float, dt: float, n_steps: int
) -> tuple[Tensor, Tensor]:
    """Exact zero-order-hold discretisation of the linear part of Eq. 7.2, unrolled (float64).

    With e = y - g the state s = (e, y') obeys s' = A s + b f, A = [[0, 1],
    [-alpha_y beta_y, -alpha_y]], b = (0, 1). Holding f constant over each step,
    s_{k+1} = Phi s_k + Gamma f_k with Phi = exp(A dt), Gamma = int_0^dt exp(A u) b du,
    both read off the exponential of the augmented matrix [[A, b], [0, 0]] dt. Starting
    at rest, e_k = free_k e_0 + sum_{j<k} [Phi^(k-1-j) Gamma]_0 f_j.

    Returns free (n_steps + 1,), the position response to e_0, and impulse
    (n_steps, n_steps), the lower-triangular Toeplitz matrix mapping the forcing of
    steps 0..n_steps-1 to positions at steps 1..n_steps.
    """
    aug = torch.zeros(3, 3, dtype=torch.float64)
    aug[0, 1] = 1.0
    aug[1, 0] = -alpha_y * beta_y
    aug[1, 1] = -alpha_y
    aug[1, 2] = 1.0
    k = torch.arange(n_steps + 1, dtype=torch.float64)
    expm = torch.linalg.matrix_exp(aug * (k * dt)[:, None, None])
    phi_k = expm[:, :2, :2]
    gamma = expm[1, :2, 2]
    free = phi_k[:, 0, 0]
    h = (phi_k[:n_steps] @ gamma)[:, 0]
    lag = torch.arange(n_steps)[:, None] - torch.arange(n_steps)[None, :]
    impulse = torch.where(lag >= 0, h[lag.clamp(min=0)], torch.zeros((), dtype=torch.float64))
    return free, impulse


def critically_damped(y0: Tensor, goal: Tensor, t: Tensor, alpha_y: float) -> Tensor:
    """Analytic solution of Eq. 7.2 with f = 0, beta_y = alpha_y / 4, starting at rest.

    y(t) = g + (y0 - g)(1 + (alpha_y / 2) t) exp(-(alpha_y / 2) t);
    y0, goal (..., n_joints), t (T,) -> (..., T, n_joints).
    """
    a = alpha_y / 2.0
    decay = ((1.0 + a * t) * torch.exp(-a * t))[:, None]
    return goal[..., None, :] + (y0 - goal)[..., None, :] * decay


@dataclass(frozen=True)
class DMP:
    """A set of n_joints one-dimensional DMPs sharing one canonical system (Eqs. 7.2-7.5).

    - n_joints: degrees of freedom (7 for the iCub's right arm).
    - n_basis: Gaussian basis functions per joint (>= 2, the widths need a neighbour).
    - duration: movement length in seconds; must be a whole number of steps dt.
    - dt: time step in seconds; rollouts have T = round(duration / dt) + 1 samples.
    - alpha_y: spring-damper gain in 1/s.
    - beta_y: stiffness ratio; None gives alpha_y / 4 (critical damping).
    - alpha_x: phase decay rate in 1/s; None gives -ln(0.01) / duration, so that the
      phase (and with it the forcing) has decayed to x(duration) = 0.01.
    - tau: temporal scaling of the spring-damper in seconds (the module docstring):
      1 is Eq. 7.2 as written; the duration slows it to span the movement.
    """

    n_joints: int = 7
    n_basis: int = 4
    duration: float = 2.0
    dt: float = 0.01
    alpha_y: float = 25.0
    beta_y: float | None = None
    alpha_x: float | None = None
    tau: float = 1.0

    def __post_init__(self) -> None:
        integer(self.n_joints, "n_joints", 1)
        integer(self.n_basis, "n_basis", 2)
        _check_positive_float("duration", self.duration)
        _check_positive_float("dt", self.dt)
        _check_positive_float("alpha_y", self.alpha_y)
        _check_positive_float("tau", self.tau)
        if self.n_joints > MAX_DMP_JOINTS or self.n_basis > MAX_DMP_BASIS:
            raise ValueError(
                f"n_joints must be <= {MAX_DMP_JOINTS} and n_basis <= {MAX_DMP_BASIS}, got {self.n_joints}, {self.n_basis}"
            )
        # Bounded before any allocation: the impulse matrix is n_steps**2 float64.
        steps = self.duration / self.dt
        if steps > MAX_DMP_STEPS + 0.5:
            raise ValueError(
                f"duration / dt = {steps:.6g} steps, at most {MAX_DMP_STEPS} (imagery.limits.MAX_DMP_STEPS: "
                f"the exact integrator's impulse matrix is steps**2 float64); dt must be >= {self.duration / MAX_DMP_STEPS:.3g} s"
            )
        n_steps = round(steps)
        if n_steps < 2 or abs(n_steps * self.dt - self.duration) > 1e-9 * self.duration:
            raise ValueError(
                f"duration ({self.duration}) must be a whole multiple (>= 2) of dt ({self.dt})"
            )
        # Frozen dataclass: resolve the None defaults once, here.
        if self.beta_y is None:
            object.__setattr__(self, "beta_y", self.alpha_y / 4.0)
        if self.alpha_x is None:
            object.__setattr__(self, "alpha_x", -math.log(FINAL_PHASE) / self.duration)
        _check_positive_float("beta_y", self.beta_y)
        _check_positive_float("alpha_x", self.alpha_x)

    @property
    def n_steps(self) -> int:
        """Number of integration steps; a rollout has n_steps + 1 samples."""
        return round(self.duration / self.dt)

    @property
    def n_params(self) -> int:
        """Length of the flat (goal, weights) vector of `pack_parameters`."""
        return self.n_joints * (1 + self.n_basis)

    @cached_property
    def times(self) -> Tensor:
        """Sample times k dt, k = 0..n_steps (float64)."""
        return torch.arange(self.n_steps + 1, dtype=torch.float64) * self.dt

    @cached_property
    def centres(self) -> Tensor:
        return basis_centres(self.n_basis, self.alpha_x, self.duration)  # type: ignore[arg-type]  # a float after __post_init__

    @cached_property
    def widths(self) -> Tensor:
        return basis_widths(self.centres)

    @cached_property
    def _step_forcing_basis(self) -> tuple[Tensor, Tensor]:
        """Phase and normalised basis at each step's midpoint, where the forcing is held."""
        x_mid = phase(self.times[:-1] + 0.5 * self.dt, self.alpha_x)  # type: ignore[arg-type]  # a float after __post_init__
        return x_mid, normalised_basis(x_mid, self.centres, self.widths)

    @cached_property
    def _propagators(self) -> tuple[Tensor, Tensor]:
        # tau^2 y'' = alpha_y (beta_y e - tau y') + f is Eq. 7.2 with gains alpha_y / tau,
        # beta_y / tau and forcing f / tau^2 (rollout divides the forcing).
        return spring_damper_propagators(self.alpha_y / self.tau, self.beta_y / self.tau, self.dt, self.n_steps)  # type: ignore[operator]  # a float after __post_init__

    def rollout(self, y0: Tensor, goal: Tensor, weights: Tensor) -> Tensor:
        """Joint positions of the movement from rest at y0 towards goal (Eqs. 7.2-7.5).

        y0, goal (..., n_joints); weights (..., n_joints, n_basis); the leading shapes
        broadcast together. Returns (..., T, n_joints), T = n_steps + 1, in the inputs'
        dtype and device, with out[..., 0, :] == y0 exactly. Differentiable in all inputs.
        """
        j, b = self.n_joints, self.n_basis
        _check_tensor("y0", y0, (j,), f"(..., {j})")
        _check_tensor("goal", goal, (j,), f"(..., {j})")
        _check_tensor("weights", weights, (j, b), f"(..., {j}, {b})")
        if not (y0.dtype == goal.dtype == weights.dtype):
            raise ValueError(
                f"y0, goal and weights must share one dtype, got {y0.dtype}, {goal.dtype}, {weights.dtype}"
            )
        if not (y0.device == goal.device == weights.device):
            raise ValueError("y0, goal and weights must be on the same device")
        try:
            # numpy's rule is torch's; torch.broadcast_shapes would import sympy (~0.3 s) on first use.
            batch = np.broadcast_shapes(y0.shape[:-1], goal.shape[:-1], weights.shape[:-2])
        except ValueError as err:
            raise ValueError(
                f"leading shapes of y0 {tuple(y0.shape)}, goal {tuple(goal.shape)} and "
                f"weights {tuple(weights.shape)} do not broadcast"
            ) from err
        like: dict[str, Any] = {"dtype": y0.dtype, "device": y0.device}
        y0 = y0.expand(*batch, j)
        goal = goal.expand(*batch, j)
        x_mid, psi_mid = (v.to(**like) for v in self._step_forcing_basis)
        free, impulse = (v.to(**like) for v in self._propagators)
        f = forcing_term(psi_mid, x_mid, y0, goal, weights) / self.tau**2
        rest = (
            goal[..., None, :]
            + (y0 - goal)[..., None, :] * free[1:, None]
            + impulse @ f
        )
        return torch.cat([y0[..., None, :], rest], dim=-2)


def fit_dmp(dmp: DMP, trajectory: Tensor) -> tuple[Tensor, Tensor]:
    """Imitation of a demonstration (the "smart move"): goal and shape weights.

    trajectory (..., T, n_joints) sampled at dmp.dt with T = dmp.n_steps + 1. The goal
    is the last sample. The target forcing, Eq. 7.2 (with ``dmp.tau``) solved for f with velocities and
    accelerations from second-order finite differences, is fitted per joint and basis
    function by locally weighted regression (Schaal 2006):

        w_i = sum_t s_t psi_i(x_t) f_t / sum_t s_t psi_i(x_t) s_t,  s_t = x_t (g - y0).

    A joint with g == y0 (``|g - y0| <= sqrt(machine eps)``) has no forcing at all in this
    formulation (it is scaled by g - y0), so its weights are set to 0 instead of 0 / 0.
    Returns goal (..., n_joints) and weights (..., n_joints, n_basis).
    """
    t_len, j = dmp.n_steps + 1, dmp.n_joints
    _check_tensor("trajectory", trajectory, (t_len, j), f"(..., {t_len}, {j})")
    like: dict[str, Any] = {"dtype": trajectory.dtype, "device": trajectory.device}
    y0, goal = trajectory[..., 0, :], trajectory[..., -1, :]
    yd = torch.gradient(trajectory, spacing=dmp.dt, dim=-2, edge_order=2)[0]
    ydd = torch.gradient(yd, spacing=dmp.dt, dim=-2, edge_order=2)[0]
    tau = dmp.tau
    f_target = tau**2 * ydd - dmp.alpha_y * (dmp.beta_y * (goal[..., None, :] - trajectory) - tau * yd)  # type: ignore[operator]  # a float after __post_init__
    x = phase(dmp.times, dmp.alpha_x)  # type: ignore[arg-type]
    psi = basis_activations(x, dmp.centres, dmp.widths).to(**like)
    x = x.to(**like)
    amplitude = goal - y0
    # Factor (g - y0) out of s so that the guard acts on one number per joint.
    num = (f_target * x[:, None]).transpose(-1, -2) @ psi
    den = (x**2) @ psi
    moving = amplitude.abs() > torch.finfo(trajectory.dtype).eps ** 0.5
    safe = torch.where(moving, amplitude, torch.ones_like(amplitude))
    weights = torch.where(moving[..., None], num / (safe[..., None] * den), torch.zeros_like(num))
    return goal.clone(), weights


def pack_parameters(goal: Tensor, weights: Tensor) -> Tensor:
    """Flat parameter vector (..., n_joints * (1 + n_basis)) = [goal, weights row-major].

    The layout PI^BB explores: goal (..., n_joints), weights (..., n_joints, n_basis).
    """
    if goal.dim() < 1 or weights.dim() < 2 or weights.shape[-2] != goal.shape[-1]:
        raise ValueError(
            f"goal (..., J) and weights (..., J, B) disagree: {tuple(goal.shape)}, {tuple(weights.shape)}"
        )
    return torch.cat([goal, weights.flatten(-2)], dim=-1)


def unpack_parameters(theta: Tensor, n_joints: int, n_basis: int) -> tuple[Tensor, Tensor]:
    """Inverse of `pack_parameters`: (..., n_joints * (1 + n_basis)) -> goal, weights."""
    d = n_joints * (1 + n_basis)
    if theta.dim() < 1 or theta.shape[-1] != d:
        raise ValueError(f"theta must have shape (..., {d}), got {tuple(theta.shape)}")
    goal = theta[..., :n_joints]
    weights = theta[..., n_joints:].unflatten(-1, (n_joints, n_basis))
    return goal, weights
