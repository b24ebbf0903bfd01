"""Pictures: each figure is written as a real PNG and shows the model's own numbers."""

import numpy as np
import pytest
import torch
from matplotlib import _pylab_helpers
from matplotlib.image import imread

from imagery import body, pictures, tasks
from imagery.config import DevelopmentConfig, InfantConfig
from imagery.events import EVENTS
from imagery.infant import Infant
from imagery.playground import shared_playground
from imagery.world import to_table

# Stage A kept tiny (about a second): a few skills are enough to draw.
# (min_epochs=1 would be cheaper but crashes development.learn: see the report.)
TINY = InfantConfig(development=DevelopmentConfig(max_exploration_batches=4, epochs=2, min_epochs=2, competence_rollouts=2))


@pytest.fixture(scope="module")
def playground():
    return shared_playground()


@pytest.fixture(scope="module")
def infant():
    infant = Infant(22, 0, TINY).develop()
    assert infant.skills, "the tiny development should find at least one skill"
    return infant


def check_png(path, min_bytes=10_000):
    assert path.is_file()
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > min_bytes
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    # Not a blank canvas.
    assert float(image[..., :3].std()) > 0.01


def test_figures_stay_out_of_pyplot(playground, tmp_path):
    fig = pictures.camera_figure(playground, playground.postures[:1], playground.toy_start)
    assert _pylab_helpers.Gcf.get_all_fig_managers() == []
    path = pictures.save(fig, tmp_path / "deep" / "er" / "camera.png")
    assert path == tmp_path / "deep" / "er" / "camera.png"
    check_png(path)


def test_arm_figure_four_postures(playground, tmp_path):
    fig = pictures.arm_figure(playground, playground.postures, playground.toy_start)
    check_png(pictures.save(fig, tmp_path / "arm.png"))
    axes = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(axes) == 4
    arm = playground.arm
    links = [n for n in arm.link_names if not n.startswith("rake")]
    frames = arm.frames(playground.postures.double(), tuple(links))
    for k, ax in enumerate(axes):
        assert ax.get_title() == f"posture {k + 1}: {pictures.POSTURE_NAMES[k + 1]}"
        (skeleton,) = [line for line in ax.get_lines() if line.get_gid() == "skeleton"]
        expected = torch.stack([to_table(frames[n][k, :3, 3], playground.table.config) for n in links]).numpy()
        np.testing.assert_allclose(np.stack(skeleton.get_data_3d(), -1), expected, atol=1e-6)


def test_arm_figure_meshes_and_fallback(playground, monkeypatch):
    parts = body.arm_meshes(playground.arm)
    assert parts is not None, "icub-models ships the meshes the URDF refers to"
    assert {name for name, _, _ in parts} >= {"r_upper_arm", "r_forearm", "r_hand"}
    assert sum(len(tris) for _, tris, _ in parts) < 20_000  # decimated
    with_meshes = pictures.arm_figure(playground, playground.postures[0], playground.toy_start)
    body._link_meshes.cache_clear()
    monkeypatch.setattr(body, "_package_roots", lambda: [])
    try:
        assert body.arm_meshes(playground.arm) is None
        skeleton = pictures.arm_figure(playground, playground.postures[0], playground.toy_start, titles=["alone"])
    finally:
        body._link_meshes.cache_clear()
    assert len(with_meshes.axes) == len(skeleton.axes) == 1
    # The skeleton-only picture lacks exactly the mesh collection.
    assert len(with_meshes.axes[0].collections) == len(skeleton.axes[0].collections) + 1
    assert skeleton.axes[0].get_title() == "alone"


def test_arm_figure_rejects_bad_shapes(playground):
    with pytest.raises(ValueError, match="q must have shape"):
        pictures.arm_figure(playground, torch.zeros(3, 6), playground.toy_start)
    with pytest.raises(ValueError, match="toy must have shape"):
        pictures.arm_figure(playground, playground.postures, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="titles"):
        pictures.arm_figure(playground, playground.postures, playground.toy_start, titles=["one"])


