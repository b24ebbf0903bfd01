"""The body: the committed URDF, joint names and limits, forward kinematics against the
official iCub model (read independently with yourdfpy) and against pytorch-kinematics
(the reference the folded chain is built from), batching, devices, gradients, the rake."""

import logging
from pathlib import Path

import icub_models
import numpy as np
import pytest
import torch
import yourdfpy

import imagery
from imagery.body import RAKE, URDF_PATH, FoldedChain, compose_urdf

REPO = Path(__file__).resolve().parents[1]
OFFICIAL = "iCubGazeboV2_7"
EXPECTED_JOINTS = (
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "r_wrist_prosup",
    "r_wrist_pitch",
    "r_wrist_yaw",
)
# Links of the official chain chest -> r_hand that our description keeps (r_hand_dh_frame
# hangs off r_hand in the official model but is not on our chain to the rake).
ARM_LINKS = ("r_shoulder_1", "r_shoulder_2", "r_shoulder_3", "r_upper_arm", "r_elbow_1", "r_forearm", "r_wrist_1", "r_hand")


@pytest.fixture(scope="module")
def official():
    """The full official iCub, with its scene graph, read independently of imagery.body."""
    logging.getLogger("yourdfpy").setLevel(logging.ERROR)  # Gazebo <sensor> tags: noise
    path = icub_models.get_model_file(OFFICIAL)
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)


def _official_pose(official, q, link):
    """Pose of ``link`` in the chest frame, every joint other than the arm's at 0."""
    cfg = {name: 0.0 for name in official.actuated_joint_names}
    cfg.update({name: float(x) for name, x in zip(EXPECTED_JOINTS, q)})
    official.update_cfg(cfg)
    # yourdfpy: get_transform(frame_to, frame_from) is the pose of frame_to in frame_from.
    return official.get_transform(link, "chest")


# -- the committed description ------------------------------------------------------------


def test_committed_urdf_equals_fresh_generation():
    committed = REPO / "urdf" / "icub_right_arm_rake.urdf"
    assert committed.read_text() == compose_urdf(), "urdf/ is stale: run python -m imagery.body"
    # The package reads the same file (imagery/urdf links to urdf/).
    assert URDF_PATH.resolve() == committed.resolve()


def test_joint_names_and_limits_come_from_the_official_model(arm, official):
    assert arm.joint_names == EXPECTED_JOINTS
    assert imagery.JOINT_NAMES == EXPECTED_JOINTS
    lower, upper = arm.limits
    joints = {j.name: j for j in official.robot.joints}
    for bound, name in ((lower, "lower"), (upper, "upper")):
        assert isinstance(bound, torch.Tensor) and bound.shape == (7,)
        expected = torch.tensor([getattr(joints[n].limit, name) for n in EXPECTED_JOINTS], dtype=torch.float64)
        torch.testing.assert_close(bound.double(), expected, rtol=0, atol=1e-12)
    assert bool((lower < upper).all())


# -- forward kinematics ---------------------------------------------------------------------


@pytest.mark.parametrize("link", ["r_hand", "r_forearm", "r_shoulder_2", "r_upper_arm"])
def test_forward_kinematics_matches_official_model(arm, official, link):
    q = arm.random_configurations(20, torch.Generator().manual_seed(7))
    ours = arm.forward_kinematics(q, link)
    assert ours.dtype == torch.float64 and ours.shape == (20, 4, 4)
    for k in range(q.shape[0]):
        expected = _official_pose(official, q[k], link)
        got = ours[k].numpy()
        np.testing.assert_allclose(got[:3, 3], expected[:3, 3], rtol=0, atol=1e-5, err_msg=f"{link} position, q={q[k]}")
        np.testing.assert_allclose(got[:3, :3], expected[:3, :3], rtol=0, atol=1e-5, err_msg=f"{link} rotation, q={q[k]}")
        np.testing.assert_allclose(got[3], [0, 0, 0, 1], atol=1e-12)


def test_every_arm_link_of_the_chain_matches_official_model(arm, official):
    assert set(ARM_LINKS) <= set(arm.link_names)
    q = arm.random_configurations(3, torch.Generator().manual_seed(3))
    for link in ("chest",) + ARM_LINKS:
        ours = arm.forward_kinematics(q, link)
        for k in range(q.shape[0]):
            np.testing.assert_allclose(ours[k].numpy(), _official_pose(official, q[k], link), atol=1e-5, err_msg=link)


