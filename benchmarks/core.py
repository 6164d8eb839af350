"""In-process benchmarks (no ROS): the controller step, the headless loop, growth with work.

Floors, measured in the same run:

- controller step (and with the balance MPC, ``mpc_step``: the paper's step on the same
  states of its run); the three Pinocchio passes :meth:`LegModel.update` needs (``crba``,
  ``nonLinearEffects``, ``computeCentroidalMapTimeVariation``) on the same states, timed alone;
- offline loop: PyBullet stepping the same robot with constant torques (``stepSimulation`` and
  the torque call, nothing observed);
- sweep: none (a throughput, compared between 1 and 2 workers).
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pybullet as p

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import run_offline
from apc_controller.scenario import Scenario
from benchmarks.stats import rate, timing
from msg_tools.paths import default_urdf, share_file
from sim_bridge.simulator import Simulator

PAPER = "config/paper_squat.yaml"
STRONG = "config/strong_pushes.yaml"


def _scenario(name: str) -> Scenario:
    return Scenario.from_file(share_file(name))


def _pin_floor(model: Any, data: Any, q: np.ndarray, v: np.ndarray) -> int:
    clock = time.perf_counter_ns
    t0 = clock()
    pin.crba(model, data, q)
    pin.nonLinearEffects(model, data, q, v)
    pin.computeCentroidalMapTimeVariation(model, data, q, v)
    return clock() - t0


def replay_step_times(
    config: ControllerConfig, states: list[RobotState], repeats: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time ``ApcController.step`` and the Pinocchio floor on each state [µs].

    Each state is timed ``repeats`` times (fresh controller per pass, same order as the closed
    loop produced them) and the fastest pass per state is kept: the machine's other load shows
    up as noise, not as cost of the code.

    Returns:
        (step [µs] (N,), floor [µs] (N,), projection active (N,) bool).
    """
    clock = time.perf_counter_ns
    best = np.full(len(states), np.inf)
    floor = np.full(len(states), np.inf)
    active = np.zeros(len(states), dtype=bool)
    for _ in range(repeats):
        controller = ApcController(config)
        model = controller.model
        pm, pd = model.model, pin.Data(model.model)
        step = controller.step
        for k, state in enumerate(states):
            t0 = clock()
            cmd = step(state)
            dt = clock() - t0
            if dt < best[k]:
                best[k] = dt
            active[k] = cmd.projection_active
        for k, state in enumerate(states):
            dt = _pin_floor(pm, pd, state.q, state.v)
            if dt < floor[k]:
                floor[k] = dt
    return best * 1e-3, floor * 1e-3, active


def closed_loop_states(scenario: Scenario, duration: float | None = None) -> list[RobotState]:
    """The states the closed loop (simulator + controller) visits on ``scenario``."""
    log = run_offline(
        scenario.sim, scenario.controller, scenario.pushes,
        scenario.duration if duration is None else duration,
    )  # fmt: skip
    wrench = np.zeros(6)
    states = []
    # The log keeps q, v and the ZMP; the wrench is rebuilt from the measured ZMP (fz = weight)
    # so that the measured-ZMP path runs as in the loop.
    weight = 9.81 * 3.0036
    for k in range(len(log)):
        zx, zy = log.zmp_contact[k]
        w = wrench.copy()
        if math.isfinite(zx):
            w[2], w[3], w[4] = weight, zy * weight, -zx * weight
        states.append(RobotState(float(log.t[k]), log.q[k].copy(), log.v[k].copy(), w))
    return states


def controller_step(quick: bool) -> tuple[dict, dict]:
    """``controller_step_us`` over the paper's squat with pushes (and the strong pushes, so
    that the projection branch is timed too)."""
    duration = 4.0 if quick else None
    samples, floors, actives = [], [], []
    per_scenario = {}
    for name in (PAPER, STRONG):
        scenario = _scenario(name)
        states = closed_loop_states(scenario, duration)
        step, floor, active = replay_step_times(scenario.controller, states, 2 if quick else 3)
        samples.append(step)
        floors.append(floor)
        actives.append(active)
        per_scenario[Path(name).stem] = {
            "steps": len(states),
            "active_steps": int(active.sum()),
            **timing(step, floor),
        }
    step = np.concatenate(samples)
    floor = np.concatenate(floors)
    active = np.concatenate(actives)
    details = {
        "scenarios": per_scenario,
        "active_p50": float(np.median(step[active])) if active.any() else None,
        "inactive_p50": float(np.median(step[~active])),
        "method": "each closed-loop state replayed through a fresh ApcController, fastest of "
        "the passes per state; floor = crba + nonLinearEffects + "
        "computeCentroidalMapTimeVariation on the same states",
    }
    return timing(step, floor), details


