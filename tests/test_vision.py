"""The camera: an actual rendered image, colour detection, and a PC vector that only the
red toy and the green rake change."""

import pytest
import torch

from imagery.body import RAKE
from imagery.vision import CameraConfig
from imagery.world import POSTURES, to_table

F64 = torch.float64
TOY = torch.tensor([0.43, -0.10], dtype=F64)


def _posture(*ks):
    return torch.stack([torch.tensor(POSTURES[k], dtype=F64) for k in ks])


def _pixel(camera, point):
    """(row, column) of the pixel whose centre is nearest to the table point (u, v)."""
    index = int((camera.pixels - point).norm(dim=-1).argmin())
    return divmod(index, camera.config.resolution)


def _near(mask, row, col):
    """Whether the 3x3 neighbourhood of (row, col) holds a detected pixel."""
    return bool(mask[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2].any())


@pytest.fixture(scope="module")
def scene(camera):
    """Posture 4 (the rake away from the toy) and posture 1, the toy at its start."""
    q = _posture(4, 1)
    toy = TOY.expand(2, 2).clone()
    return q, toy, camera.render(q, toy)


def test_render_is_an_image_in_the_unit_range(camera, scene):
    _, _, image = scene
    n = CameraConfig().resolution
    assert image.shape == (2, 3, n, n)
    assert image.is_floating_point()
    assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0


def test_toy_is_red_where_the_toy_is(camera, scene):
    _, _, image = scene
    red, _ = camera.colour_masks(image)
    row, col = _pixel(camera, TOY)
    assert bool(red[0, row, col]), "the pixel at the toy's centre is not red"
    # Red is the toy and only the toy: every red pixel lies on the disc.
    rows, cols = torch.nonzero(red[0], as_tuple=True)
    assert rows.numel() > 10
    distance = (camera.pixels[rows, cols] - TOY).norm(dim=-1)
    assert float(distance.max()) < camera.table.toy_radius + camera.pixel
    # Moved 5 cm, the red blob moves with it.
    moved = camera.render(scene[0][:1], (TOY + torch.tensor([0.0, 0.05], dtype=F64))[None])
    red_moved, _ = camera.colour_masks(moved)
    assert bool(red_moved[0][_pixel(camera, TOY + torch.tensor([0.0, 0.05], dtype=F64))])
    assert not bool(red_moved[0, row, col])


def test_rake_is_green_along_the_rake(camera, scene):
    q, _, image = scene
    _, green = camera.colour_masks(image)
    arm, table = camera.arm, camera.table
    for b in range(q.shape[0]):
        head = arm.forward_kinematics(q[b], "rake_head")
        centre = to_table(head[:3, 3], table)[:2]
        across = to_table(head[:3, 2], table)[:2]
        hand = to_table(arm.forward_kinematics(q[b], "r_hand")[:3, 3], table)[:2]
        points = [centre + s * across for s in torch.linspace(-0.9, 0.9, 7, dtype=F64) * RAKE.head_width / 2]
        # Along the handle, away from the hand (the arm is drawn on top of the rake there).
        points += [hand + s * (centre - hand) for s in (0.4, 0.6, 0.8)]
        # The toy is drawn last (the infant keeps its eyes on it): no green under it.
        points = [p for p in points if float((p - TOY).norm()) > table.toy_radius + 2 * camera.pixel]
        for p in points:
            assert _near(green[b], *_pixel(camera, p)), f"posture {(4, 1)[b]}: no green near {p.tolist()}"
    assert float(green.sum()) > 50


def test_perceive_has_the_fixed_norm(camera, scene):
    _, _, image = scene
    pc = camera.perceive(image)
    config = camera.config
    assert pc.shape == (2, config.n_pc) == (2, 128)
    torch.testing.assert_close(pc.norm(dim=-1).double(), torch.full((2,), config.pc_norm, dtype=F64), rtol=1e-5, atol=0)
    assert config.pc_norm == pytest.approx(70.71, abs=0.01)
    assert bool((pc >= 0).all())


def test_perceive_changes_with_the_toy_and_the_rake(camera):
    step = torch.tensor([0.05, 0.0], dtype=F64)
    q = _posture(1, 1, 2, 4, 4)
    toy = torch.stack([TOY, TOY + step, TOY, TOY, TOY + step])
    pc = camera.see(q, toy)
    assert float((pc[0] - pc[1]).norm()) > 1.0, "moving the toy 5 cm does not change the PC"
    assert float((pc[0] - pc[2]).norm()) > 1.0, "moving the rake (posture 1 -> 2) does not change the PC"
    # With the rake away from the toy (posture 4), the toy changes the red half only.
    half = camera.config.n_pc // 2
    assert float((pc[3, :half] - pc[4, :half]).norm()) > 1.0
    torch.testing.assert_close(pc[3, half:], pc[4, half:], rtol=0, atol=0)


def test_perceive_ignores_what_is_neither_red_nor_green(camera, scene):
    _, _, image = scene
    pc = camera.perceive(image)
    red, green = camera.colour_masks(image)
    # Squares of 6x6 pixels far from the toy and the rake, in both images.
    free = ~(red.bool() | green.bool())
    painted = image.clone()
    for rgb, (row, col) in (((0.1, 0.2, 0.9), (2, 2)), ((0.5, 0.5, 0.5), (2, 56))):
        assert bool(free[:, row : row + 6, col : col + 6].all())
        painted[:, :, row : row + 6, col : col + 6] = torch.tensor(rgb)[:, None, None]
    assert not torch.equal(painted, image)
    assert torch.equal(camera.perceive(painted), pc)
    # Another table: every table-coloured pixel repainted white-blue.
    table_rgb = image[0, :, 0, 0]  # the top-left corner is bare table
    bare = (image - table_rgb[None, :, None, None]).abs().amax(dim=1) < 1e-6
    assert int(bare.sum()) > image.shape[-1] ** 2
    repainted = torch.where(bare[:, None], torch.tensor([0.85, 0.9, 1.0])[None, :, None, None], image)
    assert torch.equal(camera.perceive(repainted), pc)
