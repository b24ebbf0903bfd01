"""The infant's eyes: a rendered camera image of the table and colour detection -> the PC layer.

A camera looks straight down at the table (orthographic, :class:`CameraConfig`
gives the patch of table it sees and its resolution).  :meth:`Camera.render`
draws an actual RGB image of the scene, batched in torch with anti-aliased
edges: the wooden table, the arm seen from above (grey), the green rake (from
forward kinematics of the handle and the head bar) and the red toy, drawn last
(the infant keeps its eyes on it, so the rake or the hand never hides it).

:meth:`Camera.perceive` is what the model sees: colour detection of red and green
pixels only (so nothing else in the image changes the input), each mask
average-pooled onto a coarse retinotopic grid (:attr:`CameraConfig.grid` squared
cells per colour) with overlapping receptive fields (a 3x3 binomial blur), and each
colour's population vector scaled to a fixed norm whatever the blob's size.  The
PC vector therefore has ``2 * grid**2`` firing rates and, with both colours in
view, norm :attr:`CameraConfig.pc_norm`: a constant total activity.

The norm is chosen so that the seed's Q-learning rate (1e-4) makes useful steps:
``lr * ||x||**2 = 0.5``, i.e. one update closes half of the temporal-difference
error of the seen situation.

The toy gets :attr:`CameraConfig.toy_share` (0.2) of that activity, the rake the
rest.  Every trial starts with the toy at the same place, so the toy's half is
the same in postures 1 to 4 and only the rake tells them apart; C1 and C4 are
linear in PC, and what they learn about one posture carries over to another in
proportion to the overlap of the two PC vectors.  A small toy share keeps the
postures apart, so that a pull's value, learnt behind the toy, does not carry over
to posture 4, where pulling fails (the measurements: docs/notes/0.4.0.md, "Measurements behind
the defaults").  The toy's position is still read back from the red half alone
(:meth:`Camera.locate_toy`), whatever its share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from .body import RAKE, Arm
from .limits import MAX_GRID, MAX_RESOLUTION, check_floats, show
from .threads import one_thread
from .validate import ConfigError, integer
from .world import TableConfig, to_table

__all__ = ["CameraConfig", "Camera", "ARM_LINKS", "TABLE_RGB", "TOY_RGB", "LOCALISATION_ERROR"]

#: Arm links drawn from above (joint origins joined by grey capsules).
ARM_LINKS = ("r_shoulder_1", "r_upper_arm", "r_elbow_1", "r_forearm", "r_wrist_1", "r_hand")
#: The colours the camera renders (RGB in [0, 1]), which the pictures draw with too: the table's
#: (red beats green by 0.12, inside CameraConfig.colour_margin's range) and the toy's (red).
TABLE_RGB = (0.80, 0.68, 0.50)
_ARM_RGB = (0.72, 0.72, 0.76)
TOY_RGB = (0.86, 0.10, 0.12)
#: How far (m) the toy :meth:`Camera.locate_toy` finds may be from the real one at the default
#: grid and view (tests/test_belief.py sweeps every place wholly in view): the PC's cells are 8 cm
#: and the toy 6 cm wide, so a toy wholly inside one cell looks the same anywhere within 1 cm of
#: its centre, and the 1 cm pixels add their edges.  :func:`imagery.tasks.seen_retrieved` reads it;
#: the model's rewards do not (they judge the located centre).
LOCALISATION_ERROR = 0.022


@dataclass(frozen=True)
class CameraConfig:
    #: Table patch seen (u_min, u_max, v_min, v_max), metres.
    view: tuple[float, float, float, float] = (0.0, 0.64, -0.52, 0.12)
    resolution: int = 64
    grid: int = 8
    pc_norm: float = math.sqrt(0.5 / 1e-4)
    #: Share of the PC's activity (its squared norm) that goes to the toy (red); the
    #: rake (green) gets the rest.  See the module doc for why the rake gets more.
    toy_share: float = 0.2
    #: A pixel is red (green) when its red (green) channel exceeds both others by this much.
    colour_margin: float = 0.3
    arm_radius: float = 0.025

    def __post_init__(self) -> None:
        if not isinstance(self.view, tuple) or len(self.view) != 4:
            raise ConfigError(f"CameraConfig.view must be (u_min, u_max, v_min, v_max), got {show(self.view)}")
        check_floats(self)
        u0, u1, v0, v1 = self.view
        if not (u1 > u0 and v1 > v0):
            raise ConfigError(f"CameraConfig.view must be (u_min, u_max, v_min, v_max) with max > min, got {self.view}")
        # Sizes first (before the modulo below): an image is resolution**2 pixels per sample.
        for name, low, high in (("resolution", 8, MAX_RESOLUTION), ("grid", 1, MAX_GRID)):
            integer(getattr(self, name), f"CameraConfig.{name}", low, high, ConfigError, note=" (imagery.limits)")
        if self.resolution % self.grid:
            raise ConfigError(f"CameraConfig.resolution ({self.resolution}) must be >= 8 and a multiple of grid ({self.grid})")

    @property
    def n_pc(self) -> int:
        return 2 * self.grid * self.grid


def _capsule_coverage(u: torch.Tensor, v: torch.Tensor, a: torch.Tensor, b: torch.Tensor, radius: float, pixel: float) -> tuple[torch.Tensor, slice, slice]:
    """Fraction of each pixel covered by the capsule a-b, where it can be non-zero.

    ``u`` (H,) and ``v`` (W,) are the pixel centres' table coordinates by row and by
    column (evenly spaced by ``pixel``, decreasing), ``a`` and ``b`` (B, 2) the
    capsules' ends.  Returns the coverage (B, h, w) of the block of rows and columns
    ``(rows, cols)`` (slices) outside which every sample's coverage is 0.  Coverage
    ramps linearly across one pixel at the capsule's edge (anti-aliasing).  A pixel's
    value is computed by the same operations whatever the block: the block only
    leaves out pixels that are certainly 0.
    """
    reach = radius + 2 * pixel
    rows = _span(u, torch.aminmax(torch.cat([a[:, 0], b[:, 0]])), reach, pixel)
    cols = _span(v, torch.aminmax(torch.cat([a[:, 1], b[:, 1]])), reach, pixel)
    ab = b - a
    # Rows vary only u, columns only v: the differences are (B, h, 1) and (B, 1, w).
    au, av = u[rows][None, :, None] - a[:, 0, None, None], v[cols][None, None, :] - a[:, 1, None, None]
    bu, bv = ab[:, 0, None, None], ab[:, 1, None, None]
    t = ((au * bu + av * bv) / (bu * bu + bv * bv).clamp_min(1e-12)).clamp(0, 1)
    distance = torch.hypot(au - t * bu, av - t * bv)
    return (0.5 + (radius - distance) / pixel).clamp(0, 1), rows, cols


def _span(centres: torch.Tensor, extent: Any, margin: float, pixel: float) -> slice:
    """The slice of ``centres`` (evenly spaced by ``pixel``, decreasing) within ``margin``
    of [low, high] (``extent``), one pixel more on each side."""
    low, high = float(extent.min), float(extent.max)
    first = float(centres[0])
    start = max(0, math.floor((first - high - margin) / pixel) - 1)
    stop = min(len(centres), math.ceil((first - low + margin) / pixel) + 2)
    return slice(start, stop) if start < stop else slice(0, 0)


class Camera:
    """Renders the table seen from above and turns the image into the PC vector."""

    def __init__(self, arm: Arm | None = None, config: CameraConfig = CameraConfig(), table: TableConfig = TableConfig()):
        self.arm = arm if arm is not None else Arm()
        self.config = config
        self.table = table
        u0, u1, v0, v1 = config.view
        n = config.resolution
        self.pixel = (u1 - u0) / n
        # Image rows run from far (top) to near (bottom); columns from left (+v) to right,
        # as the infant sees the table in front of it.
        u = u1 - (torch.arange(n, dtype=torch.float32) + 0.5) * (u1 - u0) / n
        v = v1 - (torch.arange(n, dtype=torch.float32) + 0.5) * (v1 - v0) / n
        self.pixels = torch.stack(torch.meshgrid(u, v, indexing="ij"), dim=-1)
        # The table point at the centre of each grid cell (g * g, 2).  The pixel at cell // 2
        # sits half a pixel off the cell's centre: the average of the two middle ones.
        g, cell = config.grid, n // config.grid
        centres = self.pixels[cell // 2 :: cell, cell // 2 :: cell].reshape(g * g, 2)
        self._cell_centres = (centres + self.pixels[cell // 2 - 1 :: cell, cell // 2 - 1 :: cell].reshape(g * g, 2)) / 2
        kernel = torch.tensor([0.25, 0.5, 0.25])
        self._blur = (kernel[:, None] * kernel[None, :]).expand(2, 1, 3, 3).contiguous()
        # The blur along one axis of the grid, zero-padded as perceive's, as a (g, g) matrix, and its
        # inverse (the blur is separable): locate_toy undoes it.  Its eigenvalues are
        # 0.5 + 0.5 cos(k pi / (g + 1)) > 0, so it is invertible at every grid.
        blur = sum(torch.diag(torch.full((g - abs(k),), w, dtype=torch.float64), k) for k, w in ((-1, 0.25), (0, 0.5), (1, 0.25)))
        self._unblur = torch.linalg.inv(blur).float()
        self._cell_size = torch.tensor([(u1 - u0) / g, (v1 - v0) / g])
        # Each colour's population norm: the toy's share of the PC's activity, the rake the rest.
        self._colour_norms = config.pc_norm * torch.tensor([math.sqrt(config.toy_share), math.sqrt(1.0 - config.toy_share)])[:, None]

    def render(self, q: torch.Tensor, toy: torch.Tensor) -> torch.Tensor:
        """RGB images (B, 3, H, W) in [0, 1] of the arm at ``q`` (B, 7) and the toy at ``toy`` (B, 2)."""
        q = q.reshape(-1, 7)
        toy = toy.reshape(-1, 2).float()
        u, v = self.pixels[:, 0, 0], self.pixels[0, :, 1]
        n, res = q.shape[0], self.config.resolution
        image = torch.tensor(TABLE_RGB)[None, :, None, None].expand(n, 3, res, res).clone()

        def paint(capsules: list[tuple[torch.Tensor, slice, slice]], rgb: Any) -> None:
            """Paint the union (the most covering) of ``capsules`` [(coverage, rows, cols)]."""
            rows = slice(min(c[1].start for c in capsules), max(c[1].stop for c in capsules))
            cols = slice(min(c[2].start for c in capsules), max(c[2].stop for c in capsules))
            coverage = torch.zeros(n, rows.stop - rows.start, cols.stop - cols.start) if rows.stop > rows.start else None
            if coverage is None or cols.stop <= cols.start:
                return
            for part, r, c in capsules:
                block = coverage[:, r.start - rows.start : r.stop - rows.start, c.start - cols.start : c.stop - cols.start]
                torch.maximum(block, part, out=block)
            colour = torch.tensor(rgb, dtype=torch.float32)[None, :, None, None]
            window = image[:, :, rows, cols]
            window.mul_(1 - coverage[:, None]).add_(coverage[:, None] * colour)

        poses = self.arm.frames(q, ARM_LINKS + ("rake_head",))
        joints = torch.stack([to_table(poses[link][..., :3, 3], self.table)[..., :2] for link in ARM_LINKS], 1).float()
        head = poses["rake_head"].float()
        centre = to_table(head[..., :3, 3], self.table)[..., :2]
        across = to_table(head[..., :3, 2], self.table)[..., :2] * (RAKE.head_width / 2)
        hand = joints[:, -1]
        # Painter's order: table, rake, arm, then the toy: the infant keeps its eyes on the
        # toy, so a toy under the rake or the hand is still seen (colour detection needs it).
        paint([
            _capsule_coverage(u, v, hand, centre, RAKE.handle_radius, self.pixel),
            _capsule_coverage(u, v, centre - across, centre + across, RAKE.head_radius, self.pixel),
        ], RAKE.colour[:3])
        paint([
            _capsule_coverage(u, v, joints[:, k], joints[:, k + 1], self.config.arm_radius, self.pixel) for k in range(len(ARM_LINKS) - 1)
        ], _ARM_RGB)
        paint([_capsule_coverage(u, v, toy, toy, self.table.toy_radius, self.pixel)], TOY_RGB)
        return image

    def colour_masks(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour detection: red and green masks (B, H, W) in {0, 1}."""
        r, g, b = image[:, 0], image[:, 1], image[:, 2]
        margin = self.config.colour_margin
        red = (r - torch.maximum(g, b)) > margin
        green = (g - torch.maximum(r, b)) > margin
        return red.float(), green.float()

    def perceive(self, image: torch.Tensor) -> torch.Tensor:
        """The PC layer (B, 2 * grid**2) from an image: pooled colour masks, each at a fixed norm."""
        red, green = self.colour_masks(image)
        cell = self.config.resolution // self.config.grid
        pooled = F.avg_pool2d(torch.stack([red, green], 1), cell)
        # Overlapping receptive fields: neighbouring cells share a blob, so nearby
        # situations get similar codes (what lets a skill's outcome "look like" posture 1).
        pooled = F.conv2d(pooled, self._blur, padding=1, groups=2).flatten(2)  # (B, 2, grid**2)
        pooled = pooled * (self._colour_norms / pooled.norm(dim=-1, keepdim=True).clamp_min(1e-9))
        return pooled.flatten(1)

    def locate_toy(self, pc: torch.Tensor) -> torch.Tensor:
        """Where the toy looks to be (B, 2), from the red half of PC vectors (B, n_pc): the
        centroid of the red cells' centres weighted by their masses before the receptive
        fields' blur (undone here: the zero-padded blur loses a quarter of a border cell's
        mass per axis, which pulled a toy near the view's edge up to 3.3 cm inwards).  Works on
        imagined situations as on seen ones (masses below 0 count as 0); NaN where no toy is
        seen: a seen toy's red half has norm ``pc_norm * sqrt(toy_share)``, and a situation with
        less than half of it (an imagined average of outcomes most of which lost the toy from
        view) shows no toy, rather than one at the centroid of a faint trace."""
        g = self.config.grid
        red = pc.reshape(-1, 2, g * g)[:, 0].clamp_min(0)
        unblur = self._unblur.to(red)
        mass = (unblur @ red.reshape(-1, g, g) @ unblur.T).clamp_min(0).flatten(1)
        total = mass.sum(-1, keepdim=True)
        seen = (red.norm(dim=-1, keepdim=True) >= 0.5 * self._colour_norms[0].to(red)) & (total > 0)
        centroid = mass @ self._cell_centres.to(red) / total.clamp_min(1e-12)
        return torch.where(seen, centroid, torch.full_like(red[:, :2], float("nan")))

    def toy_region(self, pc: torch.Tensor, error: float = LOCALISATION_ERROR) -> tuple[torch.Tensor, torch.Tensor]:
        """Where the toy's centre may be, given PC vectors (B, n_pc): within
        ``error`` (m, default :data:`LOCALISATION_ERROR`) of the rectangle from ``low`` to ``high`` (each
        (B, 2), NaN where no toy is seen).  It is the located toy, except beside the view's edge:
        a toy the edge cuts puts all its red into the border cells (it is narrower than a cell),
        so it is located at their centre whether it is wholly in view or mostly beyond the edge.
        A toy located within half a cell and the error of an edge may therefore be anywhere out
        to a toy's radius beyond that edge (a toy pushed off the view's left edge looked 6 cm
        nearer than it was)."""
        toy = self.locate_toy(pc)
        u0, u1, v0, v1 = self.config.view
        first, last = torch.tensor([u0, v0]).to(toy), torch.tensor([u1, v1]).to(toy)
        zone = self._cell_size.to(toy) / 2 + error
        beyond = self.table.toy_radius
        low = torch.where(toy - first < zone, first - beyond, toy)
        high = torch.where(last - toy < zone, last + beyond, toy)
        return low, high

    @one_thread
    def see(self, q: torch.Tensor, toy: torch.Tensor) -> torch.Tensor:
        """Render and perceive in one call: the PC vector of the arm at ``q`` and the toy at ``toy``."""
        return self.perceive(self.render(q, toy))