def test_camera_figure_shows_what_the_camera_sees(playground, tmp_path):
    q = playground.posture(torch.tensor([1, 4]))
    toy = torch.tensor([[0.43, -0.10], [0.30, -0.25]])
    fig = pictures.camera_figure(playground, q, toy)
    check_png(pictures.save(fig, tmp_path / "camera.png"))
    camera = playground.camera
    image = camera.render(q, toy)
    red, green = camera.colour_masks(image)
    pc = camera.perceive(image)
    located = camera.locate_toy(pc).numpy()
    panels = [ax for ax in fig.axes if ax.get_images() and ax.get_label() != "<colorbar>"]
    assert len(panels) == 8
    u0, u1, v0, v1 = camera.config.view
    g = camera.config.grid
    for k in range(2):
        shown = [np.asarray(ax.get_images()[0].get_array()) for ax in panels[4 * k : 4 * k + 4]]
        np.testing.assert_array_equal(shown[0], image[k].permute(1, 2, 0).numpy())
        np.testing.assert_array_equal(shown[1][..., 0], red[k].numpy())
        np.testing.assert_array_equal(shown[1][..., 1], green[k].numpy())
        np.testing.assert_allclose(shown[2], pc[k].reshape(2, g, g)[0].numpy())
        np.testing.assert_allclose(shown[3], pc[k].reshape(2, g, g)[1].numpy())
        # Table coordinates: far at the top, the robot's left (+v) on the left.
        assert panels[4 * k].get_images()[0].get_extent() == [v1, v0, u0, u1]
        (marker,) = [line for line in panels[4 * k].get_lines() if line.get_label() == "toy located from PC"]
        np.testing.assert_allclose([marker.get_xdata()[0], marker.get_ydata()[0]], located[k][::-1])
        # The toy really is where the picture says: near its true place.
        assert np.linalg.norm(located[k] - toy[k].numpy()) < 0.03


def test_skills_figure(infant, tmp_path):
    """One panel per skill (rows) and posture (columns), each with that skill's path only."""
    fig = pictures.skills_figure(infant)
    check_png(pictures.save(fig, tmp_path / "skills.png"))
    panels = [ax for ax in fig.axes if any(str(line.get_gid()).startswith("path:") for line in ax.get_lines())]
    assert len(panels) == 4 * len(infant.skills)
    playground = infant.playground
    for r, skill in enumerate(infant.skills[:2]):
        outcome = playground.perform(infant.theta[[skill.dmp] * 4], playground.postures)
        retrieved = tasks.retrieved(outcome.toy_end, playground.table.config)
        for p in range(4):
            ax = panels[4 * r + p]
            (path,) = [line for line in ax.get_lines() if str(line.get_gid()).startswith("path:")]
            assert path.get_gid() == f"path:{skill.event}"
            head = outcome.rollout.rake[p, :, :2].numpy()
            np.testing.assert_allclose(path.get_xdata(), head[:, 1], atol=1e-6)
            np.testing.assert_allclose(path.get_ydata(), head[:, 0], atol=1e-6)
            title = ax.get_title()
            assert pictures.POSTURE_NAMES[p + 1] in title
            assert title.endswith("\nretrieved") == bool(retrieved[p])
        assert any(skill.event in t.get_text() and f"DMP {skill.dmp}" in t.get_text() for t in panels[4 * r].texts)


def test_rollout_animation(infant, tmp_path):
    from PIL import Image

    playground = infant.playground
    skill = infant.skills[0]
    path = pictures.rollout_animation(playground, infant.theta[skill.dmp], playground.posture(1), tmp_path / "rollout.gif", every=20)
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == len(range(0, playground.dmp.n_steps + 1, 20))


def test_affordance_figure(infant, tmp_path):
    fig = pictures.affordance_figure(infant)
    check_png(pictures.save(fig, tmp_path / "affordance.png"))
    views = infant.playground.posture_view(torch.arange(1, 5))
    with torch.no_grad():
        c1, c2 = infant.affordance(views).numpy(), infant.goals(views).numpy()
    c1_ax, c2_ax = [ax for ax in fig.axes if ax.get_images() and ax.get_label() != "<colorbar>"]
    np.testing.assert_allclose(np.asarray(c1_ax.get_images()[0].get_array()), c1)
    np.testing.assert_allclose(np.asarray(c2_ax.get_images()[0].get_array()), c2)
    labels = [t.get_text() for t in c1_ax.get_xticklabels()]
    for skill in infant.skills:
        assert labels[skill.dmp] == f"DMP {skill.dmp}: {skill.event}"
    assert sum(label.endswith("free") for label in labels) == 10 - len(infant.skills)
    assert [t.get_text().split(" ")[0] for t in c2_ax.get_xticklabels()] == list(EVENTS)
    # Every cell is annotated with its value.
    assert [t.get_text() for t in c1_ax.texts] == [f"{v:.2f}" for v in c1.flatten()]


def test_undeveloped_infant_pictures(tmp_path):
    infant = Infant(14, 0)
    check_png(pictures.save(pictures.skills_figure(infant), tmp_path / "skills.png"))
    check_png(pictures.save(pictures.affordance_figure(infant), tmp_path / "affordance.png"))
