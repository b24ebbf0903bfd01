"""Pictures of the model: the arm and rake in 3D, what the camera sees, the skills, the maps.

Every function returns a :class:`matplotlib.figure.Figure` built directly (with an
Agg canvas), never through ``pyplot``'s global state, so it works headless, in
scripts, tests and notebooks (a notebook displays a returned figure); write one
with :func:`save`.

>>> from imagery.pictures import arm_figure, save
>>> from imagery.playground import shared_playground
>>> playground = shared_playground()
>>> save(arm_figure(playground, playground.postures, playground.toy_start), "postures.png")

Table views are drawn as the infant sees the table (and as the camera image is
laid out, :class:`~imagery.vision.Camera`): forward (``u``) up the page, the
robot's left (``+v``) on the left, so the horizontal axis shows ``v`` decreasing
to the right.  3D views are in table coordinates (``u``, ``v``, ``h``) with
equal aspect.

The 3D arm is drawn with the official iCub meshes the URDF refers to
(``package://iCub/meshes/...``, resolved in ``icub-models``' share folder;
:func:`imagery.body.arm_meshes`), decimated by vertex clustering to a few thousand triangles and painted in greys
(the iCub's red parts would be confused with the red toy), over a skeleton of
the link-frame origins; the chest's mesh is left out (it would hide the shoulder).  When the meshes cannot be found or read, the skeleton
alone is drawn.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Sequence, Union

import numpy as np
import numpy.typing as npt
import torch
from matplotlib import rcParams
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from . import tasks
from .body import JOINT_NAMES, RAKE, arm_meshes
from .config import AGES, INFANT_ONSET_MONTHS, SIMULATIONS, TRIALS_AGE
from .events import EVENTS
from .sequencing import CHILDREN, TEST_POSTURES
from .files import atomic_path, output_target
from .vision import ARM_LINKS, TABLE_RGB, TOY_RGB
from .world import POSTURES, head_bar, to_table, to_table_frame

if TYPE_CHECKING:
    from .infant import Infant
    from .playground import Outcome, Playground

#: What the figures take as an array: a tensor, or anything numpy takes.
Array = Union[torch.Tensor, npt.ArrayLike]

__all__ = [
    "POSTURE_NAMES",
    "arm_figure",
    "camera_figure",
    "skills_figure",
    "affordance_figure",
    "rollout_animation",
    "animate",
    "experiment_figure",
    "longitudinal_figure",
    "experiment_caption",
    "infant_title",
    "save",
]

#: Short names of the four tool-use situations (:data:`imagery.world.POSTURE_TARGETS`).
POSTURE_NAMES = {
    1: "tool behind toy",
    2: "tool behind toy, shifted right",
    3: "tool behind toy, shifted left",
    4: "tool far from toy",
}

_SKELETON = "0.45"
_RAKE_RGB = RAKE.colour[:3]
_LIGHT = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])


def _canvas(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix), creating the folders; returns the path.
    Atomically, and only over a regular file (:func:`imagery.files.atomic_path`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=path.suffix.lstrip(".") or rcParams["savefig.format"])
    return path


def _numpy(x: Array) -> np.ndarray:
    return x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)


def infant_title(infant: Infant) -> str:
    """What a picture of ``infant`` shows, for its title: age, seed, and every option of its
    config that differs from the default (dotted names), so that a variant is never
    mistaken for the default infant; "not developed" before stage A."""
    from .config import InfantConfig, to_dict

    def flat(data: dict, prefix: str = "") -> dict:
        out: dict = {}
        for key, value in data.items():
            out.update(flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
        return out

    ours, default = flat(to_dict(infant.config)), flat(to_dict(InfantConfig()))
    changed = [f"{name}={ours[name]}" for name in ours if ours[name] != default.get(name)]
    title = f"{infant.age_months}-month infant (seed {infant.seed})"
    if not infant.developed:
        title += ", not developed"
    return title + (f", config: {', '.join(changed)}" if changed else ", default config")


def _scenes(q: Array, toy: Array) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint configurations (K, 7) float32 and toy positions (K, 2); a single toy is shared."""
    q = torch.as_tensor(q, dtype=torch.float32)
    q = q.reshape(1, -1) if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != len(JOINT_NAMES):
        raise ValueError(f"q must have shape ({len(JOINT_NAMES)},) or (K, {len(JOINT_NAMES)}), got {tuple(q.shape)}")
    toy = torch.as_tensor(toy, dtype=torch.float32)
    toy = toy.reshape(1, 2) if toy.ndim == 1 else toy
    if toy.ndim != 2 or toy.shape[1] != 2 or toy.shape[0] not in (1, q.shape[0]):
        raise ValueError(f"toy must have shape (2,) or ({q.shape[0]}, 2), got {tuple(toy.shape)}")
    return q, toy.expand(q.shape[0], 2)


