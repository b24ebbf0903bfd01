"""The Infant: age -> detectors, argument checks, developing once, its JSON summary."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
import torch
from torch import nn

import _infants
from imagery.config import AGES, DevelopmentConfig, InfantConfig, from_dict, to_dict
from imagery.events import EVENTS
from imagery.brain import QMap
from imagery.brain import register_map
from imagery.infant import Infant, NonFiniteError


@pytest.mark.parametrize("age, n", [(14, 2), (16, 3), (18, 4), (20, 5), (22, 6)])
def test_age_sets_the_number_of_enabled_detectors(age, n):
    assert AGES[age] == n
    for seed in (0, 1, 2):
        infant = Infant(age, seed)
        assert int(infant.enabled.sum()) == n
        assert len(infant.im_detectors) == n == len(set(infant.im_detectors))
        assert set(infant.im_detectors) <= set(EVENTS)
        assert infant.im_detectors == [e for i, e in enumerate(EVENTS) if infant.enabled[i]]
        assert not infant.developed and infant.skills == [] and not bool(infant.taken.any())


def test_pull_develops_first_and_the_interaction_detectors_mature():
    """docs/model.md: pull is always enabled; an age adds a random subset of the 5 others."""
    for age, n in AGES.items():
        for seed in range(6):
            assert "pull" in Infant(age, seed).im_detectors
    with pytest.raises(ValueError, match="detector_order must be one of"):
        InfantConfig(detector_order="pull-last")


def test_which_detectors_depends_on_the_seed():
    subsets = {tuple(Infant(18, seed).im_detectors) for seed in range(8)}
    assert len(subsets) > 1
    assert Infant(18, 5).im_detectors == Infant(18, 5).im_detectors


@pytest.mark.parametrize("age", [13, 24, 0, -22, "22", 22.0, True, None])
def test_impossible_ages_are_refused(age):
    with pytest.raises(ValueError, match=r"age must be one of 14, 16, 18, 20, 22 months") as error:
        Infant(age, 0)
    assert repr(age) in str(error.value)


@pytest.mark.parametrize("seed", [-1, -(2**40), 2**63, "0", 1.0, True, None])
def test_bad_seeds_are_refused(seed):
    with pytest.raises(ValueError, match=r"seed must be an integer") as error:
        Infant(22, seed)
    assert repr(seed) in str(error.value)


def test_the_largest_seed_is_accepted():
    assert Infant(14, 2**63 - 1).seed == 2**63 - 1


def test_developing_twice_is_refused():
    infant = _infants.fresh()
    skills, theta = list(infant.skills), infant.theta.clone()
    with pytest.raises(RuntimeError, match="already developed"):
        infant.develop()
    assert infant.skills == skills and torch.equal(infant.theta, theta)


def test_developing_twice_is_refused_right_after_developing():
    config = InfantConfig(development=DevelopmentConfig(exploration_batch=4, max_exploration_batches=1, epochs=1, min_epochs=1, competence_rollouts=1))
    infant = Infant(14, 1, config).develop()
    with pytest.raises(RuntimeError):
        infant.develop()


def test_summary_is_json_with_what_was_learnt():
    infant = _infants.fresh()
    summary = json.loads(json.dumps(infant.summary()))
    assert summary["age_months"] == _infants.AGE and summary["seed"] == _infants.reference().seed
    assert summary["im_detectors"] == infant.im_detectors
    assert [(s["dmp"], s["event"], s["competence"]) for s in summary["skills"]] == [
        (s.dmp, s.event, s.competence) for s in infant.skills
    ]
    assert all(len(s["by_posture"]) == 4 for s in summary["skills"])
    assert summary["missing_skills"] == infant.missing
    assert summary["rollouts"] == infant.rollouts > 0
    # C1 and C2 read at the four postures, as shown to a user.
    with torch.no_grad():
        c1 = infant.affordance(infant.playground.posture_view(torch.arange(1, 5)))
    assert sorted(summary["affordance"]) == ["1", "2", "3", "4"]
    assert summary["affordance"]["1"] == pytest.approx(c1[0].tolist(), abs=1e-4)
    assert all(sorted(goals) == sorted(EVENTS) for goals in summary["goals"].values())


def test_summary_of_an_undeveloped_infant_is_json_too():
    summary = json.loads(json.dumps(Infant(14, 3).summary()))
    assert summary["skills"] == [] and len(summary["im_detectors"]) == 2


def test_config_round_trips_through_plain_dicts():
    config = InfantConfig(development=DevelopmentConfig(epochs=3, min_epochs=2, execution_noise=0.0))
    data = json.loads(json.dumps(to_dict(config)))
    assert from_dict(InfantConfig, data) == config


# -- the brain as a torch module, and maps of the user's own ---------------------------------


class DoubledQ(QMap):
    """A C4 subclass: values read twice as strong."""

    def forward(self, x):
        return 2 * super().forward(x)


@register_map("c4")
class MLPQ(nn.Module):
    """Not a QMap: an MLP with C4's interface (forward, learn), registered as a C4 map."""

    def __init__(self, n_pc, n_actions, config):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(n_pc, 8), nn.Tanh(), nn.Linear(8, n_actions))

    def forward(self, x):
        return self.net(x)

    def learn(self, x_prev, action, reward, x_next, terminal, mask=None):
        return torch.zeros(())


