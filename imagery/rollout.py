"""The differentiable arm: from a skill's DMP parameters to the rake's path over the table.

:func:`rake_path` maps a batch of skills (DMP parameters, 35 per skill) and start
postures to the arm's joint path and the rake's planar path, and every step is a
torch operation, so a loss on the path backpropagates to the parameters:

1. the DMP (:meth:`imagery.playground.Playground.trajectories`, exact integration
   of Ijspeert et al.'s system, :class:`imagery.motor.DMP`) gives the joint path;
2. the joints are held inside their limits (``torch.clamp``, as the physics does:
   an infant's arm stops at its joint limits; the gradient of a joint past a limit
   is 0 there, ``clamp=False`` keeps it);
3. forward kinematics (:meth:`imagery.body.Arm.forward_kinematics`, the
   :class:`~imagery.body.FoldedChain` built from pytorch-kinematics' chain of the
   official iCub model; :meth:`~imagery.body.Arm.reference_forward_kinematics`,
   pytorch-kinematics itself, gives the same poses to 1e-6 and is also
   differentiable, some 20 times slower) places the rake's head;
4. :meth:`imagery.world.Table.rake_state` projects it on the table: the head bar's
   centre ``(u, v)``, the handle's direction, the head's and the whole rake's
   lowest points above the table.

What is *not* in it: the table's physics (:mod:`imagery.world`, pymunk). The toy,
the contacts and the solid table (a movement stops where the rake would go into
it) exist only in :meth:`Playground.perform <imagery.playground.Playground.perform>`,
which is not differentiable. A loss that should respect the table can penalise
``path.lowest`` below ``-TableConfig.table_tolerance``.

>>> import torch
>>> from imagery.rollout import rake_path
>>> from imagery.playground import shared_playground
>>> pg = shared_playground()  # goals read as the infants read them
>>> theta = torch.zeros(1, 35, requires_grad=True)
>>> path = rake_path(theta, pg.posture(4)[None], pg)
>>> path.pose[:, -1, :2].sum().backward()   # theta.grad is now (1, 35)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .limits import check_batch
from .playground import N_JOINTS, N_PARAMS, Playground, check_tensor, shared_playground

__all__ = ["RakePath", "rake_path"]


@dataclass
class RakePath:
    """A batch of rollouts through the differentiable arm (B skills, T time steps)."""

    q: torch.Tensor  # (B, T, 7) joint path (radians), inside the limits unless clamp=False
    pose: torch.Tensor  # (B, T, 3) head-bar centre (u, v) in metres and handle direction (rad)
    head_height: torch.Tensor  # (B, T) lowest point of the head bar above the table (m)
    lowest: torch.Tensor  # (B, T) lowest point of the whole rake above the table (m)

    @property
    def end(self) -> torch.Tensor:
        """(B, 3) where the rake's head ends: ``pose[:, -1]``."""
        return self.pose[:, -1]


def rake_path(theta: torch.Tensor, start: torch.Tensor, playground: Playground | None = None, clamp: bool = True) -> RakePath:
    """The joint path and rake path of skills ``theta`` (B, 35) from postures ``start`` (B, 7).

    ``theta`` is a skill's parameters as the infant holds them (7 goals, then 4
    shape weights per joint; the goals read as ``playground.goals`` says, offsets
    from ``start`` for the default infant). ``playground`` defaults to the default
    infant's (:func:`~imagery.playground.shared_playground`).
    A single skill (35,) and posture (7,) broadcast against each other. float32 or
    float64; the result has ``theta``'s dtype and keeps its autograd graph.
    """
    pg = playground if playground is not None else shared_playground()
    check_tensor("rake_path", "theta", theta, N_PARAMS, single=True)
    check_tensor("rake_path", "start", start, N_JOINTS, single=True)
    theta, start = theta.reshape(-1, N_PARAMS), start.reshape(-1, N_JOINTS).to(theta.dtype)
    if len(theta) != len(start) and 1 not in (len(theta), len(start)):
        raise ValueError(f"rake_path: theta's batch ({len(theta)}) and start's batch ({len(start)}) differ")
    n = max(len(theta), len(start))
    # Refused, not chunked: the result keeps its autograd graph, which grows with the batch
    # whichever way it is computed.  No camera here (resolution 0 in the estimate).
    check_batch("rake_path", n, 0)
    theta, start = theta.expand(n, N_PARAMS), start.expand(n, N_JOINTS)
    q = pg.trajectories(theta, start)
    if not bool(q.isfinite().all()):  # finite but huge parameters overflow in the DMP: say so of theta, not of q
        raise ValueError("rake_path: theta makes the movement overflow (NaN or infinite joint angles on its path); "
                         "a skill's parameters are goals of a few rad and shape weights of a few hundred")
    if clamp:
        q = pg.arm.clamp(q)
    state = pg.table.rake_state(q)
    return RakePath(q, state.pose, state.head_height, state.lowest)