def test_batch_shapes_and_dtypes(arm):
    q = arm.random_configurations(15, torch.Generator().manual_seed(0)).reshape(3, 5, 7)
    batched = arm.forward_kinematics(q, "rake_head")
    assert batched.shape == (3, 5, 4, 4) and batched.dtype == torch.float64
    for i in range(3):
        for j in range(5):
            single = arm.forward_kinematics(q[i, j], "rake_head")
            assert single.shape == (4, 4)
            torch.testing.assert_close(batched[i, j], single, rtol=0, atol=1e-12)
    as_float = arm.forward_kinematics(q.float(), "rake_head")
    assert as_float.dtype == torch.float32 and as_float.shape == (3, 5, 4, 4)
    torch.testing.assert_close(as_float.double(), batched, rtol=0, atol=1e-5)
    # A link up the arm, which depends on the first joints only, batches the same way.
    assert arm.forward_kinematics(q, "r_shoulder_2").shape == (3, 5, 4, 4)


def test_forward_kinematics_is_differentiable(arm):
    q = arm.random_configurations(2, torch.Generator().manual_seed(5)).requires_grad_()
    position = arm.forward_kinematics(q, "rake_head")[..., :3, 3]
    (grad,) = torch.autograd.grad(position.sum(), q)
    assert bool(torch.isfinite(grad).all()) and float(grad.abs().max()) > 1e-3

    def head(qq):
        return arm.forward_kinematics(qq, "rake_head")[..., :3, 3]

    assert torch.autograd.gradcheck(head, (q.detach().clone().requires_grad_(),), eps=1e-6, atol=1e-6)


def test_rake_is_a_valid_t_on_the_hand(arm):
    q = arm.random_configurations(10, torch.Generator().manual_seed(11))
    hand = arm.forward_kinematics(q, "r_hand")
    head = arm.forward_kinematics(q, "rake_head")
    offset = head[..., :3, 3] - hand[..., :3, 3]
    torch.testing.assert_close(offset.norm(dim=-1), torch.full((10,), RAKE.handle_length, dtype=torch.float64))
    handle_axis, bar_axis = head[..., :3, 0], head[..., :3, 2]
    # The handle runs along the head frame's x, from the hand to the head ...
    torch.testing.assert_close(offset, RAKE.handle_length * handle_axis, rtol=0, atol=1e-7)
    # ... and the head bar (z) lies across it: a T.
    dot = (handle_axis * bar_axis).sum(-1)
    torch.testing.assert_close(dot, torch.zeros(10, dtype=torch.float64), rtol=0, atol=1e-7)
    # The rake is rigid on the hand: its pose relative to the hand does not depend on q.
    relative = torch.linalg.solve(hand, head)
    torch.testing.assert_close(relative, relative[:1].expand_as(relative), rtol=0, atol=1e-7)


# -- the folded chain against pytorch-kinematics ----------------------------------------------

# Measured over these 3000 configurations: float64 differs by at most 9e-16, float32 by at
# most 2.4e-7 on positions and 4.8e-7 on rotations (pytorch-kinematics' own float32 rounding
# and the folded constants' differ by a few float32 steps).
FOLDED_ATOL = {torch.float64: 1e-12, torch.float32: 1e-6}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_folded_chain_equals_pytorch_kinematics_on_every_link(arm, dtype):
    q = arm.random_configurations(3000, torch.Generator().manual_seed(21)).to(dtype)
    every = arm.frames(q, arm.link_names)
    for link in arm.link_names:
        ours = arm.forward_kinematics(q, link)
        assert ours.dtype == dtype and ours.shape == (3000, 4, 4) and ours.is_contiguous()
        assert torch.equal(ours, every[link]), link
        reference = arm.reference_forward_kinematics(q, link)
        torch.testing.assert_close(ours, reference, rtol=0, atol=FOLDED_ATOL[dtype], msg=link)
        assert torch.equal(ours[:, 3], reference[:, 3])


@pytest.mark.parametrize("shape", [(7,), (0, 7), (2, 3, 7), (2, 1, 3, 7)])
def test_folded_chain_keeps_any_leading_shape(arm, shape):
    q = arm.random_configurations(int(np.prod(shape[:-1])), torch.Generator().manual_seed(4)).reshape(shape)
    for link in ("chest", "r_shoulder_2", "r_upper_arm", "rake_head"):
        ours = arm.forward_kinematics(q, link)
        assert ours.shape == shape[:-1] + (4, 4)
        torch.testing.assert_close(ours, arm.reference_forward_kinematics(q, link), rtol=0, atol=1e-12)
    poses = arm.frames(q, ("rake_head", "r_hand"))
    assert set(poses) == {"rake_head", "r_hand"} and poses["r_hand"].shape == shape[:-1] + (4, 4)
    assert arm.frames(q, ()) == {}