#: The push of ``mpc_step``: 7.75 N sideways at the start of the squat, where the paper's
#: controller falls and the MPC keeps the robot up (test_balance_mpc.py).
MPC_PUSH = ((0.0, 7.75, 0.0), 1.0, 0.125)


def mpc_step(quick: bool) -> dict:
    """``ApcController.step`` with ``balance='mpc'`` in the closed loop over one push, each step
    timed where it runs (the replans are inside the steps that make them).

    Reported: every step, the steps answered by the MPC and the others (the paper's command and
    the push estimate), the replans, and how many steps took longer than the 1 ms a realtime
    step has; floor: the paper's controller on the same states.
    """
    from apc_controller.loop import closed_loop
    from sim_bridge.push import Push
    from sim_bridge.simulator import SimConfig

    del quick  # one push needs the whole run either way
    force, start, duration = MPC_PUSH
    config = ControllerConfig(balance="mpc")
    controller = ApcController(config)
    states: list[RobotState] = []
    with Simulator(SimConfig(max_push_force=200.0)) as sim:
        obs = sim.reset()
        sim.add_push(Push("trunk", force, (0.0, 0.0, 0.0), start, duration))
        rows, _ = closed_loop(sim, controller, obs, 3200, states=states)
    step_us = np.asarray(rows["step_time"]) * 1e6
    engaged = np.asarray(rows["status"]) == "balance:mpc"
    paper, _, _ = replay_step_times(ControllerConfig(), states, 1)
    counters = controller.balance.counters
    return {
        **timing(step_us, paper),
        "push": {"force_n": list(force), "start_s": start, "duration_s": duration},
        "steps": len(step_us),
        "engaged_steps": int(engaged.sum()),
        "engaged": timing(step_us[engaged], paper[engaged]),
        "not_engaged": timing(step_us[~engaged], paper[~engaged]),
        "replans": counters.replans,
        "replan_ms_mean": round(counters.solve_time_total / max(counters.replans, 1) * 1e3, 2),
        "replan_ms_max": round(counters.solve_time_max * 1e3, 2),
        "steps_over_1ms": int(np.sum(step_us > 1000.0)),
        "fell": bool(np.any(np.asarray(rows["fallen"]))),
        "floor": "the paper's controller (balance none) replayed on the same states",
    }


