"""One developed infant per test process, shared by the stage A / B / checkpoint tests.

The reference infant is chosen by the property the tests need, not by hand: the first seed
of a fixed sample (:data:`SEEDS`) whose developed 22-month infant's chain holds (an
action-S hook then a pull solves posture 4: :func:`imagery.chain.why` says ``holds``).
Which seed that is moves as the model changes; the tests assert only what holds for any
such infant (or construct the situation they need), never a fact of one seed.  If no seed
of the sample holds, :func:`reference` fails naming the property and where each chain broke.

``IMAGERY_TEST_REFERENCE_FROM=N`` starts the sample at seed N instead of 0 (its length
unchanged): a check that the tests do not depend on which seed was found.

Developing an infant takes seconds, so each seed is developed at most once per process
(:func:`developed`) and saved to a temporary checkpoint, and every test that needs the
reference gets its own copy with :func:`fresh` (``Infant.load`` of that file), so no test
sees what another one did to its maps, its generator or its skills.

While it develops, the parameters each skill had when its event was discovered (the
input of PI^BB) are recorded, so that tests can compare them with what was learnt
without developing a second infant.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import torch

from imagery.infant import Infant

AGE = 22
#: The fixed sample searched, in order, for the reference infant (see the module's docstring).
_FROM = int(os.environ.get("IMAGERY_TEST_REFERENCE_FROM", "0"))
SEEDS = range(_FROM, _FROM + 16)
#: What the reference infant shows: :func:`imagery.chain.why`'s code.
HOLDS = "holds"


@dataclass(frozen=True)
class Reference:
    """A developed default-config infant of :data:`AGE` months (:func:`developed`), saved."""

    path: Path  # checkpoint of the developed infant (do not write to it)
    seed: int
    seconds: float  # how long develop() took
    #: dmp -> (event index, parameters when the event was discovered), in acquisition order.
    discovered: dict[int, tuple[int, torch.Tensor]]
    #: dmp -> C3's prototypes of that skill's band as they were when the skill was acquired.
    band_when_acquired: dict[int, torch.Tensor]


@lru_cache(maxsize=None)
def _folder() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="imagery-tests-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


@lru_cache(maxsize=None)
def developed(seed: int) -> Reference:
    """The default-config ``Infant(AGE, seed).develop()``, developed once per process and saved."""
    import time

    infant = Infant(AGE, seed)
    discovered: dict[int, tuple[int, torch.Tensor]] = {}

    def found(dmp, event, theta):
        discovered[dmp] = (event, theta.detach().clone())

    bands: dict[int, torch.Tensor] = {}

    def acquired(skill):
        bands[skill.dmp] = infant.imagery.prototypes[infant.imagery.band == skill.dmp].clone()

    start = time.perf_counter()
    infant.develop(progress=acquired, discovered=found)
    seconds = time.perf_counter() - start
    path = infant.save(_folder() / f"infant-{AGE}-{seed}.safetensors")
    return Reference(path, seed, seconds, discovered, bands)


_searched: dict[str, Reference | str] = {}


def reference() -> Reference:
    """The first infant of :data:`SEEDS` whose chain holds, found once per process (a failure too)."""
    if "found" not in _searched:
        from imagery import chain

        breaks = []
        for seed in SEEDS:
            candidate = developed(seed)
            found = chain.why(Infant.load(candidate.path))
            if found.code == HOLDS:
                _searched["found"] = candidate
                break
            breaks.append(f"seed {seed}: {found.code}")
        else:
            _searched["found"] = (f"no {AGE}-month infant of seeds {SEEDS.start}-{SEEDS.stop - 1} has a chain that holds "
                                  f"(imagery.chain.why(infant).code == {HOLDS!r}), the property the reference infant must show; "
                                  f"they break at {'; '.join(breaks)}")
    found = _searched["found"]
    if isinstance(found, str):
        raise AssertionError(found)
    return found


def fresh() -> Infant:
    """A private copy of the developed reference infant."""
    return Infant.load(reference().path)


def pull_from_1(infant: Infant):
    """The first of ``infant``'s pull skills that retrieves the toy from posture 1, executed as learnt
    (mean parameters, no noise, as :mod:`imagery.abilities` judges it): the chain's first stage,
    which an infant whose chain holds owns."""
    from imagery.events import PULL
    from imagery.tasks import retrieved

    pg = infant.playground
    pulls = [s for s in infant.skills if s.event == PULL]
    assert pulls, f"{infant!r} has no pull skill"
    outcome = pg.perform(infant.theta[[s.dmp for s in pulls]], pg.posture(1).expand(len(pulls), -1))
    works = retrieved(outcome.toy_end, pg.table.config)
    assert bool(works.any()), f"no pull skill of {infant!r} retrieves the toy from posture 1"
    return pulls[int(works.nonzero()[0])]


def never_stopping(infant: Infant) -> Infant:
    """``infant`` acting in a playground whose movements run their whole 2 s: the stop after an
    interaction event taken out (what the model's movements no longer do, since 0.4.0 a
    retired reading), to construct movements that go on after their event."""
    import copy

    playground = copy.copy(infant.playground)  # its own end states; the shared one untouched
    playground._hold = None  # the physics holds nothing
    playground._stopped_after_interaction = lambda rollout, toy: rollout  # type: ignore[method-assign]
    infant.playground = playground
    return infant


def keep_skills(infant: Infant, skills: list) -> Infant:
    """``infant`` as if stage A had given it just ``skills``: the other DMPs free again, its
    history saying it acquired these (so that it saves and loads)."""
    infant.skills = list(skills)
    infant.taken.copy_(infant.skill_dmps)
    infant.history[-1] = infant.history[-1] | {"acquired": [s.event for s in infant.skills]}
    return infant


def unused(infant: Infant, n: int, keep: tuple[int, ...] = ()) -> list[int]:
    """``n`` DMPs of ``infant`` other than ``keep``, made as if never used: the free ones first,
    then those of its last-acquired skills, each with a newborn's parameters, C1 and C4 rows and
    C3 band (an infant takes most of its DMPs, so constructed skills need ones it learnt on).
    Their skills, if any, are the caller's to drop (:func:`keep_skills`)."""
    newborn = Infant(infant.age_months, infant.seed, infant.config)
    free = (~infant.taken).nonzero().flatten().tolist()
    used = [s.dmp for s in reversed(infant.skills) if s.dmp not in keep]
    dmps = sorted((free + used)[:n])
    assert len(dmps) == n, f"the infant has no {n} DMPs besides {keep}"
    band = infant.imagery.band
    for dmp in dmps:
        infant.theta[dmp] = newborn.theta[dmp]
        infant.affordance.weight[dmp] = newborn.affordance.weight[dmp]
        infant.q.weight[dmp] = newborn.q.weight[dmp]
        infant.imagery.prototypes[band == dmp] = newborn.imagery.prototypes[band == dmp]
    return dmps


