"""``imagery demo``: a quick look at the model, as pictures.

Writes into DIR: ``postures.png`` (the arm with the rake over the table in the four
tool-use situations), ``camera.png`` (what the infant's camera sees in situations
1 and 4 and what colour detection finds), and, after a short play session of a
22-month infant, ``skills.png`` (each skill's rake-head path and where the toy
went, from each posture), ``affordances.png`` (its C1 and C2 maps) and
``rollout.gif`` (an animation of its first skill performed from posture 1: the
arm, rake and toy moving, seen from above).
"""

from __future__ import annotations

from pathlib import Path


from . import pictures
from .config import DevelopmentConfig, InfantConfig
from .events import PULL
from .infant import Infant
from .playground import shared_playground

__all__ = ["demo"]


def demo(out: Path, seed: int = 0) -> list[Path]:
    """Write the demo pictures into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    pg = shared_playground()
    postures = pg.postures
    toys = pg.toy_start.expand(len(postures), 2)
    written = [
        pictures.save(pictures.arm_figure(pg, postures, toys), out / "postures.png"),
        pictures.save(pictures.camera_figure(pg, postures[[0, 3]], toys[:2]), out / "camera.png"),
    ]
    # A short play session: fewer exploration batches and epochs than the default.
    config = InfantConfig(development=DevelopmentConfig(max_exploration_batches=20, epochs=6, min_epochs=3))
    infant = Infant(22, seed, config).develop()
    written.append(pictures.save(pictures.skills_figure(infant), out / "skills.png"))
    written.append(pictures.save(pictures.affordance_figure(infant), out / "affordances.png"))
    if infant.skills:
        skill = next((s for s in infant.skills if s.event == PULL), infant.skills[0])
        title = f"{infant.age_months}-month infant: DMP {skill.dmp} ({skill.event}) from posture 1"
        written.append(pictures.rollout_animation(pg, infant.theta[skill.dmp], pg.posture(1), out / "rollout.gif", title))
    return written
