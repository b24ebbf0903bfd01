"""imagery.rollout: the differentiable arm (DMP -> FK -> rake path), and perform()'s warning."""

from __future__ import annotations

import warnings

import pytest
import torch

from imagery.playground import N_PARAMS, shared_playground
from imagery.rollout import RakePath, rake_path


@pytest.fixture(scope="module")
def pg():
    return shared_playground(goals="offset")


def test_shapes_and_the_physics_path(pg):
    """The same joint and rake paths as the physics' input, for a batch."""
    g = torch.Generator().manual_seed(0)
    theta = torch.cat([0.2 * torch.randn(3, 7, generator=g), 20 * torch.randn(3, 28, generator=g)], dim=1)
    start = pg.posture(torch.tensor([1, 2, 4]))
    path = rake_path(theta, start, pg)
    assert isinstance(path, RakePath)
    assert path.q.shape == (3, 201, 7) and path.pose.shape == (3, 201, 3)
    assert path.head_height.shape == path.lowest.shape == (3, 201)
    q = pg.arm.clamp(pg.trajectories(theta, start))
    assert torch.equal(path.q, q)
    pose, head = pg.table.rake_pose(q)
    assert torch.equal(path.pose, pose) and torch.equal(path.head_height, head)
    assert torch.equal(path.end, pose[:, -1])
    # Holding still (zero offsets and weights) keeps the rake where the posture puts it.
    still = rake_path(torch.zeros(N_PARAMS), pg.posture(4), pg)
    assert torch.allclose(still.pose[0], still.pose[0, :1].expand(201, 3), atol=1e-5)


def test_reference_kinematics_agree(pg):
    """FoldedChain (what rake_path uses) against pytorch-kinematics itself, on the path."""
    theta = torch.zeros(1, N_PARAMS, dtype=torch.float64)
    theta[0, :7] = 0.3
    path = rake_path(theta, pg.posture(4).double(), pg)
    frames = pg.arm.reference_forward_kinematics(path.q[0, ::20], link="rake_head")
    folded = pg.arm.forward_kinematics(path.q[0, ::20], link="rake_head")
    assert torch.allclose(frames, folded, atol=1e-6)


def test_gradient_end_to_end(pg):
    theta = torch.zeros(2, N_PARAMS, dtype=torch.float64)
    theta[:, :7] = 0.1
    theta.requires_grad_(True)
    start = pg.posture(torch.tensor([1, 4])).double()

    path = rake_path(theta, start, pg)
    assert path.pose.requires_grad
    path.end[:, :2].sum().backward()
    assert theta.grad is not None and theta.grad.abs().sum() > 0
    # gradcheck on the goals of one skill (a subset of the parameters keeps it fast)
    rest = theta.detach()[:1, 7:]
    goals = theta.detach()[:1, :7].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda g: rake_path(torch.cat([g, rest], 1), start[:1], pg).pose[:, ::50, :2], (goals,), eps=1e-6, atol=1e-5)


def test_gradient_descent_brings_the_rake_behind_the_toy(pg):
    target = rake_path(torch.zeros(N_PARAMS), pg.posture(1), pg).end.detach()[0, :2]
    scale = torch.cat([torch.full((7,), 0.25), torch.full((28,), 80.0)])
    z = torch.zeros(1, N_PARAMS, requires_grad=True)
    opt = torch.optim.Adam([z], lr=0.5)
    first = None
    for _ in range(40):
        loss = (rake_path(z * scale, pg.posture(4), pg).end[:, :2] - target).pow(2).sum()
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.01 * first


def test_bad_input(pg):
    with pytest.raises(ValueError, match="theta must have shape"):
        rake_path(torch.zeros(3, 34), pg.posture(1), pg)
    with pytest.raises(ValueError, match="start must have shape"):
        rake_path(torch.zeros(3, 35), torch.zeros(3, 6), pg)
    with pytest.raises(ValueError, match="batch"):
        rake_path(torch.zeros(3, 35), torch.zeros(2, 7), pg)
    with pytest.raises(ValueError, match="float"):
        rake_path(torch.zeros(3, 35, dtype=torch.long), torch.zeros(3, 7), pg)
    # Finite but huge parameters overflow in the DMP: the message is about theta (it blamed "q").
    with pytest.raises(ValueError, match="rake_path: theta makes the movement overflow"):
        rake_path(torch.full((35,), 1e30), pg.posture(1), pg)


def test_perform_warns_that_physics_is_not_differentiable(pg):
    theta = torch.zeros(1, N_PARAMS, requires_grad=True)
    with pytest.warns(UserWarning, match="not differentiable"):
        outcome = pg.perform(theta, pg.posture(1)[None])
    assert not outcome.toy_end.requires_grad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pg.perform(theta.detach(), pg.posture(1)[None])
    assert "not differentiable" in pg.perform.__doc__


def test_bad_tensors_and_batches_are_refused_in_one_line(pg):
    from imagery.limits import MAX_BATCH, LimitError

    with pytest.raises(ValueError, match=r"^rake_path: start must be float32 or float64, got torch.complex64$"):
        rake_path(torch.zeros(35), pg.posture(1).to(torch.complex64), pg)  # used to be made real silently
    with pytest.raises(ValueError, match=r"^rake_path: theta holds NaN or infinite values$"):
        rake_path(torch.full((2, 35), float("nan")), pg.posture(1), pg)
    with pytest.raises(TypeError, match=r"^rake_path: theta must be a torch tensor, got list$"):
        rake_path([0.0] * 35, pg.posture(1), pg)
    # Refused rather than chunked: the result keeps its autograd graph, which grows with the batch
    # anyway (2,048 paths with their backward pass peak at about 0.7 GB; 5,000 took 0.87 GB forward only).
    with pytest.raises(LimitError, match=rf"^rake_path: 5000 movements in one batch, at most {MAX_BATCH} \(imagery.limits.MAX_BATCH\)$"):
        rake_path(torch.zeros(5000, 35), pg.posture(1), pg)
