"""The table world, one room per concept (in the style of pytorch_kinematics' small modules):

* :mod:`~imagery.world.frames`: the table frame (chest -> table coordinates), the
  table's configuration and the rake's planar geometry over it;
* :mod:`~imagery.world.physics`: :class:`Table`, the pymunk scenes a batch of joint
  trajectories is rolled out in, and what happened (:class:`Rollout`);
* :mod:`~imagery.world.postures`: the four tool-use situations and the inverse
  kinematics that solved them.

``from imagery.world import ...`` gives every public name of the three.
"""

from .frames import RakeState, TableConfig, head_bar, table_direction, to_table, to_table_frame
from .physics import Rollout, Table
from .postures import POSTURE_HEAD_HEIGHT, POSTURE_TARGETS, POSTURES, place_rake, solve_postures

__all__ = [
    "TableConfig", "RakeState", "to_table", "table_direction", "to_table_frame", "head_bar",
    "Table", "Rollout",
    "POSTURES", "POSTURE_TARGETS", "POSTURE_HEAD_HEIGHT", "place_rake", "solve_postures",
]
