"""The body: the iCub's right arm holding a rake, with batched forward kinematics.

The kinematics are never typed by hand. :func:`compose_urdf` reads the official
iCub description shipped by ``icub-models`` (``iCubGazeboV2_7``), keeps the
serial chain ``chest`` -> ``r_hand`` (the seven arm joints of docs/model.md), and
adds the rake as two fixed links on the hand:

* ``rake_handle``: a green cylinder of :data:`RAKE.handle_length` along the
  hand's ``-x`` axis (the fist holds the handle so that it points forward when
  the forearm does);
* ``rake_head``: a green bar of :data:`RAKE.head_width` at the end of the
  handle, perpendicular to it, along the hand's ``z`` axis (a T).

The composed description is committed as ``urdf/icub_right_arm_rake.urdf``;
``python -m imagery.body`` regenerates it and a test checks the committed file
equals a fresh generation.  :class:`Arm` runs forward kinematics on it in the
frame of the ``chest`` link: batched over any leading shape, differentiable,
float32 or float64, on the device of the joint angles.

Forward kinematics is the inner loop of the model (every time step of every
rollout, and the camera), so :class:`Arm` does not run it through
``pytorch-kinematics``, which composes all eleven frames as 4x4 matrices every
call, but through :class:`FoldedChain`: the same serial chain, read from
``pytorch-kinematics`` once, with every run of fixed transforms multiplied into
one matrix and every joint's rotation split into a cosine, a sine and a constant
part, so that a link costs one small matrix product and two multiply-adds per
joint (about 20 times faster on one CPU thread).  ``pytorch-kinematics`` stays
the reference, and the tool for the rest (Jacobians):
:meth:`Arm.reference_forward_kinematics`, :meth:`Arm.reference_chain`.

The chest frame of this model: ``x`` points to the robot's left, ``y`` up,
``z`` forward.
"""

from __future__ import annotations

import importlib
import logging
import sys
import threading
import types
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable
from xml.dom import minidom

import numpy as np
import torch

__all__ = ["Arm", "FoldedChain", "RAKE", "RakeGeometry", "JOINT_NAMES", "URDF_PATH", "arm_meshes", "compose_urdf"]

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
    """The rake held in the right hand (metres).

    A constant of the body, like the arm's URDF, not an option of a config: :data:`RAKE` is
    its one definition, which the URDF's rake links, the table's physics, the camera and the
    pictures all read, and which a checkpoint does not record (an infant of another rake
    would need another body, not another config)."""

    handle_length: float = 0.28
    handle_radius: float = 0.008
    head_width: float = 0.20
    head_radius: float = 0.01
    colour: tuple[float, float, float, float] = (0.1, 0.7, 0.1, 1.0)


RAKE = RakeGeometry()


def _official_urdf() -> Any:
    import icub_models
    import yourdfpy

    path = icub_models.get_model_file(ICUB_MODEL)
    # The official file carries Gazebo <sensor> tags yourdfpy does not model; it
    # says so once per tag, which is noise for our users.
    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    return yourdfpy.URDF.load(
        str(path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
    )


def _chain(robot: Any, root: str, tip: str) -> tuple[list, list]:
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

    def pose(rotation: np.ndarray, xyz: Any) -> np.ndarray:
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


def _matrix(transform: Any) -> torch.Tensor:
    """A pytorch-kinematics offset (a ``Transform3d`` or ``None`` for none) as a float64 4x4 matrix."""
    if transform is None:
        return torch.eye(4, dtype=torch.float64)
    return transform.get_matrix()[0].to(torch.float64)


def _rotation_parts(axis: torch.Tensor) -> torch.Tensor:
    """The joint rotation about ``axis`` by ``q`` as ``cos q A + sin q B + C``: [A | B | C], (4, 12).

    pytorch-kinematics rotates a revolute joint by ``cos q I + sin q [k]x +
    (1 - cos q) k k^T`` (``axis_and_angle_to_matrix_33``), which is ``cos q (I -
    k k^T) + sin q [k]x + k k^T``: linear in (cos q, sin q, 1) with constant
    matrices.  Splitting it this way rather than turning each axis onto z keeps
    pytorch-kinematics' arithmetic exactly: it normalises joint axes in float32, so
    in float64 its ``k`` is not a unit vector and its rotation is not one about a
    unit axis (turning onto z would differ from it by about 2e-7).
    """
    k = axis.to(torch.float64)
    kx, ky, kz = k.tolist()
    outer = torch.outer(k, k)
    parts = torch.zeros(4, 12, dtype=torch.float64)
    parts[:3, 0:3] = torch.eye(3, dtype=torch.float64) - outer
    parts[:3, 4:7] = torch.tensor([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]], dtype=torch.float64)
    parts[:3, 8:11] = outer
    parts[3, 11] = 1.0
    return parts