def _titles(titles: Iterable[str] | None, playground: Playground, q: torch.Tensor) -> list[str]:
    k = q.shape[0]
    if titles is not None:
        titles = list(titles)
        if len(titles) != k:
            raise ValueError(f"{len(titles)} titles for {k} scenes")
        return titles
    out = []
    for row in q:
        match = (playground.postures - row).abs().amax(dim=1) < 1e-5
        p = int(match.nonzero()[0]) + 1 if bool(match.any()) else None
        out.append(f"posture {p}: {POSTURE_NAMES[p]}" if p is not None else None)
    return [t if t is not None else f"scene {i + 1}" for i, t in enumerate(out)]


def _shade(triangles: np.ndarray, rgb: Array) -> np.ndarray:
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True).clip(1e-12)
    light = 0.35 + 0.65 * np.abs(normal @ _LIGHT)
    return np.clip(np.asarray(rgb)[None] * light[:, None], 0, 1)


# -- 1. the arm in 3D -------------------------------------------------------------------------

def _disc(centre: Sequence[float] | np.ndarray, radius: float, h: float = 0.0, n: int = 40) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.full(n, h)], -1)


def arm_figure(playground: Playground, q: Array, toy: Array, titles: Iterable[str] | None = None, meshes: bool = True, elev: float = 32.0, azim: float = -128.0,
               top_view: bool = False) -> Figure:
    """The arm holding the rake over the table, one 3D panel per configuration.

    ``q`` (7,) or (K, 7) joint configurations, ``toy`` (2,) or (K, 2) toy
    positions.  Each panel shows, in table coordinates: the skeleton of the link
    origins (grey), the iCub meshes when ``meshes`` and they are available, RGB
    axes of the hand frame, the green rake (handle and head bar), the table patch
    the camera sees, the red toy and the dashed reach zone.  With ``top_view``, a
    second row shows each scene from above (the table as the camera frames it,
    ``u`` up the page): where the rake's head lies against the toy, which the 3D
    view's perspective hides.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    q, toy = _scenes(q, toy)
    titles = _titles(titles, playground, q)
    arm, table, camera = playground.arm, playground.table.config, playground.camera.config
    links = tuple(n for n in arm.link_names if not n.startswith("rake"))
    with torch.no_grad():
        poses = arm.frames(q.double(), arm.link_names)
    frames = {n: _numpy(to_table_frame(poses[n], table)) for n in arm.link_names}  # (K, 4, 4) in table coordinates
    mesh_parts = arm_meshes(arm) if meshes else None

    u0, u1, v0, v1 = camera.view
    lim_u, lim_v, lim_h = (min(u0, -0.1), u1), (v0, max(v1, 0.12)), (0.0, 0.36)
    k = q.shape[0]
    rows = 2 if top_view else 1
    fig = _canvas((5.2 * k, 5.0 + 4.6 * (rows - 1)))
    for i in range(k):
        ax = fig.add_subplot(rows, k, i + 1, projection="3d")
        ax.computed_zorder = False
        # Table: the patch of table the camera sees.
        corners = np.array([[u0, v0, 0], [u1, v0, 0], [u1, v1, 0], [u0, v1, 0]])
        ax.add_collection3d(Poly3DCollection([corners], facecolor=(*TABLE_RGB, 0.35), edgecolor=(*TABLE_RGB, 0.9), zorder=0))
        ring = _disc(table.reach_centre, table.reach_radius, n=120)
        inside = (ring[:, 0] >= lim_u[0]) & (ring[:, 0] <= lim_u[1]) & (ring[:, 1] >= lim_v[0]) & (ring[:, 1] <= lim_v[1])
        ring[~inside] = np.nan
        ax.plot(*np.vstack([ring, ring[:1]]).T, ls="--", color="0.3", lw=1, zorder=1, label="reach zone")
        t = _numpy(toy[i])
        ax.add_collection3d(Poly3DCollection([_disc(t, table.toy_radius, 0.002)], facecolor=TOY_RGB, edgecolor="darkred", zorder=2))
        ax.scatter([t[0]], [t[1]], [0.004], color=TOY_RGB, s=25, depthshade=False, zorder=2, label="toy")
        # Meshes, one collection so that all triangles are depth-sorted together.
        if mesh_parts:
            tris, colours = [], []
            for name, local, rgb in mesh_parts:
                pose = frames[name][i]
                world = local @ pose[:3, :3].T + pose[:3, 3]
                tris.append(world)
                colours.append(_shade(world, rgb))
            ax.add_collection3d(Poly3DCollection(np.concatenate(tris), facecolors=np.concatenate(colours), edgecolor="none", zorder=3))
        # Skeleton: the link origins joined.
        origins = np.stack([frames[n][i][:3, 3] for n in links])
        skeleton = ax.plot(*origins.T, color=_SKELETON if not mesh_parts else "0.15", lw=5 if not mesh_parts else 1.5,
                           marker="o", ms=4 if not mesh_parts else 3, zorder=4, label="arm (link origins)", solid_capstyle="round")[0]
        skeleton.set_gid("skeleton")
        # Hand frame axes.
        hand = frames["r_hand"][i]
        axes = [[hand[:3, 3], hand[:3, 3] + 0.06 * hand[:3, j]] for j in range(3)]
        ax.add_collection3d(Line3DCollection(axes, colors=["r", "g", "b"], linewidths=2, zorder=6))
        # Rake: handle from the hand to the head, the head bar across it.
        head = frames["rake_head"][i]
        grip = frames["rake_handle"][i][:3, 3]
        across = head[:3, 2] * RAKE.head_width / 2
        ax.plot(*np.stack([grip, head[:3, 3]]).T, color=_RAKE_RGB, lw=3, zorder=5, label="rake")
        ax.plot(*np.stack([head[:3, 3] - across, head[:3, 3] + across]).T, color=_RAKE_RGB, lw=5, zorder=5, solid_capstyle="butt")
        ax.set_xlim(*lim_u)
        ax.set_ylim(*lim_v)
        ax.set_zlim(*lim_h)
        ax.set_box_aspect((lim_u[1] - lim_u[0], lim_v[1] - lim_v[0], lim_h[1] - lim_h[0]), zoom=1.1)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("u forward (m)", labelpad=2)
        ax.set_ylabel("v left (m)", labelpad=2)
        ax.set_zlabel("h (m)", labelpad=0)
        ax.tick_params(labelsize=7, pad=0)
        ax.set_title(titles[i], fontsize=10)
        if i == 0:
            ax.legend(loc="upper left", fontsize=7, frameon=False)
        if top_view:
            _top_panel(fig.add_subplot(rows, k, k + i + 1), playground, {n: f[i] for n, f in frames.items()}, links, t,
                       f"{titles[i]}\nfrom above", legend=(i == 0))
    fig.subplots_adjust(left=0.0 if not top_view else 0.04, right=1.0, wspace=0.12 if not top_view else 0.25,
                        hspace=0.12, bottom=0.02 if not top_view else 0.05, top=0.95)
    return fig


def _top_panel(ax: Axes, playground: Playground, frames: dict, links: Sequence[str], toy: np.ndarray, title: str, legend: bool) -> None:
    """One scene seen from above, in table coordinates (``frames``: each link's (4, 4) pose there):
    the arm's link origins, the rake's handle and head bar, the toy and the reach zone."""
    table, view = playground.table.config, playground.camera.config.view
    u0, u1, v0, v1 = view
    ax.add_patch(Rectangle((v0, u0), v1 - v0, u1 - u0, fc=(*TABLE_RGB, 0.35), ec=(*TABLE_RGB, 0.9), zorder=0, label="table the camera sees"))
    ax.add_patch(Circle(table.reach_centre[::-1], table.reach_radius, fill=False, ls="--", color="0.35", lw=1, label="reach zone"))
    ax.add_patch(Circle(toy[::-1], table.toy_radius, fc=TOY_RGB, ec="darkred", zorder=4, gid="top:toy", label="toy"))  # type: ignore[arg-type]  # a (2,) array
    origins = np.stack([frames[n][:3, 3] for n in links])
    ax.plot(origins[:, 1], origins[:, 0], "-o", color=_SKELETON, lw=3, ms=4, zorder=2, gid="top:arm", label="arm (link origins)")
    head, grip = frames["rake_head"], frames["rake_handle"][:3, 3]
    across = head[:3, 2] * RAKE.head_width / 2
    ends = np.stack([head[:3, 3] - across, head[:3, 3] + across])
    ax.plot([grip[1], head[1, 3]], [grip[0], head[0, 3]], color=_RAKE_RGB, lw=2, zorder=3, label="rake")
    ax.plot(ends[:, 1], ends[:, 0], color=_RAKE_RGB, lw=5, solid_capstyle="butt", zorder=3, gid="top:rake-head")
    _table_axes(ax, (min(u0, -0.1), u1, v0, max(v1, 0.12)))  # the shoulder too, as in the 3D view
    ax.set_title(title, fontsize=10)
    if legend:
        ax.legend(loc="lower right", fontsize=7, framealpha=0.8)


# -- 2. what the camera sees ------------------------------------------------------------------

def _table_axes(ax: Axes, view: tuple[float, float, float, float], xlabel: bool = True, ylabel: bool = True) -> None:
    u0, u1, v0, v1 = view
    ax.set_xlim(v1, v0)
    ax.set_ylim(u0, u1)
    ax.set_aspect("equal")
    if xlabel:
        ax.set_xlabel("v (m, robot's left +)", fontsize=8)
    if ylabel:
        ax.set_ylabel("u (m, forward)", fontsize=8)
    ax.tick_params(labelsize=7)


def camera_figure(playground: Playground, q: Array, toy: Array, titles: Iterable[str] | None = None) -> Figure:
    """Per scene (a row): the rendered camera image, the red and green colour masks, and
    the PC vector as two heatmaps (red half: toy, green half: rake), with the toy
    located from the PC (:meth:`Camera.locate_toy`) marked with a cross.

    ``q`` (7,) or (K, 7), ``toy`` (2,) or (K, 2).  All panels are in table
    coordinates: far at the top, the robot's left on the left.
    """
    q, toy = _scenes(q, toy)
    titles = _titles(titles, playground, q)
    camera = playground.camera
    view = camera.config.view
    g = camera.config.grid
    with torch.no_grad():
        image = camera.render(q, toy)
        red, green = camera.colour_masks(image)
        pc = camera.perceive(image)
        located = _numpy(camera.locate_toy(pc))
    u0, u1, v0, v1 = view
    extent = (v1, v0, u0, u1)  # columns run +v -> -v, rows far (u1) -> near (u0)
    k = q.shape[0]
    fig = _canvas((15.0, 3.4 * k + 0.2))
    grid = fig.add_gridspec(k, 4, wspace=0.45, hspace=0.42)
    for i in range(k):
        axes = [fig.add_subplot(grid[i, j]) for j in range(4)]
        rgb = image[i].permute(1, 2, 0).numpy()
        axes[0].imshow(rgb, extent=extent, origin="upper", interpolation="nearest")
        axes[0].set_title(f"{titles[i]}\ncamera image", fontsize=9)
        masks = np.stack([red[i].numpy(), green[i].numpy(), np.zeros_like(red[i].numpy())], -1)
        axes[1].imshow(masks, extent=extent, origin="upper", interpolation="nearest")
        axes[1].set_title(f"colour detection\nred {int(red[i].sum())} px, green {int(green[i].sum())} px", fontsize=9)
        cells = pc[i].reshape(2, g, g).numpy()
        for j, (half, cmap, name) in enumerate(((0, "Reds", "toy (red)"), (1, "Greens", "rake (green)"))):
            ax = axes[2 + j]
            shown = ax.imshow(cells[half], extent=extent, origin="upper", interpolation="nearest", cmap=cmap, vmin=0)
            ax.set_title(f"PC {name}\n{g}x{g} cells", fontsize=9)
            fig.colorbar(shown, cax=ax.inset_axes([1.04, 0.0, 0.05, 1.0])).ax.tick_params(labelsize=7)  # type: ignore[arg-type]
        for j, ax in enumerate(axes):
            _table_axes(ax, view, xlabel=(i == k - 1), ylabel=(j == 0))
            if j != 1:
                ax.plot(*located[i][::-1], marker="+", color="cyan" if j < 2 else "k", ms=12, mew=2, ls="none",
                        label="toy located from PC")
        axes[1].plot(*located[i][::-1], marker="+", color="cyan", ms=12, mew=2, ls="none")
        if i == 0:
            axes[0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    return fig


# -- 3. the skills ------------------------------------------------------------------------------

def _skill_colours(n: int) -> list:
    from matplotlib import colormaps

    palette = colormaps["tab10"].colors  # type: ignore[attr-defined]  # a ListedColormap
    # Skip tab10's green and red: those are the rake's and the toy's colours.
    palette = [c for j, c in enumerate(palette) if j not in (2, 3)]
    return [palette[j % len(palette)] for j in range(n)]


def skills_figure(infant: Infant) -> Figure:
    """One panel per skill (rows) and posture (columns): the skill performed from the
    posture (all skills x postures in one batched rollout): the rake head's path (start
    marked o, end s), the toy's start (hollow red circle), path (dotted) and end (filled
    red), the rake head at the posture, the reach zone dashed; each panel's title says
    the posture and whether the toy was retrieved."""
    playground = infant.playground
    table, view = playground.table.config, playground.camera.config.view
    skills = list(infant.skills)
    n, postures = len(skills), playground.postures
    if n:
        dmps = torch.tensor([s.dmp for s in skills])
        theta = infant.theta[dmps].repeat_interleave(len(postures), dim=0)
        start = postures.repeat(n, 1)
        with torch.no_grad():
            outcome = playground.perform(theta, start)
        paths = _numpy(outcome.rollout.rake).reshape(n, len(postures), -1, 3)
        toy_paths = _numpy(outcome.rollout.toy).reshape(n, len(postures), -1, 2)
        retrieved = tasks.retrieved(outcome.toy_end, playground.table.config).reshape(n, len(postures))
    colours = _skill_colours(n)
    toy0 = np.asarray(table.toy_start)
    rows = max(n, 1)
    fig = _canvas((11.0, 1.0 + 2.3 * rows))
    grid = fig.add_gridspec(rows, len(postures), wspace=0.08, hspace=0.45)
    with torch.no_grad():
        pose0, _ = playground.table.rake_pose(postures.double())
    pose0 = _numpy(pose0)
    for r in range(rows):
        for p in range(len(postures)):
            ax = fig.add_subplot(grid[r, p])
            ax.add_patch(Circle(table.reach_centre[::-1], table.reach_radius, fill=False, ls="--", color="0.35", lw=1))
            bar = head_bar(pose0[p])
            ax.plot(bar[:, 1], bar[:, 0], color=_RAKE_RGB, lw=4, alpha=0.6, solid_capstyle="butt", gid="rake-start")
            ax.add_patch(Circle(toy0[::-1], table.toy_radius, fill=False, ec=TOY_RGB, lw=1.5, zorder=4))  # type: ignore[arg-type]
            _table_axes(ax, view, xlabel=(r == rows - 1), ylabel=(p == 0))
            if not n:
                ax.set_title(f"{p + 1}: {POSTURE_NAMES[p + 1]}\nno skills yet", fontsize=8)
                continue
            skill, path = skills[r], paths[r, p]
            ax.plot(path[:, 1], path[:, 0], color=colours[r], lw=1.8, gid=f"path:{skill.event}", zorder=3)
            ax.plot(path[0, 1], path[0, 0], marker="o", color=colours[r], ms=5, ls="none", zorder=3)
            ax.plot(path[-1, 1], path[-1, 0], marker="s", color=colours[r], ms=4, ls="none", zorder=3)
            end = toy_paths[r, p, -1]
            if np.linalg.norm(end - toy0) > 1e-4:
                ax.plot(toy_paths[r, p, :, 1], toy_paths[r, p, :, 0], color=TOY_RGB, lw=0.8, ls=":", zorder=4)
            ax.add_patch(Circle(end[::-1], table.toy_radius, fc=TOY_RGB, ec="0.2", lw=1, alpha=0.75, zorder=5))
            verdict = "retrieved" if bool(retrieved[r, p]) else "not retrieved"
            ax.set_title(f"{p + 1}: {POSTURE_NAMES[p + 1]}\n{verdict}", fontsize=8, color="black" if verdict == "retrieved" else "0.4")
            if p == 0:
                ax.text(-0.42, 0.5, f"DMP {skill.dmp}\n{skill.event}\ncompetence {skill.competence:.2f}", transform=ax.transAxes,
                        rotation=90, ha="center", va="center", fontsize=8, color=colours[r])
    legend = [
        Line2D([], [], color="0.3", marker="o", ls="none", label="head path start"),
        Line2D([], [], color="0.3", marker="s", ls="none", ms=4, label="head path end"),
        Line2D([], [], color=_RAKE_RGB, lw=4, alpha=0.6, label="rake head at posture"),
        Line2D([], [], marker="o", ls="none", mfc="none", mec=TOY_RGB, ms=9, label="toy start"),
        Line2D([], [], marker="o", ls="none", mfc=TOY_RGB, mec="0.3", ms=9, label="toy end"),
        Line2D([], [], color="0.35", ls="--", label="reach zone"),
    ]
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(textwrap.fill(f"Skills of the {infant_title(infant)}: one row per skill, its rake-head path from each posture", 110),
                 fontsize=11)
    fig.subplots_adjust(left=0.12, right=0.99, bottom=0.9 / (1.0 + 2.3 * rows), top=1 - 0.95 / (1.0 + 2.3 * rows))
    return fig


# -- 3b. a rollout, moving ------------------------------------------------------------------------

def rollout_animation(playground: Playground, theta: torch.Tensor, start: torch.Tensor, path: str | Path, title: str = "",
                      every: int = 5, fps: int = 20, dpi: int = 70) -> Path:
    """Write a GIF of one movement seen from above: the arm (its joints projected on the
    table), the green rake (handle and head bar), the red toy, the reach zone.

    ``theta`` (35,) is a skill's parameters and ``start`` (7,) the arm's start, as for
    :meth:`~imagery.playground.Playground.perform` (which runs the physics); every
    ``every``-th control step is a frame (matplotlib's PillowWriter).
    """
    with torch.no_grad():
        outcome = playground.perform(theta.reshape(1, -1), start.reshape(1, -1))
    return animate(playground, outcome, path, title, every, fps, dpi)


def animate(playground: Playground, outcome: Outcome, path: str | Path, title: str = "", every: int = 5, fps: int = 20, dpi: int = 70) -> Path:
    """Write a GIF of the first movement of ``outcome`` (what ``playground.perform`` returned),
    as :func:`rollout_animation` draws it: what is animated is exactly that rollout."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    table, view = playground.table.config, playground.camera.config.view
    with torch.no_grad():
        q = outcome.rollout.q[0, ::every].float()
        frames = playground.arm.frames(q, ARM_LINKS + ("rake_head",))
    joints = torch.stack([to_table(frames[link][:, :3, 3], table)[:, :2] for link in ARM_LINKS], 1).numpy()
    pose = _numpy(outcome.rollout.rake[0, ::every])
    toy = _numpy(outcome.rollout.toy[0, ::every])
    hand = joints[:, -1]
    fig = _canvas((4.2, 4.2))
    ax = fig.add_subplot()
    _table_axes(ax, view)
    ax.add_patch(Circle(table.reach_centre[::-1], table.reach_radius, fill=False, ls="--", color="0.35", lw=1))
    arm_line = ax.plot([], [], "-o", color="0.45", lw=3, ms=4)[0]
    handle = ax.plot([], [], color=_RAKE_RGB, lw=2)[0]
    bar = ax.plot([], [], color=_RAKE_RGB, lw=5, solid_capstyle="butt")[0]
    disc = ax.add_patch(Circle(toy[0][::-1], table.toy_radius, fc=TOY_RGB, ec="0.2", zorder=5))
    retrieved = bool(tasks.retrieved(outcome.toy_end[:1], playground.table.config)[0])
    label = ax.text(0.02, 0.02, "", transform=ax.transAxes, fontsize=8)
    ax.set_title(title or f"a rollout, {len(q)} frames", fontsize=9)
    fig.tight_layout()

    def draw(k: int) -> tuple:
        arm_line.set_data(joints[k, :, 1], joints[k, :, 0])
        ends = head_bar(pose[k])
        bar.set_data(ends[:, 1], ends[:, 0])
        handle.set_data([hand[k, 1], pose[k, 1]], [hand[k, 0], pose[k, 0]])
        disc.center = (toy[k, 1], toy[k, 0])  # type: ignore[attr-defined]  # a Circle
        end = len(q) - 1
        label.set_text(f"t = {k * every * playground.dmp.dt:.2f} s" + (("  toy retrieved" if retrieved else "  toy not retrieved") if k == end else ""))
        return arm_line, handle, bar, disc, label

    animation = FuncAnimation(fig, draw, frames=len(q), blit=False)
    path = output_target(path)  # Pillow writes in place (its format comes from the name): only over a regular file
    animation.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    return path


# -- 4. the maps ----------------------------------------------------------------------------------

def _heatmap(fig: Figure, ax: Axes, data: np.ndarray, xlabels: Sequence[str], ylabels: Sequence[str], title: str, cmap: str, unit: str) -> None:
    vmax = max(1.0, float(np.nanmax(data))) if data.size else 1.0
    shown = ax.imshow(data, cmap=cmap, vmin=min(0.0, float(np.nanmin(data))), vmax=vmax, aspect="auto")
    for (r, c), value in np.ndenumerate(data):
        colour = "white" if (value - shown.norm.vmin) / (vmax - shown.norm.vmin + 1e-12) > 0.55 else "black"  # type: ignore[operator]
        ax.text(c, r, f"{value:.2f}", ha="center", va="center", fontsize=8, color=colour)
    ax.set_xticks(range(data.shape[1]), xlabels, fontsize=8, rotation=45, ha="right", rotation_mode="anchor")
    ax.set_yticks(range(data.shape[0]), ylabels, fontsize=8)
    ax.set_title(title, fontsize=10)
    bar = fig.colorbar(shown, ax=ax, fraction=0.05, pad=0.02)
    bar.ax.tick_params(labelsize=7)
    bar.set_label(unit, fontsize=7)


def affordance_figure(infant: Infant) -> Figure:
    """C1 (affordance, PC -> PMC) for postures x 10 DMPs, and C2 (goals, PC -> HIP) for
    postures x 6 events, on each posture's view with the toy at its start."""
    playground = infant.playground
    views = playground.posture_view(torch.tensor(sorted(POSTURES)))
    with torch.no_grad():
        c1 = _numpy(infant.affordance(views))
        c2 = _numpy(infant.goals(views))
    by_dmp = {s.dmp: s.event for s in infant.skills}
    dmp_labels = [f"DMP {d}: {by_dmp.get(d, 'free')}" for d in range(c1.shape[1])]
    acquired = {s.event for s in infant.skills}
    enabled = set(infant.im_detectors)
    goal_labels = [e + (" (skill)" if e in acquired else "" if e in enabled else " (off)") for e in EVENTS[: c2.shape[1]]]
    postures = [f"{p}: {POSTURE_NAMES[p]}" for p in sorted(POSTURES)]
    fig = _canvas((14.0, 4.0))
    grid = fig.add_gridspec(1, 2, width_ratios=[c1.shape[1] + 1.5, c2.shape[1] + 1.5], wspace=0.08)
    left, right = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    _heatmap(fig, left, c1, dmp_labels, postures, "C1 affordance (PC -> PMC): each DMP's estimated success\nat its event (delta rule on rates in [0, 1]; a linear read-out can leave [0, 1])",
             "YlGnBu", "PMC activation (estimated success rate)")
    _heatmap(fig, right, c2, goal_labels, [""] * len(postures), "C2 goals (PC -> HIP): is the event known reachable\n(trained towards 1 on successes; can exceed 1)",
             "YlGnBu", "HIP activation (1 = known reachable)")
    left.set_xlabel("PMC neuron (DMP: its skill's event)", fontsize=8)
    right.set_xlabel("HIP neuron (event)", fontsize=8)
    fig.suptitle(textwrap.fill(f"{infant_title(infant)}: activations on the four postures' views", 140), fontsize=11, y=1.02)
    return fig


# -- 5. the experiment -----------------------------------------------------------------------------

def _age_panel(ax: Axes, simulation: str, posture: int, title: str | None, ylabel: str | None, margin: float) -> None:
    """A development panel's frame: the ages (or training levels) of ``simulation`` across, success
    from 0 to 1 up (``margin`` beyond), the infants' onset month marked at posture 4."""
    if posture == 4:
        ax.axvline(INFANT_ONSET_MONTHS, color="k", linestyle=":", linewidth=1)
    if title is not None:
        ax.set_title(title, fontsize=10)
    if ylabel is not None:
        ax.set_ylabel(ylabel, fontsize=9)
    ax.set_xlabel("age (months)", fontsize=9)
    ax.set_xticks(sorted(AGES) if simulation == "im" else sorted(TRIALS_AGE.values()))
    ax.set_ylim(-margin, 1 + margin)
    ax.grid(alpha=0.3)


def experiment_figure(table: list[dict], tests: int | None = None) -> Figure:
    """The experiment (:func:`imagery.experiment.run`'s ``figure.png``): success against age, one panel per simulation (rows) and posture (columns), with error bars.

    ``table``: the rows of ``summary.csv`` (:func:`imagery.experiment.summarise`);
    ``tests``: test trials per infant and condition, said in the caption when given.
    Each panel has the reactive and the planning child, each point its condition's
    success rate with its 95% Wilson interval over the pooled test trials as an error
    bar (the two children side by side, a little apart).  What infants do
    (Rat-Fischer et al. 2012, as the thesis reports it) is written in, not plotted:
    their success rates per age are not available here, and the caption says so.
    """
    fig = _canvas((10, 7.6))
    axes = fig.subplots(2, 2, sharey=True, squeeze=False)
    rows = {"im": "Simulation 1: IM maturation\n(IM detectors grow with age)", "planning": "Simulation 2: planning maturation\n(training trials grow with age)"}
    columns = {1: "posture 1: tool behind toy", 4: "posture 4: tool far from toy"}
    infants = {1: "infants (not plotted): succeed from 14 months", 4: "infants (not plotted): first spontaneous\nsuccesses at 18 months"}
    styles = dict(zip(CHILDREN, (("tab:blue", "o", -0.15), ("tab:orange", "s", 0.15))))
    for i, simulation in enumerate(SIMULATIONS):
        for j, posture in enumerate(TEST_POSTURES):
            ax = axes[i][j]
            for child, (colour, marker, shift) in styles.items():
                chosen = [r for r in table if r["simulation"] == simulation and r["child"] == child and r["posture"] == posture]
                if not chosen:
                    continue
                ages = [r["age_months"] + shift for r in chosen]
                rate = [r["success_rate"] for r in chosen]
                below = [r["success_rate"] - r["ci_low"] for r in chosen]
                above = [r["ci_high"] - r["success_rate"] for r in chosen]
                ax.errorbar(ages, rate, yerr=[below, above], color=colour, marker=marker, capsize=3, lw=1.5, label=f"{child} child")
            ax.text(0.02, 0.97, infants[posture], transform=ax.transAxes, fontsize=8, va="top", color="0.25")
            _age_panel(ax, simulation, posture, columns[posture] if i == 0 else None,
                       f"{rows[simulation]}\nsuccess rate (95% CI)" if j == 0 else None, margin=0.02)
    handles, labels = next((ax.get_legend_handles_labels() for row in axes for ax in row if ax.get_legend_handles_labels()[0]), ([], []))
    fig.tight_layout(rect=(0, 0.13, 1, 1))
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9, frameon=False, bbox_to_anchor=(0.5, 0.085))
    fig.text(0.5, 0.005, experiment_caption(table, tests), ha="center", va="bottom", fontsize=8, color="0.2", wrap=True)
    return fig