def with_constructed_hook():
    """The reference infant reduced to a pull plus an interaction skill, both plain reaches built by
    inverse kinematics: the interaction skill from posture 4 to the rake-head position of
    posture 1 (behind the toy), the pull (on its pull DMP) from posture 1 to 12 cm nearer the
    body, so that neither depends on what stage A happens to learn.

    The interaction skill moves no toy, so stage A never made it reliable: C1 does not
    afford it anywhere (like a young infant's skill found once and never again), and
    only C3 was taught, once, what it does from posture 4.  C1 and C3 are taught what the
    constructed pull does from each posture (as stage A teaches them a skill's outcomes), since
    what they knew of that DMP was of the movement stage A happened to learn: so C1 affords the
    pull at posture 4 no more than the interaction skill, whatever the developed infant's C1 said
    of its own pull there, and C3 does not imagine it retrieving from there.  Returns (infant, its dmp).
    """
    from imagery.development import Skill
    from imagery.events import PULL, detect, event_index
    from imagery.world import POSTURE_TARGETS, POSTURES, place_rake

    infant = fresh()
    pg = infant.playground
    q4 = pg.posture(4).double()
    behind = place_rake(torch.tensor([POSTURE_TARGETS[1]], dtype=torch.float64), q4[None, None], pg.arm, anchor=q4[None], iterations=300)[0]
    q1 = pg.posture(1).double()
    u, v = POSTURE_TARGETS[1]
    near = place_rake(torch.tensor([(u - 0.12, v)], dtype=torch.float64), q1[None, None], pg.arm, anchor=q1[None], iterations=300)[0]
    pull = infant.skill("pull")
    infant.theta[pull.dmp] = 0.0
    infant.theta[pull.dmp, :7] = (near - q1).float()
    (dmp,) = unused(infant, 1, keep=(pull.dmp,))
    infant.theta[dmp] = 0.0
    infant.theta[dmp, :7] = (behind - q4).float()
    infant.taken[dmp] = True
    keep_skills(infant, [pull, Skill(dmp, "towards-left", 0.0, 1, 0, (0.0, 0.0, 0.0, 0.0))])
    outcome = pg.perform(infant.theta[dmp][None], pg.posture(4)[None])
    infant.imagery.learn(pg.posture_view(4), dmp, outcome.seen_after[0], repeats=50)
    for posture in POSTURES:
        pulled = pg.perform(infant.theta[pull.dmp][None], pg.posture(posture)[None])
        works = float(int(detect(pulled.rollout, infant.config.events)[0]) == event_index(PULL))
        infant.affordance.learn(pg.posture_view(posture), pull.dmp, works, repeats=50)
        infant.imagery.learn(pg.posture_view(posture), pull.dmp, pulled.seen_after[0], repeats=50)
    return infant, dmp
