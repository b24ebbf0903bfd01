"""The body: the iCub's right arm holding a rake, with batched forward kinematics.

The kinematics are never typed by hand. :func:`compose_urdf` reads the official
iCub description shipped by ``icub-models`` (``iCubGazeboV2_7``), keeps the
serial chain ``chest`` -> ``r_hand`` (the seven arm joints of MODEL.md), and
adds the rake as two fixed links on the hand:

* ``rake_handle``: a green cylinder of :data:`RAKE.handle_length` along the
  hand's ``-x`` axis (the fist holds the handle so that it points forward when
  the forearm does);
* ``rake_head``: a green bar of :data:`RAKE.head_width` at the end of the
  handle, perpendicular to it, along the hand's ``z`` axis (a T).

The composed description is committed as ``urdf/icub_right_arm_rake.urdf``;
``python -m imagery.body`` regenerates it and a test checks the committed file
equals a fresh generation.  :class:`Arm` runs forward kinematics on it through
``pytorch-kinematics``: batched over any leading shape, differentiable,
float32 or float64, in the frame of the ``chest`` link.

The chest frame of this model: ``x`` points to the robot's left, ``y`` up,
``z`` forward.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from xml.dom import minidom

import numpy as np
import torch

__all__ = ["Arm", "RAKE", "RakeGeometry", "JOINT_NAMES", "URDF_PATH", "compose_urdf"]

#: The seven joints of the right arm, in the order of every ``q`` of this package.
JOINT_NAMES = (
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "r_wrist_prosup",
    "r_wrist_pitch",
    "r_wrist_yaw",
)
ICUB_MODEL = "iCubGazeboV2_7"
ROOT_LINK = "chest"
HAND_LINK = "r_hand"
# ``imagery/urdf`` links to the repository's ``urdf/`` folder, so the description
# travels inside the installed package too.
URDF_PATH = Path(__file__).resolve().parent / "urdf" / "icub_right_arm_rake.urdf"


@dataclass(frozen=True)
class RakeGeometry:
    """The rake held in the right hand (metres)."""

    handle_length: float = 0.28
    handle_radius: float = 0.008
    head_width: float = 0.20
    head_radius: float = 0.01
    colour: tuple[float, float, float, float] = (0.1, 0.7, 0.1, 1.0)


RAKE = RakeGeometry()


def _official_urdf():
    import icub_models
    import yourdfpy

    path = icub_models.get_model_file(ICUB_MODEL)
    # The official file carries Gazebo <sensor> tags yourdfpy does not model; it
    # says so once per tag, which is noise for our users.
    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    return yourdfpy.URDF.load(
        str(path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
    )


def _chain(robot, root: str, tip: str):
    """Links and joints on the path root -> tip of a yourdfpy robot."""
    by_child = {j.child: j for j in robot.joints}
    joints = []
    link = tip
    while link != root:
        joint = by_child[link]
        joints.append(joint)
        link = joint.parent
    joints.reverse()
    names = [root] + [j.child for j in joints]
    links = {lk.name: lk for lk in robot.links}
    return [links[n] for n in names], joints


def compose_urdf() -> str:
    """The project's robot description: the official right arm plus the rake, as URDF text.

    Deterministic: the same ``icub-models`` release gives the same text.
    """
    import yourdfpy
    from yourdfpy import Box, Color, Cylinder, Geometry, Joint, Link, Material, Robot, Visual

    official = _official_urdf().robot
    links, joints = _chain(official, ROOT_LINK, HAND_LINK)
    green = Material(name="rake_green", color=Color(rgba=np.array(RAKE.colour)))

    def pose(rotation: np.ndarray, xyz) -> np.ndarray:
        transform = np.eye(4)
        transform[:3, :3] = rotation
        transform[:3, 3] = xyz
        return transform

    # Handle frame: x along the handle (the hand's -x), z along the head (the hand's z).
    handle_in_hand = pose(np.diag([-1.0, -1.0, 1.0]), [0.0, 0.0, 0.0])
    handle_visual = Visual(
        # A URDF cylinder lies along its z: turn it onto the handle's x.
        origin=pose(np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float), [RAKE.handle_length / 2, 0, 0]),
        geometry=Geometry(cylinder=Cylinder(radius=RAKE.handle_radius, length=RAKE.handle_length)),
        material=green,
    )
    head_visual = Visual(
        origin=np.eye(4),
        geometry=Geometry(box=Box(size=np.array([2 * RAKE.head_radius, 2 * RAKE.head_radius, RAKE.head_width]))),
        material=green,
    )
    rake_links = [
        Link(name="rake_handle", visuals=[handle_visual]),
        Link(name="rake_head", visuals=[head_visual]),
    ]
    rake_joints = [
        Joint(name="rake_grip", type="fixed", parent=HAND_LINK, child="rake_handle", origin=handle_in_hand),
        Joint(
            name="rake_handle_to_head",
            type="fixed",
            parent="rake_handle",
            child="rake_head",
            origin=pose(np.eye(3), [RAKE.handle_length, 0.0, 0.0]),
        ),
    ]
    robot = Robot(
        name="icub_right_arm_rake",
        links=links + rake_links,
        joints=joints + rake_joints,
        materials=[green],
    )
    flat = yourdfpy.URDF(robot=robot, build_scene_graph=False, load_meshes=False).write_xml_string()
    header = f"<!-- Generated by imagery.body.compose_urdf from icub-models {ICUB_MODEL}; do not edit. -->"
    pretty = minidom.parseString(flat).toprettyxml(indent="  ")
    return pretty.replace("<?xml version=\"1.0\" ?>", "<?xml version=\"1.0\"?>\n" + header, 1)


def write_urdf(path: Path = URDF_PATH) -> Path:
    """Regenerate the committed description (``python -m imagery.body``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(compose_urdf())
    return path


class Arm:
    """The iCub right arm with the rake: joint names, limits and batched forward kinematics.

    ``Arm()`` reads ``urdf/icub_right_arm_rake.urdf``.  Valid ``link`` names are the
    links of the chain ``chest`` -> ``rake_head`` (:attr:`link_names`).
    """

    joint_names: tuple[str, ...] = JOINT_NAMES

    def __init__(self, urdf_path: str | Path = URDF_PATH, device: str | torch.device = "cpu"):
        self.urdf_path = Path(urdf_path)
        self._urdf = self.urdf_path.read_bytes()
        self.device = torch.device(device)
        chain = self._serial_chain("rake_head")
        if tuple(chain.get_joint_parameter_names()) != JOINT_NAMES:
            raise ValueError(f"{self.urdf_path}: expected joints {JOINT_NAMES}, found {chain.get_joint_parameter_names()}")
        self.link_names = tuple(chain.get_frame_names(exclude_fixed=False))
        lower, upper = chain.get_joint_limits()
        self.lower = torch.tensor(lower, dtype=torch.float64, device=self.device)
        self.upper = torch.tensor(upper, dtype=torch.float64, device=self.device)
        self._chains: dict[tuple[str, torch.dtype], object] = {}

    def _serial_chain(self, link: str):
        import pytorch_kinematics as pk

        logging.getLogger("pytorch_kinematics").setLevel(logging.ERROR)
        return pk.build_serial_chain_from_urdf(self._urdf, end_link_name=link, root_link_name=ROOT_LINK)

    @property
    def limits(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Lower and upper joint limits (radians), float64 tensors of shape (7,)."""
        return self.lower, self.upper

    def to(self, device: str | torch.device) -> "Arm":
        """The same arm with its limits on ``device`` (FK follows the device of ``q``)."""
        return Arm(self.urdf_path, device)

    def _check(self, q: torch.Tensor) -> None:
        if not isinstance(q, torch.Tensor):
            raise TypeError(f"q must be a torch.Tensor, got {type(q).__name__}")
        if q.ndim == 0 or q.shape[-1] != len(JOINT_NAMES):
            raise ValueError(f"q must have shape (..., 7) for joints {JOINT_NAMES}; got {tuple(q.shape)}")
        if q.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"q must be float32 or float64, got {q.dtype}")
        if not bool(torch.isfinite(q).all()):
            raise ValueError("q holds NaN or infinite joint angles")

    def _chain(self, link: str, q: torch.Tensor):
        if link not in self.link_names:
            raise ValueError(f"unknown link {link!r}; valid links: {', '.join(self.link_names)}")
        key = (link, q.dtype, q.device)
        chain = self._chains.get(key)
        if chain is None:
            chain = self._serial_chain(link).to(dtype=q.dtype, device=q.device)
            self._chains[key] = chain
        return chain

    def forward_kinematics(self, q: torch.Tensor, link: str = HAND_LINK) -> torch.Tensor:
        """Pose of ``link`` in the chest frame: ``q`` (..., 7) -> (..., 4, 4)."""
        self._check(q)
        chain = self._chain(link, q)
        batch = q.shape[:-1]
        # A link up the arm depends on the first joints only, in JOINT_NAMES order.
        flat = q.reshape(-1, len(JOINT_NAMES))[:, : chain.n_joints]
        return chain.forward_kinematics(flat).get_matrix().expand(flat.shape[0], 4, 4).reshape(*batch, 4, 4)

    def frames(self, q: torch.Tensor, links: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """Poses of several ``links`` in one pass down the chain: {link: (..., 4, 4)}."""
        self._check(q)
        for link in links:
            if link not in self.link_names:
                raise ValueError(f"unknown link {link!r}; valid links: {', '.join(self.link_names)}")
        chain = self._chain("rake_head", q)
        batch = q.shape[:-1]
        poses = chain.forward_kinematics(q.reshape(-1, len(JOINT_NAMES)), end_only=False)
        return {link: poses[link].get_matrix().reshape(*batch, 4, 4) for link in links}

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles held inside the limits (an infant's arm stops at its joint limits)."""
        return torch.clamp(q, self.lower.to(q), self.upper.to(q))

    def random_configurations(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` configurations drawn uniformly within the joint limits, float64."""
        u = torch.rand(n, len(JOINT_NAMES), generator=generator, dtype=torch.float64)
        return (self.lower + (self.upper - self.lower) * u.to(self.device))


if __name__ == "__main__":
    print(write_urdf())