def _constant_torque_rtf(scenario: Scenario, tau: np.ndarray, steps: int) -> float:
    """PyBullet alone: the same robot stepped ``steps`` times with constant torques."""
    with Simulator(scenario.sim) as sim:
        cid, robot = sim.client_id, sim.robot_id
        joints = [sim._joint_index[i] for i in range(len(tau))]  # noqa: SLF001 - bench only
        forces = [float(x) for x in tau]
        t0 = time.perf_counter()
        for _ in range(steps):
            p.setJointMotorControlArray(
                robot, joints, p.TORQUE_CONTROL, forces=forces, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
        wall = time.perf_counter() - t0
    return steps * scenario.sim.time_step / wall


def _sim_parts(scenario: Scenario, tau: np.ndarray, steps: int) -> dict[str, float]:
    """Median cost of Simulator.step and of Simulator.observe alone [µs] (for the README)."""
    with Simulator(scenario.sim) as sim:
        step_t, obs_t = [], []
        clock = time.perf_counter_ns
        for _ in range(steps):
            t0 = clock()
            sim.step(tau)
            t1 = clock()
            sim.observe()
            t2 = clock()
            step_t.append(t1 - t0)
            obs_t.append(t2 - t1)
    return {
        "simulator_step_us_p50": statistics.median(step_t) * 1e-3,
        "simulator_observe_us_p50": statistics.median(obs_t) * 1e-3,
    }


def offline_rtf(quick: bool) -> tuple[dict, dict]:
    """``offline_rtf``: run_offline on the paper scenario (10 s), median of the repeats."""
    scenario = _scenario(PAPER)
    repeats = 1 if quick else 3
    rtfs, controller_us = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        log = run_offline(scenario.sim, scenario.controller, scenario.pushes, scenario.duration)
        wall = time.perf_counter() - t0
        rtfs.append(scenario.duration / wall)
        controller_us.append(float(np.median(log.step_time)) * 1e6)
    tau0 = ApcController(scenario.controller).step(
        RobotState(0.0, np.array(scenario.sim.initial_positions), np.zeros(5), np.zeros(6))
    ).tau
    steps = int(round(scenario.duration / scenario.sim.time_step))
    floors = [_constant_torque_rtf(scenario, tau0, steps) for _ in range(repeats)]
    floor = statistics.median(floors)
    details = {
        "runs": [round(x, 3) for x in rtfs],
        "floor_runs": [round(x, 3) for x in floors],
        "wall_s": round(scenario.duration / statistics.median(rtfs), 3),
        "controller_step_us_p50_in_loop": round(statistics.median(controller_us), 2),
        "floor_step_us": round(1e6 * scenario.sim.time_step / floor, 2),
        **{k: round(v, 2) for k, v in _sim_parts(scenario, tau0, 2000).items()},
    }
    return rate(rtfs, floor), details


# -- growth with work -------------------------------------------------------------------------

_AXES = ("0 1 0", "1 0 0", "0 0 1")


def leg_with_extra_joints(extra: int, path: Path) -> tuple[Path, tuple[str, ...]]:
    """The paper's leg with ``extra`` revolute joints stacked on the trunk (a light arm-like
    chain, 0.05 m links of 0.1 kg, axes y, x, z in turn). Returns (URDF path, joint order)."""
    tree = ET.parse(default_urdf())
    robot = tree.getroot()
    parent = "trunk"
    names = []
    for i in range(extra):
        link, joint = f"extra_link_{i}", f"extra_{i}"
        inertial = ET.SubElement(ET.SubElement(robot, "link", name=link), "inertial")
        ET.SubElement(inertial, "origin", xyz="0 0 0.025", rpy="0 0 0")
        ET.SubElement(inertial, "mass", value="0.1")
        ET.SubElement(inertial, "inertia", ixx="2e-5", ixy="0", ixz="0", iyy="2e-5", iyz="0",
                      izz="1e-5")  # fmt: skip
        j = ET.SubElement(robot, "joint", name=joint, type="revolute")
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=link)
        ET.SubElement(j, "origin", xyz="0 0 0.05" if i else "0 0 0.0", rpy="0 0 0")
        ET.SubElement(j, "axis", xyz=_AXES[i % 3])
        ET.SubElement(j, "limit", lower="-1.5", upper="1.5", effort="2.0", velocity="10.0")
        parent = link
        names.append(joint)
    tree.write(path)
    base = ControllerConfig().joints
    return path, base + tuple(names)


def _synthetic_states(config: ControllerConfig, steps: int, mass: float) -> list[RobotState]:
    """States near the squat reference with a foot wrench under the ankle (no simulator)."""
    trajectory = config.make_trajectory()
    n = len(config.joints)
    phase = np.arange(n)
    states = []
    for k in range(steps):
        t = k * 0.001
        q_r, v_r, _ = trajectory.sample(t)
        q = q_r + 0.005 * np.sin(7.0 * t + phase)
        v = v_r + 0.05 * np.cos(7.0 * t + phase)
        w = np.array([0.0, 0.0, 9.81 * mass, 0.0, -0.01 * 9.81 * mass, 0.0])
        states.append(RobotState(t, q, v, w))
    return states


def growth_with_joints(quick: bool) -> list[dict]:
    """Controller step time against the number of joints: 5 (the paper's leg), 8, 12 and 20."""
    steps = 1500 if quick else 5000
    out = []
    with tempfile.TemporaryDirectory(prefix="apc_bench_urdf_") as tmp:
        for extra in (0, 3, 7, 15):
            if extra:
                urdf, joints = leg_with_extra_joints(extra, Path(tmp) / f"leg_{5 + extra}.urdf")
                config = ControllerConfig(joints=joints, urdf_path=str(urdf))
            else:
                config = ControllerConfig()
            mass = ApcController(config).model.total_mass
            states = _synthetic_states(config, steps, mass)
            step, floor, _ = replay_step_times(config, states, 2 if quick else 3)
            out.append({"joints": len(config.joints), "controller_step_us": timing(step, floor)})
    return out


def sweep_throughput(quick: bool) -> dict:
    """Trials simulated per second by ``apc_sweep`` on its Dask engine (one controller, one
    phase, 8 directions; 4 with ``quick``) with 1 and 2 local workers, against the same trials
    run one after the other in this process (:mod:`apc_controller.sweep.bench`)."""
    from apc_controller.sweep.bench import measure

    return measure(quick)