class UnregisteredQ(nn.Module):
    """An nn.Module with C4's interface that nobody registered as a map."""

    def __init__(self, n_pc, n_actions, config):
        super().__init__()
        self.register_buffer("weight", torch.zeros(n_actions, n_pc))

    def forward(self, x):
        return x @ self.weight.T

    def learn(self, x_prev, action, reward, x_next, terminal, mask=None):
        return torch.zeros(())


#: Classes whose __init__ ran (a hostile checkpoint must never get that far).
BUILT: list[str] = []


class Trap(nn.Module):
    """An nn.Module that records being built: what a file naming it must not achieve."""

    def __init__(self, *args, **kwargs):
        BUILT.append(type(self).__name__)
        super().__init__()


def test_the_brain_state_dict_has_stable_names():
    brain = Infant(14, 0).brain
    assert isinstance(brain, nn.Module)
    assert sorted(brain.state_dict()) == ["c1.weight", "c2.weight", "c3.prototypes", "c3.steps", "c4.weight", "enabled", "taken", "theta"]


@pytest.mark.parametrize("cls", [DoubledQ, MLPQ])
def test_a_map_of_ones_own_loads_back_as_its_class(cls, tmp_path):
    infant = Infant(14, 0, maps={"c4": cls})
    assert type(infant.q) is cls
    loaded = Infant.load(infant.save(tmp_path / "own.safetensors"))
    assert type(loaded.q) is cls
    x = infant.playground.posture_view(torch.arange(1, 5))
    with torch.no_grad():
        assert torch.equal(loaded.q(x), infant.q(x))


HOW_TO_FIX = "a map's class must be defined at the top level of an importable module (a .py file on the Python path)"


