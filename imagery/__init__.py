"""imagery: a simulated iCub infant that learns, through play, to use a rake.

The model (docs/model.md) in rooms, data flowing one way:
body (arm + rake, forward kinematics) -> world (table physics) -> vision (camera, PC)
-> events (what is interesting) -> motor (DMPs, PI^BB) -> brain (C1..C4)
-> development (stage A) -> sequencing (stage B) -> experiment (simulations 1 and 2).

The differentiable arm (a skill's DMP parameters to the rake's path, without the
table's physics) is :func:`rake_path`; the Gymnasium task is :mod:`imagery.envs`.
"""

from .body import JOINT_NAMES, RAKE, Arm
from .events import EVENTS, EventConfig
from .infant import Infant
from .motor import DMP, PIBB, PIBBConfig
from .playground import Outcome, Playground, shared_playground
from .rollout import RakePath, rake_path
from .vision import Camera, CameraConfig
from .world import POSTURES, Rollout, Table, TableConfig

__version__ = "0.1.0"

__all__ = [
    "Arm", "JOINT_NAMES", "RAKE",
    "Table", "TableConfig", "Rollout", "POSTURES",
    "Camera", "CameraConfig",
    "EVENTS", "EventConfig",
    "DMP", "PIBB", "PIBBConfig",
    "Playground", "Outcome", "shared_playground",
    "rake_path", "RakePath",
    "Infant",
]
