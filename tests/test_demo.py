"""``imagery demo`` and the documentation's pictures: what they show is what the infant does."""

from __future__ import annotations

import csv

import pytest
import torch
from PIL import Image

from imagery import demo as demo_module
from imagery import pictures, shipped, tasks
from imagery.infant import Infant


#: An experiment's summary rows, as summary.csv holds them (the columns figure.png reads).
ROWS = [
    {"simulation": s, "age_months": a, "child": c, "posture": p, "n_infants": 7, "success_rate": 0.5, "ci_low": 0.3, "ci_high": 0.7}
    for s in ("im", "planning") for a in (14, 22) for c in ("reactive", "planning") for p in (1, 4)
]


@pytest.fixture(scope="module")
def shown(tmp_path_factory):
    """The documentation's pictures, drawn once into a folder holding a summary.csv."""
    folder = tmp_path_factory.mktemp("docs")
    with (folder / "summary.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(ROWS[0]))
        writer.writeheader()
        writer.writerows(ROWS)
    return demo_module.docs_pictures(folder)


@pytest.mark.slow
def test_the_demo_animates_the_shipped_infants_pull_and_it_retrieves_the_toy(shown):
    """The GIF shows the 22-month infant's pull from posture 1 through the infant's own
    playground: the toy ends in reach, as when the infant itself pulls (it once showed
    the pull failing, performed with goals read another way)."""
    assert [p.name for p in shown.paths] == ["postures.png", "camera.png", "skills.png", "affordances.png", "rollout.gif", "figure.png"]
    infant = Infant.load(shipped.path(22))
    assert shown.animated.event == "pull" and shown.animated.dmp in [s.dmp for s in infant.skills]
    assert torch.equal(shown.infant.theta, infant.theta)
    table = infant.playground.table.config
    assert tasks.retrieved(shown.outcome.toy_end, table).tolist() == [True]
    # What the infant's own pull does from posture 1.
    own = infant.playground.perform(infant.theta[shown.animated.dmp][None], infant.playground.posture(1)[None])
    assert torch.allclose(shown.outcome.rollout.toy, own.rollout.toy, atol=1e-5)
    with Image.open(shown.paths[4]) as gif:
        assert gif.format == "GIF" and gif.n_frames == len(range(0, infant.playground.dmp.n_steps + 1, 5))


@pytest.mark.slow
def test_each_picture_is_titled_with_what_it_shows(shown):
    from imagery.config import DevelopmentConfig, InfantConfig

    assert pictures.infant_title(shown.infant) == "22-month infant (seed 0), default config"
    variant = Infant(16, 3, InfantConfig(development=DevelopmentConfig(epochs=6, min_epochs=3)))
    title = pictures.infant_title(variant)
    assert title.startswith("16-month infant (seed 3), not developed, config: ")
    assert "development.epochs=6" in title and "development.min_epochs=3" in title and "skill_goals" not in title
    fig = pictures.skills_figure(variant)
    assert "development.epochs=6" in fig.get_suptitle().replace("\n", " ")


def test_postures_are_also_shown_from_above(playground):
    """A panel per posture from above: the rake's head bar and the toy where the 3D view has them."""
    fig = pictures.arm_figure(playground, playground.postures, playground.toy_start, top_view=True)
    top = [ax for ax in fig.axes if ax.name != "3d"]
    assert len(top) == 4 and len([ax for ax in fig.axes if ax.name == "3d"]) == 4
    poses, _ = playground.table.rake_pose(playground.postures.double())
    for k, ax in enumerate(top):
        assert ax.get_title() == f"posture {k + 1}: {pictures.POSTURE_NAMES[k + 1]}\nfrom above"
        (bar,) = [line for line in ax.get_lines() if line.get_gid() == "top:rake-head"]
        centre = [sum(bar.get_ydata()) / 2, sum(bar.get_xdata()) / 2]  # (u, v): v is the page's x
        assert torch.allclose(torch.tensor(centre), poses[k, :2], atol=1e-6)
        (toy,) = [patch for patch in ax.patches if patch.get_gid() == "top:toy"]
        assert tuple(toy.center) == pytest.approx(tuple(playground.toy_start.tolist()[::-1]))


@pytest.mark.slow
def test_the_docs_pictures_are_made_by_one_command(shown, tmp_path):
    """``python -m imagery.demo FOLDER`` (:func:`docs_pictures`) draws every picture of the
    docs, figure.png from FOLDER/summary.csv; without a summary it says so and writes nothing."""
    folder = shown.paths[0].parent
    assert {p.name for p in folder.iterdir()} == {"summary.csv"} | {p.name for p in shown.paths}
    assert (folder / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert demo_module.main([str(tmp_path)]) == 2
    assert list(tmp_path.iterdir()) == []


def test_the_experiment_figure_says_n_and_what_the_intervals_are():
    caption = " ".join(t.get_text() for t in pictures.experiment_figure(ROWS, tests=10).texts).replace("\n", " ")
    assert "n = 7 simulated infants per condition x 10 test trials each" in caption
    assert "95% Wilson interval" in caption and "(Rat-Fischer et al. 2012) are not shown" in caption
