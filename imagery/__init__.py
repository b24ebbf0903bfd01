"""imagery: a simulated iCub infant that learns, through play, to use a rake.

The model (MODEL.md) in rooms, data flowing one way:
body (arm + rake, forward kinematics) -> world (table physics) -> vision (camera, PC)
-> events (what is interesting) -> motor (DMPs, PI^BB) -> brain (C1..C4)
-> development (stage A) -> sequencing (stage B) -> experiment (simulations 1 and 2).
"""

from .body import JOINT_NAMES, RAKE, Arm
from .events import EVENTS, EventConfig
from .infant import Infant
from .motor import DMP, PIBB, PIBBConfig
from .vision import Camera, CameraConfig
from .world import POSTURES, Rollout, Table, TableConfig

__version__ = "0.1.0"

__all__ = [
    "Arm", "JOINT_NAMES", "RAKE",
    "Table", "TableConfig", "Rollout", "POSTURES",
    "Camera", "CameraConfig",
    "EVENTS", "EventConfig",
    "DMP", "PIBB", "PIBBConfig",
    "Infant",
]
