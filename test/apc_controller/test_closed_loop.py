"""Closed loop with PyBullet (no ROS): tracking, ZMP agreement, pushes id vs apc; scenarios."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import OfflineLog, run_offline, run_scenario
from apc_controller.scenario import NODE_ONLY_PARAMETERS, Scenario, load_scenario
from msg_tools.errors import ConfigError
from sim_bridge.push import Push
from sim_bridge.simulator import SimConfig

REPO = Path(__file__).resolve().parents[2]
SETTLE = 0.05  # [s] PyBullet settles the contact after reset (the foot rocks for ~5 ms)
FLAT = 1e-3  # [rad] foot tilt below which the foot counts as flat


@pytest.fixture(scope="module")
def squat() -> OfflineLog:
    """The paper's 10 s squat without pushes; measured ZMP from the ankle sensor."""
    return run_offline(SimConfig(), ControllerConfig(zmp_source="ankle_sensor"), (), 10.0)


def test_squat_tracks_within_a_milliradian_and_the_foot_stays_flat(squat: OfflineLog) -> None:
    assert len(squat) == 10_000
    err = squat.tracking_error
    print(
        f"squat: max |q - q_ref| {err.max():.2e} rad (after {SETTLE} s: "
        f"{err[squat.t > SETTLE].max():.2e}), max tilt {squat.max_tilt():.2e} rad"
    )
    assert err.max() < 1e-3
    assert squat.max_tilt() < FLAT
    assert not squat.ever_fallen()
    assert not squat.active.any() and not squat.saturated.any()
    assert set(squat.status) == {"ok"}


def test_model_zmp_of_the_command_matches_the_contact_zmp(squat: OfflineLog) -> None:
    """zmp_model[k] predicts the contact forces of step k, reported at t_{k+1}."""
    model, contact = squat.zmp_pairs()
    flat = (squat.t[:-1] > SETTLE) & (squat.foot_tilt[1:] < FLAT)
    assert flat.mean() > 0.99
    diff = np.abs(model[flat] - contact[flat])
    print(f"model vs contact ZMP: max {diff.max() * 1e3:.4f} mm")
    assert np.all(np.isfinite(diff))
    assert diff.max() < 1e-3


def test_ankle_sensor_zmp_matches_the_contact_zmp(squat: OfflineLog) -> None:
    flat = (squat.t > SETTLE) & (squat.foot_tilt < FLAT)
    diff = np.abs(squat.zmp_measured[flat] - squat.zmp_contact[flat])
    print(f"ankle-sensor vs contact ZMP: max {diff.max() * 1e3:.4f} mm")
    assert np.all(np.isfinite(diff))
    assert diff.max() < 1e-3


@pytest.mark.parametrize(
    "force", [(-6.0, 0.0, 0.0), (0.0, 6.0, 0.0)], ids=["6N-backwards", "6N-sideways"]
)
def test_a_push_that_tips_the_foot_under_id_leaves_it_flatter_under_apc(force) -> None:
    start = 1.5  # [s] on the way down of the first squat
    push = Push("trunk", force, (0.0, 0.0, 0.0), start, 0.125)
    logs = {
        mode: run_offline(SimConfig(), ControllerConfig(mode=mode), [push], start + 1.5)
        for mode in ("id", "apc")
    }
    after = logs["id"].t >= start
    tilt = {mode: float(log.foot_tilt[after].max()) for mode, log in logs.items()}
    print(
        f"push {force} N at {start} s: max tilt id {np.degrees(tilt['id']):.3f} deg, "
        f"apc {np.degrees(tilt['apc']):.3f} deg, apc active {logs['apc'].active.sum()} steps"
    )
    assert tilt["id"] > 2 * FLAT  # the foot tips under plain inverse dynamics
    assert logs["apc"].active[after].any()
    assert not logs["id"].active.any()
    assert tilt["apc"] < tilt["id"]
    assert not logs["id"].ever_fallen() and not logs["apc"].ever_fallen()
    # before the push both modes ran the same code on the same states: bit-identical
    before = logs["id"].t < start
    np.testing.assert_array_equal(logs["id"].tau[before], logs["apc"].tau[before])


# -- scenarios --------------------------------------------------------------------------------