def longitudinal_figure(curves: list[dict], cross_sectional: list[dict] | None = None, posture: int = 4) -> Figure:
    """The longitudinal design (its ``figure.png``): every infant's success against age at
    ``posture``, one thin line per infant (as Fagard, Rat-Fischer & O'Regan 2014 show their
    infants), the population mean over them in black, one panel per hypothesis (rows) and
    child (columns).

    ``curves``: the rows of ``curves.csv`` (numbers, or the strings ``csv`` reads).
    ``cross_sectional``: the rows of a cross-sectional ``summary.csv``, drawn beside the
    longitudinal mean in each panel (dashed, with their Wilson intervals).  Each infant's
    line is shifted up or down a little (at most 0.015) so that equal curves stay visible.
    """
    fig = _canvas((10, 7))
    axes = fig.subplots(2, 2, sharey=True, squeeze=False)
    rows = {"im": "IM maturation\n(detectors arrive with age)", "planning": "planning maturation\n(practice accumulates)"}
    for i, hypothesis in enumerate(SIMULATIONS):
        for j, child in enumerate(CHILDREN):
            ax = axes[i][j]
            mine = [r for r in curves if r["hypothesis"] == hypothesis and r["child"] == child and int(r["posture"]) == posture]
            infants = sorted({int(r["infant"]) for r in mine})
            by_age: dict[int, list[float]] = {}
            for k, infant in enumerate(infants):
                curve = sorted((int(r["age_months"]), int(r["successes"]) / int(r["tests"])) for r in mine if int(r["infant"]) == infant)
                for age, rate in curve:
                    by_age.setdefault(age, []).append(rate)
                shift = 0.015 * (2 * k / max(len(infants) - 1, 1) - 1) if len(infants) > 1 else 0.0
                ax.plot([a for a, _ in curve], [r + shift for _, r in curve], color="tab:blue", alpha=max(0.15, min(0.6, 6 / max(len(infants), 1))), lw=0.8)
            if by_age:
                ages = sorted(by_age)
                ax.plot(ages, [sum(by_age[a]) / len(by_age[a]) for a in ages], color="k", marker="o", lw=2.2, label=f"longitudinal mean ({len(infants)} infants)")
            beside = [r for r in cross_sectional or () if r["simulation"] == hypothesis and r["child"] == child and int(r["posture"]) == posture]
            if beside:
                beside.sort(key=lambda r: int(r["age_months"]))
                rate = [float(r["success_rate"]) for r in beside]
                ax.errorbar([int(r["age_months"]) + 0.2 for r in beside], rate,
                            yerr=[[x - float(r["ci_low"]) for x, r in zip(rate, beside)], [float(r["ci_high"]) - x for x, r in zip(rate, beside)]],
                            color="tab:red", marker="s", linestyle="--", capsize=3, lw=1.5,
                            label=f"cross-sectional ({int(beside[0]['n_infants'])} infants per age, 95% Wilson CI)")
            _age_panel(ax, hypothesis, posture, f"{child} child, posture {posture}: {POSTURE_NAMES[posture]}" if i == 0 else None,
                       f"{rows[hypothesis]}\nsuccess rate" if j == 0 else None, margin=0.04)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="best", frameon=False)
    fig.tight_layout()
    return fig


def experiment_caption(table: list[dict], tests: int | None = None) -> str:
    """What each point of :func:`experiment_figure` is: n (infants per condition, tests per
    infant), what the intervals are, and that the infants' own rates are not shown."""
    sizes = sorted({int(r["n_infants"]) for r in table})
    n = "no infants" if not sizes else f"n = {sizes[0]}" if len(sizes) == 1 else f"n = {sizes[0]}-{sizes[-1]}"
    per = f" x {tests} test trials each" if tests is not None else ""
    return textwrap.fill(
        f"Each point: one condition's success rate, {n} simulated infants per condition{per}, trials pooled; "
        "bars: 95% Wilson interval over those pooled trials (it understates the spread between infants; "
        "steps.csv has bootstrap intervals over infants). Infants' success rates (Rat-Fischer et al. 2012) "
        "are not shown: their published figures are not available here; the grey text is what the thesis reports of them.",
        150,
    )