def test_a_map_that_cannot_be_found_again_is_refused_at_save(tmp_path, monkeypatch):
    class Local(QMap):
        pass

    infant = Infant(14, 0, maps={"c4": Local})
    with pytest.raises(ValueError, match=r"^c4 cannot be saved: its class test_a_map_.*<locals>.Local is defined inside a function; ") as error:
        infant.save(tmp_path / "local.safetensors")
    assert HOW_TO_FIX in str(error.value) and "\n" not in str(error.value)
    # Found by its name, but the name now means another class (redefined, reloaded).
    infant = Infant(14, 0, maps={"c4": DoubledQ})
    monkeypatch.setattr(sys.modules[__name__], "DoubledQ", type("DoubledQ", (QMap,), {"__module__": __name__}))
    with pytest.raises(ValueError, match=rf"^c4 cannot be saved: its class DoubledQ is not what {__name__}:DoubledQ names .*{re.escape(HOW_TO_FIX)}"):
        infant.save(tmp_path / "renamed.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_a_map_defined_in_main_is_refused_at_save(tmp_path):
    """A script's (or a notebook's) own class: found again by name in that process only, so the
    file would open nowhere else.  Refused in one line saying how to fix it; nothing written."""
    script = tmp_path / "script.py"
    script.write_text(
        "import sys\n"
        "from imagery.brain import QMap\n"
        "from imagery.infant import Infant, register_map\n"
        "@register_map('c4')\n"
        "class ScriptQ(QMap):\n"
        "    pass\n"
        "try:\n"
        "    Infant(14, 0, maps={'c4': ScriptQ}).save(sys.argv[1])\n"
        "except ValueError as error:\n"
        "    print(error)\n"
    )
    out = tmp_path / "main.safetensors"
    done = subprocess.run([sys.executable, str(script), str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [
        "c4 cannot be saved: its class ScriptQ is defined in __main__ (a script or a notebook), which loading in another "
        f"process cannot import; {HOW_TO_FIX}, imported before saving and loading"]
    assert not out.exists()


def test_a_checkpoint_naming_a_module_not_imported_is_refused(tmp_path):
    from imagery import checkpoint
    from imagery.checkpoint import CheckpointError
    from imagery.infant import FORMAT_VERSION

    saved = Infant(14, 0).save(tmp_path / "plain.safetensors")
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    for bad in ("antigravity:Thing", "os:system", "imagery.brain:N_GOALS", 3):
        path = checkpoint.write(tmp_path / "bad.safetensors", tensors, meta | {"maps": meta["maps"] | {"c4": bad}}, FORMAT_VERSION)
        with pytest.raises(CheckpointError, match="maps.c4 must name an nn.Module subclass of an imported module"):
            Infant.load(path)
    assert "antigravity" not in sys.modules


def _with_map(tmp_path, role: str, path: str):
    from imagery import checkpoint
    from imagery.infant import FORMAT_VERSION

    saved = Infant(14, 0).save(tmp_path / "plain.safetensors")
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    return checkpoint.write(tmp_path / "hostile.safetensors", tensors, meta | {"maps": meta["maps"] | {role: path}}, FORMAT_VERSION)


@pytest.mark.parametrize("role, path, base", [
    ("c1", "torch.nn:MultiheadAttention", "AffordanceMap"),  # the red team's: its __init__ asserted on our arguments
    ("c4", f"{__name__}:Trap", "QMap"),
    ("c2", "imagery.brain:QMap", "GoalMap"),  # a map, but another role's
    ("c4", f"{__name__}:UnregisteredQ", "QMap"),
])
def test_a_checkpoint_naming_a_class_that_is_not_a_map_is_refused_before_it_is_built(tmp_path, role, path, base):
    from imagery.checkpoint import CheckpointError

    BUILT.clear()
    with pytest.raises(CheckpointError) as error:
        Infant.load(_with_map(tmp_path, role, path))
    message = str(error.value)
    assert f"maps.{role} names a class that is not a map" in message and f"neither a subclass of {base}" in message
    assert "imagery.brain.register_map" in message and "\n" not in message
    assert BUILT == []


def test_an_unregistered_map_is_not_saved(tmp_path):
    """A registered one round-trips (test_a_map_of_ones_own_loads_back_as_its_class)."""
    infant = Infant(14, 0, maps={"c4": UnregisteredQ})  # code may build any module...
    with pytest.raises(ValueError, match="c4 cannot be saved, loading would refuse its class"):
        infant.save(tmp_path / "unregistered.safetensors")  # ...but no file loading would refuse is written
    assert not (tmp_path / "unregistered.safetensors").exists()
    with pytest.raises(ValueError, match="role must be one of c1, c2, c3, c4"):
        register_map("c5")
    with pytest.raises(TypeError, match="must be an nn.Module subclass"):
        register_map("c4")(dict)


def test_an_infant_whose_maps_become_nan_fails_by_name_and_keeps_nothing(monkeypatch, tmp_path):
    """The red team's camera.pc_norm = 1e30, let past the limit: C3's squared distances overflow.
    develop() raises (naming the map) instead of returning an infant with NaN or absurd maps."""
    import imagery.config
    from imagery import limits
    from imagery.experiment import quick_config
    from imagery.vision import CameraConfig

    monkeypatch.setitem(limits.FLOAT_RANGES["CameraConfig"], "pc_norm", limits.Range(0.01, 1e31))
    monkeypatch.setattr(imagery.config, "MAX_TD_STEP", float("inf"))
    config = InfantConfig(development=quick_config().infant.development, camera=CameraConfig(pc_norm=1e30))
    infant = Infant(22, 0, config)
    with pytest.raises(NonFiniteError, match=r"^22-month infant, seed 0, failed in stage A: tensor c3.prototypes \(C3, imagery\) holds "
                                             r"(NaN or infinite values|values beyond \+-1e\+09 \(imagery.limits.MAX_ABS_VALUE\))$"):
        infant.develop()
    assert not infant.developed and not infant.skills
    with pytest.raises(NonFiniteError, match="failed in saving"):
        infant.save(tmp_path / "nan.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_saving_refuses_what_loading_would_refuse(tmp_path):
    infant = _infants.fresh()
    infant.theta[0, 8] = 2e9  # finite, beyond MAX_ABS_VALUE
    with pytest.raises(NonFiniteError, match=r"tensor theta holds values beyond \+-1e\+09 \(imagery.limits.MAX_ABS_VALUE\)"):
        infant.save(tmp_path / "big.safetensors")
    infant = _infants.fresh()
    infant.goals.weight[1, 2] = float("nan")
    with pytest.raises(NonFiniteError, match=r"tensor c2.weight \(C2, goals\) holds NaN"):
        infant.save(tmp_path / "nan.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_bad_maps_are_refused():
    with pytest.raises(ValueError, match="maps may replace c1, c2, c3, c4"):
        Infant(14, 0, maps={"c5": QMap})
    with pytest.raises(TypeError, match="must be an nn.Module subclass"):
        Infant(14, 0, maps={"c4": dict})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_the_brain_moves_to_cuda_learns_there_and_saves(tmp_path):
    """The brain is an nn.Module: .to("cuda") moves C1-C4 and the DMPs; its maps read and learn
    there (C3's schedule is built on its buffers' device). The stages' physics and camera stay
    on the CPU (README "Device")."""
    infant = _infants.fresh().to("cuda")
    assert all(t.device.type == "cuda" for t in infant.brain.state_dict().values())
    x = infant.playground.posture_view(torch.arange(1, 5)).cuda()
    for role in ("affordance", "goals", "q"):
        assert getattr(infant, role)(x).device.type == "cuda"
    infant.affordance.learn(x[0], 0, 1.0, repeats=3)
    infant.goals.learn(x[0], 0, 1.0)
    infant.q.learn(x[0], 0, 1.0, x[1], True)
    infant.imagery.learn(x[0], 0, x[1], repeats=3)
    infant.imagery.learn_outcomes(x[0], 0, x[1:], repeats=2)
    assert infant.imagery.imagine(x, torch.zeros(4, dtype=torch.long, device="cuda")).device.type == "cuda"
    loaded = Infant.load(infant.save(tmp_path / "cuda.safetensors"))
    for name, value in infant.brain.state_dict().items():
        assert torch.equal(loaded.brain.state_dict()[name], value.cpu()), name