def test_paper_scenario() -> None:
    scenario = load_scenario(REPO / "config" / "paper_squat.yaml")
    assert scenario.duration == 10.0
    assert scenario.controller == ControllerConfig()
    assert [(p.link, p.force, p.offset, p.start, p.duration) for p in scenario.pushes] == [
        ("trunk", (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.5, 0.125),
        ("trunk", (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 5.5, 0.125),
        ("waist", (0.0, 2.0, 0.0), (0.0, 0.0, 0.03), 8.5, 0.125),
    ]
    assert scenario.sim.initial_positions == tuple(
        scenario.controller.make_trajectory().sample(0.0)[0]
    )


def test_strong_pushes_scenario_runs_and_apc_activates() -> None:
    scenario = load_scenario(REPO / "config" / "strong_pushes.yaml")
    forces = [p.force for p in scenario.pushes]
    assert all(5.0 <= np.linalg.norm(f) <= 6.0 for f in forces)
    log = run_scenario(scenario, mode="apc", duration=2.0)  # the backward push at 1.5 s
    assert log.active.any() and not log.ever_fallen()
    assert np.array_equal(log.push_force[log.t == 1.5][0], [-6.0, 0.0, 0.0])


def test_scenario_errors_say_where() -> None:
    base = {"apc_controller": {"ros__parameters": {"mode": "id"}}}
    assert Scenario.from_dict(base).controller.mode == "id"
    with pytest.raises(ConfigError, match="apc_controller: unknown controller parameter"):
        Scenario.from_dict({"apc_controller": {"ros__parameters": {"gain": 1.0}}})
    with pytest.raises(ConfigError, match="sim: unknown sim parameter"):
        Scenario.from_dict({"sim": {"ros__parameters": {"gravityy": 1.0}}})
    schedule = {"names": ["a"], "a": {"link": "trunk", "force": [1.0, 0, 0]}}
    with pytest.raises(ConfigError, match="schedule.a: missing start"):
        Scenario.from_dict({"disturbance": {"ros__parameters": {"schedule": schedule}}})
    schedule["a"]["start"] = -1.0
    with pytest.raises(ConfigError, match="schedule.a: start=-1.0 s must be >= 0"):
        Scenario.from_dict({"disturbance": {"ros__parameters": {"schedule": schedule}}})
    schedule = {"names": [], "b": {"link": "trunk"}}
    with pytest.raises(ConfigError, match="schedule.b.link: not in schedule.names"):
        Scenario.from_dict({"disturbance": {"ros__parameters": {"schedule": schedule}}})
    schedule = {"names": ["a", "a"]}
    with pytest.raises(ConfigError, match="has duplicates"):
        Scenario.from_dict({"disturbance": {"ros__parameters": {"schedule": schedule}}})
    with pytest.raises(ConfigError, match="bringup.duration=0.0 must be > 0"):
        Scenario.from_dict({"bringup": {"ros__parameters": {"duration": 0.0}}})
    with pytest.raises(ConfigError, match="must equal apc_controller joints"):
        Scenario.from_dict(
            {
                "sim": {
                    "ros__parameters": {
                        "joint_names": [
                            "ankle_roll",
                            "ankle_pitch",
                            "knee",
                            "hip_roll",
                            "hip_pitch",
                        ],
                        "initial_positions": [0.0] * 5,
                    }
                }
            }
        )
    # node-only parameters are accepted and ignored
    doc = {"sim": {"ros__parameters": {"command_timeout": 1.0, "use_sim_time": True}}}
    assert Scenario.from_dict(doc).sim == SimConfig()


def test_node_only_parameters_match_the_nodes() -> None:
    pytest.importorskip("rclpy")
    from apc_controller.controller_node import NODE_PARAMETERS
    from sim_bridge.sim_settings import NODE_SPECS

    assert {s.name for s in NODE_SPECS} <= NODE_ONLY_PARAMETERS["sim"]
    assert {s.name for s in NODE_PARAMETERS} <= NODE_ONLY_PARAMETERS["apc_controller"]


def test_run_offline_rejects_mismatched_joints_and_stops_on_fall() -> None:
    sim = SimConfig(
        joint_names=("ankle_pitch", "ankle_roll", "knee", "hip_pitch", "hip_roll"),
        initial_positions=(0.2, 0.0, -0.4, 0.2, 0.0),
    )
    with pytest.raises(ConfigError, match="must equal controller joints"):
        run_offline(sim, ControllerConfig(), (), 0.01)
    push = Push("trunk", (-40.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1, 0.3)
    log = run_offline(
        SimConfig(), replace(ControllerConfig(), mode="id"), [push], 3.0, stop_on_fall=True
    )
    assert log.fallen[-1] and not log.fallen[:-1].any()
    assert len(log) < 3000
