"""The table world, one room per concept (in the style of pytorch_kinematics' small modules):

* :mod:`~imagery.world.frames`: the table frame (chest -> table coordinates), the
  table's configuration and the rake's planar geometry over it;
* :mod:`~imagery.world.table`: :class:`Table`, which rolls a batch of joint
  trajectories out on the table, and what happened (:class:`Rollout`);
* :mod:`~imagery.world.scene`: a thread's world, the toy and the rake as pymunk
  bodies, reset to a new world at each scene's start;
* :mod:`~imagery.world.sweep`: the rake's sweep over a control step: its sub-steps,
  and the tests of whether it can touch the resting toy;
* :mod:`~imagery.world.stepping`: the stepping loop, in numpy and Python (the
  reference) and compiled (``_stepping.c``; :data:`COMPILED` says which runs);
* :mod:`~imagery.world.postures`: the four tool-use situations and the inverse
  kinematics that solved them.

``from imagery.world import ...`` gives the public names of the frames, the table and
the postures, and :data:`COMPILED`; the scene, the sweep and the stepping loop are
the physics' own rooms, for whoever works on it (docs/extending.md).
"""

from .frames import Hold, RakeState, TableConfig, head_bar, head_frame, table_direction, to_table, to_table_frame
from .postures import POSTURE_HEAD_HEIGHT, POSTURE_TARGETS, POSTURES, place_rake, solve_postures
from .stepping import COMPILED
from .table import Rollout, Table

__all__ = [
    "TableConfig", "Hold", "RakeState", "to_table", "table_direction", "to_table_frame", "head_bar", "head_frame",
    "Table", "Rollout", "COMPILED",
    "POSTURES", "POSTURE_TARGETS", "POSTURE_HEAD_HEIGHT", "place_rake", "solve_postures",
]
