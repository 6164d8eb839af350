"""apc_sweep's optimal bound: computed per point on the engine, saved, read back, and shown in the
map beside the capture-point bounds."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import pytest

pytest.importorskip("crocoddyl")
pytest.importorskip("mim_solvers")

from sweep_helpers import tiny  # noqa: E402

import apc_controller.optimal_bound as optimal_bound  # noqa: E402
from apc_controller.optimal_bound import OptimalBoundConfig  # noqa: E402
from apc_controller.sweep import cli as sweep  # noqa: E402
from apc_controller.sweep import optimal as sweep_optimal  # noqa: E402
from apc_controller.sweep.engine import EngineConfig  # noqa: E402
from apc_controller.sweep.optimal import SCHEMA, run_optimal  # noqa: E402

#: One solve per point (6 N, then 12 N is past max_force), a 0.4 s horizon: seconds, not minutes.
TINY = OptimalBoundConfig(recovery=0.4, coarse_step=6.0, resolution=6.0, max_force=6.0,
                          max_iterations=40)  # fmt: skip


def test_a_point_is_computed_on_the_engine_saved_and_read_back(tmp_path, capsys):
    settings = tiny(directions=(90.0,))
    table = run_optimal(settings, EngineConfig(None, 0), tmp_path, TINY)
    rec = table["start"]["90"]
    # 6 N sideways at the start of the squat: torques exist that keep the foot flat, and they
    # keep the robot up in PyBullet too
    assert rec["force"] == 6.0 and rec["first_failed"] is None
    assert rec["attempts"][0][:2] == [6.0, True]
    assert not rec["replay_largest"]["fallen"] and rec["replay_largest"]["max_tilt_deg"] < 5.0
    saved = json.loads((tmp_path / "optimal" / "start_90.json").read_text())
    assert saved["schema"] == SCHEMA and saved["config"] == asdict(TINY)
    assert saved["result"] == rec and "git_commit" in saved["source"]
    capsys.readouterr()

    again = run_optimal(settings, EngineConfig(None, 0), tmp_path, TINY)
    assert again == table
    assert "0 of 1 points to compute" in capsys.readouterr().out
    # other settings: the saved point is not theirs
    other = OptimalBoundConfig(recovery=0.4, coarse_step=3.0, resolution=3.0, max_force=3.0,
                               max_iterations=40)  # fmt: skip
    assert run_optimal(settings, EngineConfig(None, 0), tmp_path, other)["start"]["90"]["force"] \
        == 3.0
    # another robot or push (here: the push lasts longer): not its point either
    capsys.readouterr()
    run_optimal(replace(settings, push_duration=0.15), EngineConfig(None, 0), tmp_path, TINY)
    assert "1 of 1 points to compute" in capsys.readouterr().out


def test_the_map_shows_the_optimal_bound(tmp_path, monkeypatch):
    """A map, then ``--report-only --optimal``: the column, the fractions, the plot's curve."""
    from apc_controller.sweep.run import run_sweep
    from apc_controller.sweep.tables import write_outputs

    out = tmp_path / "sweep"
    doc = run_sweep(tiny(directions=(90.0,)), EngineConfig(None, 0), out)
    write_outputs(doc, out)
    monkeypatch.setattr(optimal_bound, "OptimalBoundConfig", lambda: TINY)
    assert sweep.main(["--report-only", "--optimal", "--workers", "0", "--output", str(out)]) == 0
    doc = json.loads((out / "sweep.json").read_text())
    bound = doc["optimal"]["points"]["start"]["90"]["force"]
    assert bound == 6.0 and doc["optimal"]["config"] == asdict(TINY)
    for c in ("id", "orthogonal"):
        rec = doc["results"][c]["start"]["90"]
        assert rec["bound_optimal"] == bound
        assert rec["fraction_optimal"] == pytest.approx(rec["force"] / bound)
    assert "points_below_0.9_of_optimal" in doc["summary"]["targets"]
    md = (out / "sweep.md").read_text()
    assert "| optimal [N] |" in md and "| 6.00 |" in md and "min / mean of optimal" in md
    assert (out / "polar_start.png").stat().st_size > 10_000


def test_optimal_saved_shows_the_points_computed_so_far_and_computes_none(
    tmp_path, monkeypatch, capsys
):
    """A map of two directions whose optimal bound was computed for one: ``--optimal-saved``
    shows that one, leaves the other 'n/a', and judges the target on the known point only."""
    from apc_controller.sweep.run import run_sweep
    from apc_controller.sweep.tables import write_outputs

    out = tmp_path / "sweep"
    doc = run_sweep(tiny(directions=(0.0, 90.0)), EngineConfig(None, 0), out)
    write_outputs(doc, out)
    run_optimal(tiny(directions=(90.0,)), EngineConfig(None, 0), out, TINY)
    monkeypatch.setattr(optimal_bound, "OptimalBoundConfig", lambda: TINY)

    def no_solve(*args, **kwargs):
        raise AssertionError("--optimal-saved must not compute a point")

    monkeypatch.setattr(sweep_optimal, "largest_feasible_push", no_solve)
    capsys.readouterr()
    argv = ["--report-only", "--optimal-saved", "--workers", "0", "--output", str(out)]
    assert sweep.main(argv) == 0
    assert "1 of 2 points saved earlier; 1 not computed" in capsys.readouterr().out
    doc = json.loads((out / "sweep.json").read_text())
    assert set(doc["optimal"]["points"]["start"]) == {"90"}
    assert doc["results"]["id"]["start"]["0"]["bound_optimal"] is None
    assert doc["results"]["id"]["start"]["90"]["bound_optimal"] == 6.0
    targets = doc["summary"]["targets"]
    assert targets["optimal_points_known"] == 1
    assert set(targets["points_below_0.9_of_optimal"]) <= {"start/90"}
    md = (out / "sweep.md").read_text()
    assert "computed at 1 of 2 points" in md and "| n/a |" in md and "| 6.00 |" in md
    assert not (out / "optimal" / "start_0.json").exists()


def test_optimal_and_optimal_saved_are_refused_together(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep.main(["--report-only", "--optimal", "--optimal-saved", "--output", str(tmp_path)])
    assert exc.value.code == 2
    assert "--optimal-saved none: one of them" in capsys.readouterr().err
