"""apc_sweep: variants, bisection, restored trials == whole runs, the --quick map and its files."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from apc_controller import sweep
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import run_offline
from apc_controller.scenario import Scenario
from apc_controller.survival import SurvivalConfig, SurvivalVerdict
from apc_controller.sweep import (
    EngineConfig,
    Progress,
    PushTrialRunner,
    available_variants,
    default_phases,
    find_max_force,
    force_vector,
    method_choices,
)
from apc_controller.sweep.snapshot import copy_keeping_views
from msg_tools.paths import share_file

LOG_FIELDS = (
    "t", "q", "v", "q_ref", "tau", "zmp_measured", "zmp_model", "active", "saturated",
    "foot_tilt", "fallen", "push_force", "zmp_contact",
)  # fmt: skip


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.from_file(share_file("config/paper_squat.yaml"))


def _sim(scenario: Scenario):
    return replace(scenario.sim, max_push_force=200.0)


# -- controllers and phases --------------------------------------------------------------------


def test_variants_follow_the_controller_module():
    names = [v.name for v in available_variants()]
    assert names[0] == "id"
    for method in method_choices():
        assert method in names
        if sweep.estimate_field() is not None:
            assert f"{method}+est" in names
    assert "orthogonal" in names
    for v in available_variants():
        config = v.apply(ControllerConfig())
        assert config.mode == v.mode
        if v.method is not None:
            assert config.apc_method == v.method


def test_phases_come_from_the_squat():
    config = ControllerConfig()
    phases = default_phases(config)
    assert phases["start"] == 1.0
    assert phases["bottom"] == pytest.approx(config.squat_period / 2)
    theta = config.make_trajectory().theta(phases["mid_descent"])[0]
    assert theta == pytest.approx(config.squat_theta0 + config.squat_depth / 2, abs=2e-4)
    assert all(round(t / 0.001) * 0.001 == t for t in phases.values())


# -- bisection on a synthetic survival law -----------------------------------------------------


def _law(limit: float, calls: list[float]):
    def trial(force: float) -> SurvivalVerdict:
        calls.append(force)
        ok = force <= limit
        return SurvivalVerdict(ok, "survived" if ok else "tilt", 0.0, False, 0.0, 1.0, None, 1)

    return trial


@pytest.mark.parametrize("limit", [0.3, 7.3, 8.0, 31.9, 95.0])
def test_bisection_finds_the_last_surviving_grid_point(limit):
    calls: list[float] = []
    r = find_max_force(_law(limit, calls), bound=10.0, resolution=0.25, max_force=200.0)
    assert r.force == math.floor(limit / 0.25) * 0.25
    assert r.fail_force == r.force + 0.25
    assert r.verdict.survived and not r.fail_verdict.survived
    assert r.force in calls and r.fail_force in calls  # both simulated
    assert len(calls) == len(set(calls)) <= 14  # 0, brackets and ~log2(120) halvings


def test_bisection_reports_a_cap_and_a_failing_baseline():
    r = find_max_force(_law(1e9, []), bound=10.0, resolution=0.25, max_force=50.0)
    assert r.capped and r.force == 50.0 and r.fail_force is None
    r = find_max_force(_law(-1.0, []), bound=10.0, resolution=0.25)
    assert r.baseline_failed and r.force == 0.0


# -- trials from the saved state ---------------------------------------------------------------


@pytest.mark.parametrize("variant", [v.name for v in available_variants()])
def test_restored_trial_is_the_whole_run_bit_for_bit(scenario, variant):
    """Every variant: the copied controller + restored physics == the run from t = 0."""
    config = {v.name: v for v in available_variants()}[variant].apply(scenario.controller)
    sim = _sim(scenario)
    survival = SurvivalConfig(recovery_time=0.2)  # shorter run, same mechanism
    with PushTrialRunner(sim, config, 1.0, survival) as runner:
        assert runner.controller_restore == "copy"
        force = force_vector(45.0, 8.0)  # rocks the foot (contact points change)
        verdict, log = runner.trial(force, early_stop=False)
        full = run_offline(sim, config, [runner.push(force)], len(log) * sim.time_step)
        for name in LOG_FIELDS:
            a, b = getattr(log, name), getattr(full, name)
            assert a.shape == b.shape, name
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
        assert log.counters == full.counters
        assert np.any(log.push_force)
        if config.balance == "none":  # the push did something: it rocks the foot
            assert verdict.max_tilt_deg > 0.1
        else:  # the MPC took over (and keeps the foot flat)
            assert "balance:mpc" in set(log.status) and config.balance == "mpc"
        # a second trial from the same state is the same again
        again, log2 = runner.trial(force, early_stop=False)
        assert np.array_equal(log2.q, log.q) and again == verdict


def test_restored_trial_keeps_the_actuator_state(scenario):
    """With an actuator lag and delay (state PyBullet does not save) the restored trial is
    still the run from t = 0, bit for bit."""
    config = {v.name: v for v in available_variants()}["orthogonal"].apply(scenario.controller)
    sim = replace(_sim(scenario), actuator_time_constant=0.02, actuator_delay=0.003)
    survival = SurvivalConfig(recovery_time=0.2)
    with PushTrialRunner(sim, config, 1.0, survival) as runner:
        force = force_vector(45.0, 8.0)
        _, log = runner.trial(force, early_stop=False)
        full = run_offline(sim, config, [runner.push(force)], len(log) * sim.time_step)
        for name in LOG_FIELDS:
            a, b = getattr(log, name), getattr(full, name)
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name


def test_a_controller_that_cannot_be_copied_is_replayed(scenario, monkeypatch):
    """The fallback (replaying the pre-push states) gives the same trial as the copy."""
    sim = _sim(scenario)
    survival = SurvivalConfig(recovery_time=0.2)
    force = force_vector(90.0, 6.0)
    with PushTrialRunner(sim, scenario.controller, 1.0, survival) as runner:
        copied = runner.trial(force, early_stop=False)[1]

    def refuse(*_args, **_kwargs):
        raise TypeError("no default __reduce__ due to non-trivial __cinit__")

    monkeypatch.setattr("apc_controller.sweep.trial.copy_keeping_views", refuse)
    with PushTrialRunner(sim, scenario.controller, 1.0, survival) as runner:
        assert runner.controller_restore == "replay"
        replayed = runner.trial(force, early_stop=False)[1]
    assert np.array_equal(copied.q, replayed.q) and np.array_equal(copied.tau, replayed.tau)


class _Holder:
    def __init__(self, shared: object) -> None:
        self.buffer = np.arange(6.0)
        self.row = self.buffer[2:4]  # a view, as the ZMP map's rows are
        self.frozen = self.buffer.view()
        self.frozen.flags.writeable = False
        self.pairs = [(self.buffer[i : i + 1], float(i)) for i in range(2)]
        self.shared = shared
        self.of_shared = shared.data[1:]  # a view into an object that is not copied


class _Shared:
    def __init__(self) -> None:
        self.data = np.zeros(3)


def test_copy_keeping_views_keeps_views_of_the_copy():
    shared = _Shared()
    original = _Holder(shared)
    copy = copy_keeping_views(original, shared=(shared,))
    copy.buffer[:] = -1.0
    assert np.all(copy.row == -1.0) and np.all(copy.frozen == -1.0)  # views follow their copy
    assert copy.pairs[1][0][0] == -1.0 and copy.pairs[1][1] == 1.0
    assert not copy.frozen.flags.writeable
    assert np.array_equal(original.buffer, np.arange(6.0))  # the original is untouched
    assert copy.shared is shared and copy.of_shared is original.of_shared
    shared.data[2] = 5.0
    assert copy.of_shared[1] == 5.0


def test_early_stop_keeps_the_verdict(scenario):
    sim = _sim(scenario)
    with PushTrialRunner(sim, scenario.controller, 1.0, SurvivalConfig()) as runner:
        force = force_vector(180.0, 30.0)
        short_v, short = runner.trial(force)
        full_v, full = runner.trial(force, early_stop=False)
    assert short_v.reason == full_v.reason == "tilt"
    assert short_v.failure_time == full_v.failure_time
    assert len(short) < len(full)
    assert np.array_equal(short.q, full.q[: len(short)])


# -- the --quick map ---------------------------------------------------------------------------


def test_quick_sweep_writes_a_consistent_map(tmp_path, scenario, capsys):
    out = tmp_path / "sweep"
    assert sweep.main(["--quick", "--workers", "2", "--output", str(out)]) == 0
    assert "wall time" in capsys.readouterr().out
    doc = json.loads((out / "sweep.json").read_text())

    # schema
    assert doc["schema"] == sweep.SCHEMA
    for key in ("settings", "controllers", "capture_point", "results", "summary", "wall_time_s"):
        assert key in doc
    s = doc["settings"]
    assert list(s["phases"]) == ["start"] and s["directions"] == [0.0, 90.0]
    assert s["resolution"] == 1.0 and s["survival"]["max_tilt_deg"] == 5.0
    assert set(doc["results"]) == {"id", "orthogonal"} == set(doc["controllers"])
    cp = doc["capture_point"]["start"]
    assert cp["com_height"] > 0 and set(cp["directions"]) == {"0", "90"}
    for c in doc["results"]:
        for key in ("0", "90"):
            r = doc["results"][c]["start"][key]
            for field in ("force", "fail_force", "fraction", "fraction_finite", "bound",
                          "bound_finite", "bound_torque", "fraction_torque", "verdict",
                          "fail_verdict", "trials"):  # fmt: skip
                assert field in r, field
            assert r["fraction"] == pytest.approx(r["force"] / r["bound"])
            assert r["fraction_torque"] == pytest.approx(r["force"] / r["bound_torque"])
            assert r["bound_torque"] <= r["bound"]
            assert r["verdict"]["survived"] and not r["fail_verdict"]["survived"]
            assert r["fail_force"] == r["force"] + s["resolution"]
            assert r["bound"] == cp["directions"][key]["force"]
    assert doc["summary"]["targets"]["best"] in doc["results"]
    assert (out / "polar_start.png").stat().st_size > 10_000
    assert "| dir [°] |" in (out / "sweep.md").read_text()

    # --report-only: an older sweep.json without the torque bound gets it, trials untouched
    old = json.loads((out / "sweep.json").read_text())
    for rec in (r for d in old["results"].values() for ph in d.values() for r in ph.values()):
        del rec["bound_torque"], rec["fraction_torque"]
    for b in old["capture_point"]["start"]["directions"].values():
        del b["force_torque"], b["distance_torque"], b["limited_by"]
    (out / "sweep.json").write_text(json.dumps(old))
    (out / "sweep.md").unlink()
    assert sweep.main(["--report-only", "--output", str(out)]) == 0
    again = json.loads((out / "sweep.json").read_text())
    assert again["capture_point"] == doc["capture_point"]  # same code, same numbers
    for c in doc["results"]:
        for key in ("0", "90"):
            a, b = again["results"][c]["start"][key], doc["results"][c]["start"][key]
            assert a["fraction_torque"] == b["fraction_torque"] and a["trials"] == b["trials"]
    assert "τ-bound" in (out / "sweep.md").read_text()

    # re-run the two points of one result: the found force survives, +resolution fails
    r = doc["results"]["orthogonal"]["start"]["0"]
    variant = {v.name: v for v in available_variants()}["orthogonal"]
    config = variant.apply(scenario.controller)
    with PushTrialRunner(_sim(scenario), config, s["phases"]["start"], SurvivalConfig()) as runner:
        ok, _ = runner.trial(force_vector(0.0, r["force"]))
        bad, _ = runner.trial(force_vector(0.0, r["fail_force"]))
    assert ok.survived and not bad.survived
    assert ok.max_tilt_deg == pytest.approx(r["verdict"]["max_tilt_deg"])


def test_ros_scenario_is_a_valid_scenario(scenario, tmp_path):
    variant = {v.name: v for v in available_variants()}["orthogonal"]
    push = sweep.force_vector(90.0, 7.0)
    from sim_bridge.push import Push

    doc = sweep.verify_scenario(
        share_file("config/paper_squat.yaml"), variant, Push("trunk", push, start=1.59), 3.8, 60.0
    )
    loaded = Scenario.from_dict(doc)
    assert loaded.controller.mode == "apc" and loaded.controller.apc_method == "orthogonal"
    assert loaded.controller.balance == "none"
    mpc = {v.name: v for v in available_variants()}["mpc"]
    with_mpc = sweep.verify_scenario(share_file("config/paper_squat.yaml"), mpc,
                                     Push("trunk", push, start=1.59), 3.8, 60.0)  # fmt: skip
    assert Scenario.from_dict(with_mpc).controller.balance == "mpc"
    assert loaded.pushes == (Push("trunk", push, start=1.59),)
    assert loaded.duration == 3.8 and loaded.sim.max_push_force >= 60.0
    assert doc["disturbance"]["ros__parameters"]["max_force"] >= 60.0


def test_ros_verification_degrades_with_a_reason(tmp_path, monkeypatch, scenario):
    monkeypatch.setattr("apc_controller.sweep.verify._bringup_command", lambda: ["false"])
    doc = {
        "settings": {
            "scenario": str(share_file("config/paper_squat.yaml")),
            "phases": {"start": 1.0},
            "directions": [90.0],
            "survival": SurvivalConfig(recovery_time=0.2).to_dict(),
            "max_force": 200.0,
            "push_link": "trunk",
            "push_offset": [0.0, 0.0, 0.0],
            "push_duration": 0.125,
        },
        "results": {
            "id": {"start": {"90": {
                "controller": "id", "phase": "start", "direction_deg": 90.0, "force": 0.0,
                "fail_force": 1.0, "baseline_failed": False,
            }}}
        },
    }  # fmt: skip
    out = sweep.verify_ros(doc, 1, tmp_path)
    assert "unavailable" in out["summary"]
    assert [r["ros"] for r in out["points"]] == ["error", "error"]
    assert out["points"][0]["offline"] == "survived"
    assert "exit 1" in out["errors"][0]


def test_a_second_robot_runs_through_the_sweep(tmp_path):
    """The tall leg (other link and joint names, heavier trunk) from its own scenario file."""
    import yaml

    tall = str(share_file("urdf/apc_leg_tall.urdf"))
    joints = ["hip_x", "hip_y", "knee_y", "ankle_y", "ankle_x"]
    names = {"foot_link": "sole_plate", "ankle_sensor_joint": "ankle_x", "urdf_path": tall}
    doc = {
        "sim": {"ros__parameters": {
            **names, "joint_names": joints, "initial_positions": [0.0, 0.2, -0.4, 0.2, 0.0],
        }},
        "apc_controller": {"ros__parameters": {
            **names, "joints": joints, "mode": "apc",
            "trajectory": {"squat_joints": ["ankle_y", "knee_y", "hip_y"],
                           "squat_ratios": [1.0, -2.0, 1.0]},
        }},
    }  # fmt: skip
    path = tmp_path / "tall.yaml"
    path.write_text(yaml.safe_dump(doc))
    settings = sweep.SweepSettings(
        scenario=str(path),
        controllers=("orthogonal",),
        phases={"start": 1.0},
        directions=(90.0,),
        resolution=2.0,
        survival=SurvivalConfig(recovery_time=0.5),
    )
    out = sweep.run_sweep(settings, EngineConfig(workers=0), progress=Progress(mode="off"))
    r = out["results"]["orthogonal"]["start"]["90"]
    cp = out["capture_point"]["start"]
    assert cp["mass"] == pytest.approx(3.5)  # the tall leg's mass, not the paper's
    assert r["verdict"]["survived"] and not r["fail_verdict"]["survived"]
    assert r["force"] > 0.0 and r["fraction"] == pytest.approx(r["force"] / r["bound"])
