"""The inspection bench's summary of its rows (no station: rows as the bench writes them)."""

from sim.bench.inspection import summarise


def _row(outcome, attempts, **kw):
    return {"outcome": outcome, "attempts": attempts, "seconds": 1.0, **kw}


def test_summary_counts_moved_observed_and_retries_without_a_plan():
    moved = {"moved": True, "measured": 0.8, "true": 0.78, "broken": []}
    slipped = {"moved": False, "measured": 0.0, "true": 0.0, "broken": []}
    rows = [
        _row("observed", [moved]),
        _row("below_threshold", [slipped], retry_skipped="no collision-free plan: no free "
                                                          "tool pose ×3"),
        _row("skipped", [], reason="no collision-free plan: ring sweep blocked ×5"),
    ]
    s = summarise(rows)
    assert (s["attempted"], s["lifted_pushed"], s["observed"], s["skipped"]) == (2, 1, 1, 1)
    assert s["retries_without_plan"] == {"no collision-free plan": 1}
    assert s["skip_reasons"] == {"no collision-free plan": 1}
    assert abs(s["measured_vs_true_mean"] - 0.01) < 1e-9


def test_a_preset_draws_from_the_same_seed_whether_run_alone_or_with_the_others():
    from sim.bench.inspection import preset_seed
    from sim.plants.presets import preset_names

    names = preset_names()
    for i, p in enumerate(names):  # the run of all presets: as before (seed + its place)
        assert preset_seed(5, p, i) == 5 + i
    assert preset_seed(5, names[3], 0) == 8  # run alone (--presets): the same plant
    assert preset_seed(5, "my-plant", 2) == 7  # not a built-in preset: its place in the run


def test_the_hinge_error_is_measured_across_the_true_axis():
    from types import SimpleNamespace

    import numpy as np
    import pytest

    from sim.bench.inspection import hinge_error

    truth = SimpleNamespace(attachment=np.array([0.0, 0.0, 0.1]),
                            hinge_axis=np.array([1.0, 0.0, 0.0]))
    world = SimpleNamespace(plant=SimpleNamespace(leaf=lambda i: truth))
    tilted = np.array([np.cos(np.radians(10)), np.sin(np.radians(10)), 0.0])
    # 3 cm along the axis (moves nothing) and 2 cm above: 20 mm; the axis 10° off, either sign
    motion = SimpleNamespace(hinge=np.array([0.03, 0.0, 0.12]), axis=-tilted)
    e = hinge_error(world, 7, motion)
    assert e["hinge_error_mm"] == pytest.approx(20.0)
    assert e["hinge_axis_error_deg"] == pytest.approx(10.0)
    moved = {"moved": True, "measured": 0.8, "true": 0.78, "broken": [], **e}
    s = summarise([_row("observed", [moved]),
                   _row("observed", [dict(moved, hinge_error_mm=40.0)])])
    assert s["hinge_error_mm_median"] == pytest.approx(30.0)
    assert s["hinge_error_mm_max"] == pytest.approx(40.0)
    assert summarise([_row("skipped", [], reason="x")])["hinge_error_mm_median"] is None