def test_folded_chain_gradients_agree_with_pytorch_kinematics(arm):
    q = arm.random_configurations(3, torch.Generator().manual_seed(8))
    for link in ("r_shoulder_2", "r_elbow_1", "rake_head"):
        assert torch.autograd.gradcheck(lambda qq: arm.forward_kinematics(qq, link), (q.clone().requires_grad_(),))
    assert torch.autograd.gradgradcheck(lambda qq: arm.forward_kinematics(qq, "rake_head"), (q.clone().requires_grad_(),))
    weights = torch.randn(3, 4, 4, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    chain = arm.reference_chain("rake_head")
    head = chain.frame_to_idx["rake_head"]

    def gradient(pose):
        qq = q.clone().requires_grad_()
        (grad,) = torch.autograd.grad((pose(qq) * weights).sum(), qq)
        return grad

    ours = gradient(lambda qq: arm.forward_kinematics(qq, "rake_head"))
    # Autograd through pytorch-kinematics' own arithmetic: the derivative of its poses.
    theirs = gradient(lambda qq: chain.forward_kinematics_tensor(qq, analytical_grad=False)[head])
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-12)
    # Its analytical backward (the default) and its geometric Jacobian assume unit joint axes,
    # but it normalises them in float32, so in float64 they are off the derivative of its own
    # poses by up to 7e-7 (measured over 200 configurations); ours is that derivative.
    torch.testing.assert_close(ours, gradient(lambda qq: arm.reference_forward_kinematics(qq, "rake_head")), rtol=0, atol=1e-6)
    position = torch.autograd.functional.jacobian(lambda qq: arm.forward_kinematics(qq, "rake_head")[:, :3, 3].sum(0), q)
    linear = chain.jacobian(q)[:, :3]  # (3, 3, 7): d position / dq
    torch.testing.assert_close(position.permute(1, 0, 2), linear, rtol=0, atol=1e-6)


def test_folded_chain_follows_the_device_and_dtype_of_q(arm):
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    q = arm.random_configurations(50, torch.Generator().manual_seed(6))
    expected = arm.forward_kinematics(q, "rake_head")
    for device in devices:
        for dtype in (torch.float64, torch.float32):
            ours = arm.forward_kinematics(q.to(device=device, dtype=dtype), "rake_head")
            assert ours.device.type == device and ours.dtype == dtype
            torch.testing.assert_close(ours.cpu().double(), expected, rtol=0, atol=FOLDED_ATOL[dtype])


def test_folded_chain_refuses_joints_it_does_not_model():
    import pytorch_kinematics as pk

    urdf = """<robot name="slider"><link name="base"/><link name="carriage"/>
      <joint name="slide" type="prismatic"><parent link="base"/><child link="carriage"/>
        <axis xyz="1 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"""
    chain = pk.build_serial_chain_from_urdf(urdf, end_link_name="carriage", root_link_name="base")
    with pytest.raises(ValueError, match="prismatic"):
        FoldedChain(chain)


# -- bad input --------------------------------------------------------------------------------


def test_bad_input_is_refused(arm):
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        arm.forward_kinematics(torch.zeros(3, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="no_such_link"):
        arm.forward_kinematics(torch.zeros(7, dtype=torch.float64), "no_such_link")
    q = torch.zeros(2, 7, dtype=torch.float64)
    q[1, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        arm.forward_kinematics(q)
    with pytest.raises(TypeError):
        arm.forward_kinematics([0.0] * 7)
    with pytest.raises(TypeError):
        arm.forward_kinematics(np.zeros(7))
    with pytest.raises(ValueError, match="float32 or float64"):
        arm.forward_kinematics(torch.zeros(7, dtype=torch.float16))


@pytest.mark.parametrize("fk", ["frames", "reference_forward_kinematics"])
def test_bad_input_is_refused_by_every_path(arm, fk):
    run = {
        "frames": lambda q, link="r_hand": arm.frames(q, ("rake_head", link)),
        "reference_forward_kinematics": lambda q, link="r_hand": arm.reference_forward_kinematics(q, link),
    }[fk]
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        run(torch.zeros(3, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="no_such_link"):
        run(torch.zeros(7, dtype=torch.float64), "no_such_link")
    with pytest.raises(ValueError, match="NaN"):
        run(torch.tensor([0.0, 0.0, float("inf"), 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(TypeError):
        run([0.0] * 7)
    with pytest.raises(ValueError, match="no_such_link"):
        arm.reference_chain("no_such_link")


def test_a_first_infant_does_not_import_matplotlib():
    """pytorch_kinematics' package imports matplotlib.pyplot (for an IK debug plot): a first
    infant does not pay for it, and matplotlib still imports as usual afterwards."""
    import subprocess
    import sys

    code = (
        "import sys, imagery\n"
        "from imagery.infant import Infant\n"
        "Infant(22, 0)\n"
        "assert 'pytorch_kinematics' in sys.modules\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))\n"
        "import matplotlib.pyplot as plt, pytorch_kinematics as pk\n"
        "print(type(plt).__name__, pk.ik.plt.subplots is plt.subplots)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["[]", "module True"]