class FoldedChain:
    """Forward kinematics of a pytorch-kinematics serial chain of revolute and fixed joints, folded.

    Built once from the chain's own numbers (each frame's link and joint offsets,
    each joint's axis), so it computes what the chain computes.  pytorch-kinematics
    parses a URDF into float32 whatever the chain's dtype, so those numbers are
    float32 values: its poses, and these, differ from the URDF's exact ones by up to
    about 2e-7 even in float64 (measured against yourdfpy on this arm).  Folded:

    * the fixed transforms between two joints (and after the last) are multiplied
      together at construction, and each joint's are multiplied into its rotation
      parts (:func:`_rotation_parts`): joint ``j`` is one constant (4, 12) block
      ``K_j``, and the pose of its frame is ``T_j = T_{j-1} K_j`` combined as
      ``cos q_j X + sin q_j Y + Z`` from the three (4, 4) parts of the product;
    * the bottom row (0, 0, 0, 1) of every pose is never computed, and the batch
      is the last dimension inside: a pose is kept as its four columns (three
      axes and the origin), each of three coordinates for every configuration,
      so ``T_{j-1} K_j`` is one matrix product (12, 4) x (4, 3 N) and the
      combination two multiply-adds over contiguous memory.

    Pure torch operations: batched over any leading shape of ``q``, differentiable
    by autograd (higher orders included; the gradient is the derivative of these
    poses), float32 or float64, on the device of ``q``; the constants, folded in
    float64, are cast and moved once per dtype and device.  The ``j``-th joint
    down the chain reads ``q[..., j]`` (pytorch-kinematics orders a serial chain's
    joint parameters down the chain).  On this arm, against pytorch-kinematics
    (tests/test_body.py): float64 poses equal its to rounding (below 1e-15);
    float32 ones differ by a few float32 steps (below 5e-7), its unfolded float32
    products rounding differently from these folded constants rounded once.
    """

    def __init__(self, chain: Any) -> None:
        eye = torch.eye(4, dtype=torch.float64)
        #: For each frame of the chain, how many joints lie above it (its own included).
        self.joints_above: dict[str, int] = {}
        # Both kept transposed: they multiply a pose's columns from the left.
        self._blocks: list[torch.Tensor] = []
        self._offsets: dict[str, torch.Tensor] = {}  # fixed offset from the last joint's frame, where not the identity
        fixed = eye
        for name in chain.get_frame_names(exclude_fixed=False):
            frame = chain.find_frame(name)
            fixed = fixed @ _matrix(frame.link.offset) @ _matrix(frame.joint.offset)
            if frame.joint.joint_type == "revolute":
                self._blocks.append((fixed @ _rotation_parts(frame.joint.axis)).T.contiguous())
                fixed = eye
            elif frame.joint.joint_type != "fixed":
                raise ValueError(f"frame {name!r}: {frame.joint.joint_type} joints are not supported, only revolute and fixed")
            self.joints_above[name] = len(self._blocks)
            if not torch.equal(fixed, eye):
                self._offsets[name] = fixed.T.contiguous()
        self._cast: dict[tuple, Any] = {}
        self._local = threading.local()

    def _constants(self, dtype: torch.dtype, device: torch.device) -> tuple:
        key = (dtype, device)
        if key not in self._cast:
            blocks = [b.to(dtype=dtype, device=device) for b in self._blocks]
            offsets = {name: m.to(dtype=dtype, device=device) for name, m in self._offsets.items()}
            # The root's pose (the identity) as columns (4, 3, 1), and the bottom row of every pose.
            root = torch.eye(4, dtype=dtype, device=device)[:, :3, None]
            bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device=device)
            self._cast[key] = (blocks, offsets, root, bottom)
        return self._cast[key]

    def poses(self, q: torch.Tensor, links: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """Poses of ``links`` for joint angles ``q`` (..., >= joints above them): {link: (..., 4, 4)}.

        Only the joints above the deepest of ``links`` are computed.  ``q`` is not
        checked here (:class:`Arm` does); a name outside :attr:`joints_above` raises KeyError.
        """
        blocks, offsets, root, bottom = self._constants(q.dtype, q.device)
        batch = q.shape[:-1]
        flat = q.reshape(-1, q.shape[-1])
        n = flat.shape[0]
        depth = max((self.joints_above[link] for link in links), default=0)
        angles = flat[:, :depth].T
        cos, sin = torch.cos(angles), torch.sin(angles)
        # Without autograd the products go to two buffers of this thread, in turn: a batch's
        # products are megabytes, and memory that large, freshly allocated, is returned
        # to the system and faulted in again on every call (it cost more than the arithmetic).
        buffers = None if torch.is_grad_enabled() and q.requires_grad else self._buffers(12 * 3 * n, q.dtype, q.device)
        poses = {}
        frame = root  # the pose of the current joint's frame as columns (4, 3, N); the root's broadcasts
        for j in range(depth + 1):
            for link in links:
                if self.joints_above[link] == j and link not in poses:
                    columns = frame
                    if link in offsets:
                        columns = torch.mm(offsets[link], columns.reshape(4, -1)).view(4, 3, -1)
                    rows = columns.expand(4, 3, n).permute(2, 1, 0)  # (N, 3, 4): the top three rows of each pose
                    poses[link] = torch.cat([rows, bottom.expand(n, 1, 4)], dim=1).reshape(*batch, 4, 4)
            if j == depth:
                break
            if buffers is None or j == 0:  # the root's product spans no batch
                parts = torch.mm(blocks[j], frame.reshape(4, -1)).view(12, 3, -1)
                frame = torch.addcmul(parts[8:], parts[:4], cos[j])
            else:
                parts = torch.mm(blocks[j], frame.reshape(4, -1), out=buffers[j % 2].view(12, -1)).view(12, 3, -1)
                frame = parts[8:].addcmul_(parts[:4], cos[j])
            frame = frame.addcmul_(parts[4:8], sin[j])
        return poses

    def pose_row(self, q: torch.Tensor, link: str, row: int) -> tuple[torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]:
        """Row ``row`` (0-2) of ``link``'s pose for joint angles ``q`` (N, 7), batch last: (4, N), the
        axes' and the origin's ``row``-th coordinates, with its vector-Jacobian product: given ``v``
        (4, N), the derivative (joints, N) of ``row . v`` with respect to ``q``.

        A pose is the product ``T = K_0(q_0) ... K_6(q_6) O`` of the joints' blocks, so each of its
        rows is the same row of the root, ``e``, multiplied down the chain by 4x4 matrices:
        ``r_{j+1} = r_j K_j``, ``K_j = cos q_j X_j + sin q_j Y_j + Z_j``.  The derivative with
        respect to ``q_j`` of ``r_7 v`` is ``r_j K_j' u_{j+1}``, with ``K_j' = -sin q_j X_j + cos q_j Y_j``
        and the adjoint ``u_j = K_j u_{j+1}``, ``u_7 = O v``: one pass down the chain and one back,
        on a 4-vector per configuration, exact to rounding (what autograd computes, in another
        order of operations).
        """
        blocks, offsets, _, _ = self._constants(q.dtype, q.device)
        depth = self.joints_above[link]
        # As in poses(), the batch is the last dimension: a row is (4, N), and joint j's block
        # (12, 4) gives its parts r X_j, r Y_j, r Z_j in one product; the adjoint's parts
        # X_j u, Y_j u, Z_j u come from the block's three (4, 4) parts transposed.
        up = self._adjoint_blocks(q.dtype, q.device)
        offset = offsets.get(link)
        angles = q[:, :depth].T
        cos, sin = torch.cos(angles), torch.sin(angles)
        r = torch.zeros(4, q.shape[0], dtype=q.dtype, device=q.device)
        r[row] = 1.0
        kept = []
        for j in range(depth):
            parts = blocks[j] @ r
            kept.append(parts)
            r = torch.addcmul(parts[8:], parts[:4], cos[j]).addcmul_(parts[4:8], sin[j])
        values = r if offset is None else offset @ r

        def vjp(v: torch.Tensor) -> torch.Tensor:
            u = v if offset is None else offset.T @ v
            gradient = torch.empty(depth, q.shape[0], dtype=q.dtype, device=q.device)
            for j in range(depth - 1, -1, -1):
                parts = kept[j]
                turned = torch.mul(parts[4:8], cos[j]).sub_(parts[:4] * sin[j])  # r_j K_j'
                gradient[j] = turned.mul_(u).sum(0)
                back = up[j] @ u
                u = torch.addcmul(back[8:], back[:4], cos[j]).addcmul_(back[4:8], sin[j])
            return gradient

        return values, vjp

    def _adjoint_blocks(self, dtype: torch.dtype, device: torch.device) -> list[torch.Tensor]:
        """Each joint's block with its three (4, 4) parts transposed (:meth:`pose_row`'s adjoint), made once per dtype and device."""
        key = ("adjoint", dtype, device)
        if key not in self._cast:
            self._cast[key] = [torch.cat([b[4 * k : 4 * k + 4].T for k in range(3)]) for b in self._constants(dtype, device)[0]]
        return self._cast[key]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_local"}  # the buffers are per thread

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _local=threading.local())

    def _buffers(self, size: int, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """This thread's two product buffers of at least ``size`` elements (grown, never shrunk)."""
        kept = getattr(self._local, "buffers", None)
        if kept is None:
            kept = self._local.buffers = {}
        key = (dtype, device)
        if key not in kept or kept[key][0].numel() < size:
            kept[key] = tuple(torch.empty(size, dtype=dtype, device=device) for _ in range(2))
        return tuple(b[:size] for b in kept[key])



class _Deferred(types.ModuleType):
    """A module imported when one of its attributes is first read (``matplotlib.pyplot``
    as pytorch_kinematics' IK module holds it: it plots only when asked to)."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):  # the import system's probes (__path__, ...): not a package
            raise AttributeError(name)
        if self.__name__ == "matplotlib" and name in ("pyplot", "cm"):
            return _Deferred(f"matplotlib.{name}")
        return getattr(importlib.import_module(self.__name__), name)


_KINEMATICS_LOCK = threading.Lock()


def _kinematics() -> types.ModuleType:
    """The ``pytorch_kinematics`` package, imported without ``matplotlib.pyplot``.

    Its ``__init__`` imports its IK module, which imports ``matplotlib.pyplot`` for a
    debug plot: about 1.3 s (more on a busy machine) of a first infant's start-up,
    for nothing this model draws.  While the package is first imported,
    ``matplotlib`` (or, if already imported, ``matplotlib.pyplot``) is a
    :class:`_Deferred` stand-in in ``sys.modules``, removed afterwards: the IK
    module keeps the stand-in, which imports the real module if it ever plots, and
    everyone else imports matplotlib as usual.
    """
    with _KINEMATICS_LOCK:
        if "pytorch_kinematics" in sys.modules:
            return sys.modules["pytorch_kinematics"]
        name = next((n for n in ("matplotlib", "matplotlib.pyplot") if n not in sys.modules), None)
        stand_in = _Deferred(name) if name is not None else None
        if stand_in is not None:
            sys.modules[name] = stand_in  # type: ignore[index]  # name is set whenever stand_in is
        try:
            return importlib.import_module("pytorch_kinematics")
        finally:
            if stand_in is not None and sys.modules.get(name) is stand_in:  # type: ignore[arg-type]  # as above
                del sys.modules[name]  # type: ignore[arg-type]  # as above

class Arm:
    """The iCub right arm with the rake: joint names, limits and batched forward kinematics.

    ``Arm()`` reads ``urdf/icub_right_arm_rake.urdf``.  Valid ``link`` names are the
    links of the chain ``chest`` -> ``rake_head`` (:attr:`link_names`).
    :meth:`forward_kinematics` and :meth:`frames` run the :class:`FoldedChain` of
    that chain; :meth:`reference_forward_kinematics` runs pytorch-kinematics on it,
    as the reference they are tested against.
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
        self._folded = FoldedChain(chain)
        self._chains: dict[tuple[str, torch.dtype, torch.device], object] = {}

    def _serial_chain(self, link: str) -> Any:
        pk = _kinematics()
        logging.getLogger("pytorch_kinematics").setLevel(logging.ERROR)
        return pk.build_serial_chain_from_urdf(self._urdf, end_link_name=link, root_link_name=ROOT_LINK)

    @property
    def folded(self) -> "FoldedChain":
        """The kernel :meth:`frames` computes with, folded from pytorch-kinematics' chain."""
        return self._folded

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

    def _check_link(self, link: str) -> None:
        if link not in self.link_names:
            raise ValueError(f"unknown link {link!r}; valid links: {', '.join(self.link_names)}")

    def forward_kinematics(self, q: torch.Tensor, link: str = HAND_LINK) -> torch.Tensor:
        """Pose of ``link`` in the chest frame: ``q`` (..., 7) -> (..., 4, 4)."""
        return self.frames(q, (link,))[link]

    def frames(self, q: torch.Tensor, links: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """Poses of several ``links`` in one pass down the chain: {link: (..., 4, 4)}."""
        self._check(q)
        for link in links:
            self._check_link(link)
        return self._folded.poses(q, links)

    def reference_chain(self, link: str = HAND_LINK, dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu") -> Any:
        """The pytorch-kinematics ``SerialChain`` chest -> ``link`` (built once per dtype and device).

        For what :class:`FoldedChain` does not do: Jacobians (``jacobian``), the
        chain's own forward kinematics (``forward_kinematics`` takes the joints of
        the chain only, the first ones of ``q``).
        """
        self._check_link(link)
        key = (link, dtype, torch.device(device))
        chain = self._chains.get(key)
        if chain is None:
            chain = self._serial_chain(link).to(dtype=dtype, device=torch.device(device))
            self._chains[key] = chain
        return chain

    def reference_forward_kinematics(self, q: torch.Tensor, link: str = HAND_LINK) -> torch.Tensor:
        """:meth:`forward_kinematics` through pytorch-kinematics: the reference, some 20 times slower.

        Its gradient is pytorch-kinematics' analytical one (the geometric Jacobian),
        which takes the joint axes for unit vectors; they are normalised in float32,
        so in float64 it is off the derivative of the poses by up to about 7e-7.
        """
        self._check(q)
        chain = self.reference_chain(link, q.dtype, q.device)
        batch = q.shape[:-1]
        # A link up the arm depends on the first joints only, in JOINT_NAMES order.
        flat = q.reshape(-1, len(JOINT_NAMES))[:, : chain.n_joints]
        return chain.forward_kinematics(flat).get_matrix().expand(flat.shape[0], 4, 4).reshape(*batch, 4, 4)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles held inside the limits (an infant's arm stops at its joint limits)."""
        return torch.clamp(q, self.lower.to(q), self.upper.to(q))

    def random_configurations(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` configurations drawn uniformly within the joint limits, float64."""
        u = torch.rand(n, len(JOINT_NAMES), generator=generator, dtype=torch.float64)
        return (self.lower + (self.upper - self.lower) * u.to(self.device))


# -- what the arm looks like: the official meshes ---------------------------------------------

#: Metres: the vertex-clustering cell of the meshes' decimation.
MESH_CELL = 0.009


def _package_roots() -> list[Path]:
    roots = []
    try:
        import icub_models

        models = Path(icub_models.get_models_path())  # .../share/iCub/robots
        roots += [models.parent.parent, models.parent]
    except Exception:  # noqa: BLE001 - no icub-models: no meshes, the skeleton is drawn
        pass
    return roots


def _resolve(filename: str) -> Path | None:
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        for root in _package_roots():
            for candidate in (root / package / rest, root / rest):
                if candidate.is_file():
                    return candidate
        return None
    path = Path(filename)
    return path if path.is_file() else None


def _decimate(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: merge the vertices of each ``cell``-sized voxel, drop degenerate faces."""
    keys = np.floor(vertices / cell).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, vertices)
    merged /= counts[:, None]
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return merged, f[np.sort(first)]


@lru_cache(maxsize=4)
def _link_meshes(urdf_path: str, cell: float) -> tuple:
    """Decimated visual meshes per link: ((link, triangles in the link frame (F, 3, 3), rgb), ...)."""
    import trimesh
    import yourdfpy

    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    robot = yourdfpy.URDF.load(urdf_path, build_scene_graph=False, load_meshes=False, load_collision_meshes=False).robot
    out = []
    for link in robot.links:
        if link.name == ROOT_LINK:
            continue  # the chest would hide the shoulder and fill the picture: the arm only
        for visual in link.visuals:
            mesh = visual.geometry.mesh if visual.geometry is not None else None
            if mesh is None:
                continue
            path = _resolve(mesh.filename)
            if path is None:
                raise FileNotFoundError(mesh.filename)
            loaded: Any = trimesh.load(str(path), force="mesh")  # a Trimesh
            scale = np.ones(3) if mesh.scale is None else np.broadcast_to(np.asarray(mesh.scale, dtype=float), (3,))
            vertices = np.asarray(loaded.vertices, dtype=np.float64) * scale
            origin = np.eye(4) if visual.origin is None else np.asarray(visual.origin, dtype=np.float64)
            vertices = vertices @ origin[:3, :3].T + origin[:3, 3]
            vertices, faces = _decimate(vertices, np.asarray(loaded.faces), cell)
            rgba = getattr(getattr(visual.material, "color", None), "rgba", None)
            # Greys, not the iCub's own red: the red toy must be the only red thing.
            grey = 0.55 if rgba is not None and rgba[0] - rgba[1] > 0.3 else 0.85
            out.append((link.name, vertices[faces], (grey, grey, grey)))
    return tuple(out)


def arm_meshes(arm: Arm, cell: float = MESH_CELL) -> tuple | None:
    """The arm's decimated visual meshes ((link, triangles (F, 3, 3) in the link frame, rgb), ...), or None if unavailable."""
    try:
        return _link_meshes(str(arm.urdf_path), cell)
    except Exception as error:  # noqa: BLE001 - any failure falls back to the skeleton
        logging.getLogger(__name__).info("iCub meshes unavailable (%s): drawing the skeleton only", error)
        return None


if __name__ == "__main__":
    print(write_urdf())
