"""``imagery bench``'s measurements: the floor is a floor, the breakdown adds up (no timing targets here)."""

import torch

from imagery import bench


def test_a_batch_never_beats_its_floor():
    report = bench.batch_floor(repeats=2)
    subs = report["simulated_substeps"]
    assert subs["with_contact"] > 0 and subs["without"] >= 0  # the batch pushes the toy
    assert 0 < subs["control_steps_simulated"] < subs["control_steps"]  # and skips most steps
    for part in ("floor_dmp", "floor_fk", "floor_slide"):
        assert report[part]["median_s"] > 0
    assert report["floor_physics_s"] > 0
    parts = report["floor_dmp"]["median_s"] + report["floor_fk"]["median_s"] + report["floor_slide"]["median_s"]
    assert report["floor_s"] == parts + report["floor_physics_s"]
    assert report["overhead_vs_floor"] > 1.0, report


def test_the_breakdown_of_stage_a_adds_up():
    from imagery.infant import Infant
    from imagery.vision import Camera
    from imagery.world.table import STAGES

    threads, see, table = torch.get_num_threads(), Camera.see, Infant(14, 0).playground.table
    report = bench.stage_a_breakdown(age=14, seed=0)
    assert Camera.see is see and table.timer is None  # the timers are taken off again
    parts = report["components_s"]
    assert set(parts) == {*STAGES, "DMP", "camera", "C1, C2", "C3", "other"}
    # Every component was timed, and none twice: "other" (the total less the timed components) is left over.
    assert all(seconds > 0 for seconds in parts.values()), parts
    assert torch.get_num_threads() == threads


def test_the_guard_passes_within_its_bounds_and_fails_beyond_them(capsys):
    """``imagery bench --guard``: the ratios measured against the committed bounds, exit 1 when one
    exceeds its bound (bounds set above and below anything measurable: no timing is asserted here)."""
    ratios = bench.guard_ratios(repeats=2)
    assert set(ratios) == set(bench.GUARD_BOUNDS) and all(r > 0 for r in ratios.values())
    assert bench.guard(ratios, {name: 1e6 for name in ratios}) == 0
    assert bench.guard(ratios, {name: 1e-6 for name in ratios}) == 1
    assert "exceeds its bound" in capsys.readouterr().out


def test_a_figure_that_needs_the_bench_extra_says_so():
    """Without movement_primitives the comparison is "n/a": the line says which extra provides it."""
    import json
    from pathlib import Path

    report = json.loads((Path(__file__).resolve().parent.parent / "docs" / "bench.json").read_text())
    lines = dict(bench.rows(report | {"dmp_speedup_vs_movement_primitives": None}))
    assert lines["dmp_speedup_vs_movement_primitives"] == 'n/a (needs the bench extra: pip install -e ".[bench]")'
    assert dict(bench.rows(report))["dmp_speedup_vs_movement_primitives"] == "204x"
