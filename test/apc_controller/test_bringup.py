"""apc_bringup end to end: real processes, a short scenario, bag + metrics + figures; crashes."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from bag_check import coverage_line, holes, stamps_by_topic
from ros_process import console_script
from scenario_files import short_scenario

from apc_controller.bringup import (
    REALTIME_FOOT_POSE_RATE,
    child_env,
    exit_codes_text,
    foot_pose_rate,
    loop_pinning,
    node_commands,
    pose_every,
    start_child,
    stop_children,
)

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]


def _scenario(tmp_path: Path, **controller_overrides) -> Path:
    """The paper scenario, shortened: one 2 N push at 0.5 s, 1 s of sim time."""
    return short_scenario(tmp_path, controller=controller_overrides)


def _bringup(args: list[str], env: dict[str, str], timeout: float = 240.0):
    return subprocess.run([console_script("apc_bringup"), *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_short_scenario_writes_bag_metrics_and_figures(tmp_path, ros_env, domain_id):
    """Its controller reads the ankle sensor, so the bringup has the sim publish it too (the
    other bringup tests, on /foot/wrench, find none of it in their bags)."""
    out = tmp_path / "run"
    scenario = _scenario(tmp_path, zmp_source="ankle_sensor")
    result = _bringup([str(scenario), "--output", str(out),
                       "--domain-id", str(domain_id), "--progress-interval", "0.2"], ros_env)
    assert result.returncode == 0, result.stdout + result.stderr
    # Progress while it ran (not a terminal: plain lines), the last one at the end of the run.
    progress = re.findall(r"\[apc_bringup\] sim ([0-9.]+)/1\.000 s \(\d+ %\), RTF ([0-9.]+), "
                          r"pushes (\d)/1 applied", result.stdout)
    assert progress, result.stdout
    assert progress[-1][0] == "1.000" and progress[-1][2] == "1", progress
    # The real-time factor is reported once the run moves (a line within the first steps can
    # read 0.00: one step of sim time in the first 0.2 s, seen once in a quiet fresh-clone run).
    assert all(float(rtf) > 0 for sim, rtf, _ in progress if float(sim) >= 0.1), progress
    assert (out / "bag" / "metadata.yaml").is_file()
    assert list((out / "bag").glob("*.mcap"))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fell"] is False
    assert metrics["duration_s"] >= 1.0
    # The one scheduled push, on the trunk, on exact steps.
    assert [(p["link"], p["start_s"], p["duration_s"]) for p in metrics["pushes"]] == [
        ("trunk", 0.5, 0.125)]
    for name in ("fig8_joint_tracking", "fig9_tracking_error", "fig10_zmp", "fig11_torques"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert "apc_report" in result.stdout
    # Whole, read by rosbags: each step once on every topic, and exactly as long as asked.
    print(f"normal end bag: {coverage_line(out / 'bag')}")
    assert holes(out / "bag", ankle_wrench=True) == []
    stamps, _ = stamps_by_topic(out / "bag")
    assert sorted(stamps["/joint_states"]) == [k * 1_000_000 for k in range(1001)]


def test_a_node_that_crashes_at_start_fails_the_bringup_loudly(tmp_path, ros_env, domain_id):
    # A node-only parameter (not part of the scenario's configs, which the bringup checks before
    # it starts anything) that the node refuses: the controller exits with code 2 at start-up.
    scenario = _scenario(tmp_path, wrench_timeout=-1.0)
    result = _bringup([str(scenario), "--output", str(tmp_path / "run"),
                       "--domain-id", str(domain_id)], ros_env)
    assert result.returncode != 0
    assert "node 'controller' died" in result.stderr
    assert "wrench_timeout" in result.stderr  # its last log lines say why


def test_a_node_killed_mid_run_fails_the_bringup_and_stops_the_others(tmp_path, ros_env,
                                                                      domain_id):
    scenario = _scenario(tmp_path)
    doc = yaml.safe_load(scenario.read_text())
    doc["bringup"]["ros__parameters"]["duration"] = 60.0  # long enough to be killed
    scenario.write_text(yaml.safe_dump(doc))
    out = tmp_path / "run"
    proc = subprocess.Popen([console_script("apc_bringup"), str(scenario), "--output", str(out),
                             "--domain-id", str(domain_id)], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Wait until the run is under way (the sim log says it is stepping), then kill the sim.
        deadline = time.monotonic() + 120
        sim_pid = None
        while time.monotonic() < deadline and sim_pid is None:
            time.sleep(0.5)
            found = subprocess.run(["pgrep", "-f", f"sim_bridge.sim_node.*{scenario}"],
                                   capture_output=True, text=True).stdout.split()
            if found and (out / "bag" / "metadata.yaml").exists() is False and (
                    out / "logs" / "controller.log").exists():
                sim_pid = int(found[0])
        assert sim_pid is not None, "the sim never started"
        time.sleep(3.0)
        os.kill(sim_pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert "node 'sim' died" in stderr
    left = subprocess.run(["pgrep", "-f", str(scenario)], capture_output=True, text=True).stdout
    assert left.strip() == "", f"children left running: {left}"
    assert sys.executable  # the children were started with this interpreter


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda doc: doc["sim"]["ros__parameters"].update(time_step=1.0), "time_step"),
        (lambda doc: doc["apc_controller"]["ros__parameters"].update(kp=-1.0), "kp"),
        (lambda doc: doc["disturbance"]["ros__parameters"]["schedule"]["dist1"].update(
            duration=-0.1), "duration"),
        (lambda doc: doc["sim"]["ros__parameters"].update(mode="fast"), "sim.mode"),
    ],
)
def test_a_bad_scenario_is_one_line_before_any_node_starts(tmp_path, ros_env, edit, says):
    path = _scenario(tmp_path)
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    done = _bringup([str(path), "--output", str(tmp_path / "run"), "--domain-id", "99"],
                    ros_env, timeout=60)
    errors = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stdout + done.stderr
    assert len(errors) == 1 and errors[0].startswith("[apc_bringup] error: "), done.stderr
    assert says in errors[0], errors[0]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()  # no node started, nothing recorded


def test_an_output_that_holds_a_bag_is_refused_before_any_node_starts(tmp_path, ros_env):
    path = _scenario(tmp_path)
    earlier = tmp_path / "run" / "apc" / "bag"  # --compare writes id/ and apc/
    earlier.mkdir(parents=True)
    (earlier / "metadata.yaml").write_text("kept: true\n")
    done = _bringup([str(path), "--compare", "--output", str(tmp_path / "run"),
                     "--domain-id", "99"], ros_env, timeout=60)
    errors = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stdout + done.stderr
    assert len(errors) == 1 and str(earlier) in errors[0] and "--overwrite" in errors[0], errors
    assert (earlier / "metadata.yaml").read_text() == "kept: true\n"  # untouched
    assert not (tmp_path / "run" / "id").exists()  # refused before the first run, not after it


def test_overwrite_removes_the_earlier_runs_bag_and_logs_only(tmp_path, capsys):
    from apc_controller.bringup import BringupError, claim_outputs

    outs = [tmp_path / "id", tmp_path / "apc"]
    for out in outs:
        (out / "bag").mkdir(parents=True)
        (out / "bag" / "bag_0.mcap").write_bytes(b"x")
        (out / "logs").mkdir()
        (out / "notes.txt").write_text("mine")
    with pytest.raises(BringupError, match="exists already"):
        claim_outputs(outs, overwrite=False)
    assert all((out / "bag" / "bag_0.mcap").exists() for out in outs)
    claim_outputs(outs, overwrite=True)
    for out in outs:
        assert not (out / "bag").exists() and not (out / "logs").exists()
        assert (out / "notes.txt").read_text() == "mine"
    assert capsys.readouterr().out.count("--overwrite: removed") == 2
    claim_outputs(outs, overwrite=False)  # nothing left to refuse


def test_a_realtime_run_explains_one_state_per_period_and_the_report_judges_it_so(
        tmp_path, ros_env, domain_id):
    """In realtime the controller keeps its loop first: what explains its answers comes for the
    first state it answers in each explain_period (0.01 s), read by rosbags; apc_report judges
    those topics per period, not as holes (the commands may still miss states: realtime)."""
    out = tmp_path / "run"
    result = _bringup([str(_scenario(tmp_path)), "--output", str(out), "--sim-mode", "realtime",
                       "--domain-id", str(domain_id)], ros_env)
    # 0: complete, 3: incomplete (a realtime controller may skip a state); never a failure.
    assert result.returncode in (0, 3), result.stdout + result.stderr
    # The bringup waits for the pose it asked for (every 10th step), not for every step.
    assert "did not get every step" not in result.stderr, result.stderr
    stamps, counts = stamps_by_topic(out / "bag")
    # The run's first states are answered: the controller sets up its status message at
    # start-up (~10 ms the first time), not at the first step of the run, where it left states
    # 2..14 unanswered (10-14 of the first 100 in three runs; 1 with it). Judged on the start
    # only: later in a realtime run a burst of host noise is the machine's (a fresh-clone CI
    # once left 83..93 unanswered, the start whole).
    answered = set(stamps["/joint_commands"])
    unanswered = [k for k in range(31) if k * 1_000_000 not in answered]
    assert len(unanswered) <= 5, unanswered
    period = 10_000_000
    first_answer: dict[int, int] = {}
    for k in sorted(set(stamps["/joint_commands"])):
        first_answer.setdefault(k // period, k)
    # 1 s of sim time: 100 periods, less those in which a realtime controller that lagged
    # answered no state (seen: none from 1 to 372 ms in one run of a fresh machine).
    assert len(first_answer) >= 20, first_answer
    for topic in ("/apc/zmp", "/apc/zmp_model", "/apc/reference"):
        explained = sorted(stamps[topic])
        # One per period, the period's first answered state; a period's answer may be the
        # last thing published before the stop, so the last period may lack it.
        assert explained == sorted(first_answer.values())[:len(explained)], topic
        assert len(explained) >= len(first_answer) - 1, (topic, len(explained))
    assert abs(counts["/apc/active"] - len(stamps["/apc/zmp"])) <= 1
    metrics = json.loads((out / "metrics.json").read_text())
    topics = metrics["coverage"]["topics"]
    unanswered = [(a, b) for a, b in topics["/joint_commands"]["holes"]]
    for topic in ("/apc/zmp", "/apc/zmp_model", "/apc/active", "/apc/reference"):
        assert topics[topic]["every_steps"] == 10, (topic, topics[topic])
        # A hole only where the controller answered no state of a whole period.
        for a, b in topics[topic]["holes"]:
            assert any(x <= a and b <= y for x, y in unanswered), (topic, a, b, unanswered)
    assert topics["/joint_commands"]["every_steps"] == 1
    # The foot pose at 100 Hz (only the fall check reads it): every 10th state, state 0 first,
    # each once, up to the last state; the report judges it per period, without a hole.
    pose = [s // 1_000_000 for s in stamps["/sim/foot_pose"]]
    last = max(stamps["/joint_states"]) // 1_000_000
    assert pose == list(range(0, last + 1, 10)), pose[:5]
    assert topics["/sim/foot_pose"]["every_steps"] == 10
    assert topics["/sim/foot_pose"]["holes"] == [], topics["/sim/foot_pose"]


def test_the_foot_pose_is_decimated_only_in_realtime_runs_of_the_papers_controllers(tmp_path):
    """/sim/foot_pose every step (the sim's default) in lockstep, for the balance MPC (it reads
    the pose of every state) and where the scenario's sim section sets its rate; 100 Hz in the
    other realtime runs."""
    paper = _scenario(tmp_path)
    assert foot_pose_rate(paper, "lockstep") is None
    assert foot_pose_rate(paper, "realtime") == REALTIME_FOOT_POSE_RATE == 100.0
    mpc = short_scenario(tmp_path, controller={"balance": {"method": "mpc"}},
                         file_name="mpc.yaml")  # fmt: skip
    own = short_scenario(tmp_path, file_name="own.yaml", edit=lambda doc: doc["sim"][
        "ros__parameters"].update(foot_pose_rate=250.0))  # fmt: skip
    assert foot_pose_rate(mpc, "realtime") is None and foot_pose_rate(own, "realtime") is None
    # What the bringup then waits for at the end of a run (steps of 1 ms).
    assert [pose_every(paper, m, 0.001) for m in ("lockstep", "realtime")] == [1, 10]
    assert pose_every(mpc, "realtime", 0.001) == 1
    assert pose_every(own, "lockstep", 0.001) == pose_every(own, "realtime", 0.001) == 4
    sim = {mode: node_commands(paper, None, tmp_path / "bag", sim_mode=mode)["sim"]
           for mode in ("lockstep", "realtime")}  # fmt: skip
    assert "foot_pose_rate:=100.0" in sim["realtime"]
    assert not any("foot_pose_rate" in arg for arg in sim["lockstep"])


def test_the_sim_and_the_controller_get_a_core_each_unless_the_scenario_says(tmp_path):
    """The cores come from the machine (the last two this process may use), in both modes; a
    scenario that sets ``cpu`` for either node keeps its own placement."""
    paper = _scenario(tmp_path)
    assert loop_pinning(paper, {0, 1}) == {"sim": ["-p", "cpu:=0"],
                                           "controller": ["-p", "cpu:=1"]}
    assert loop_pinning(paper, {0, 3, 5}) == {"sim": ["-p", "cpu:=3"],
                                              "controller": ["-p", "cpu:=5"]}
    nothing = {"sim": [], "controller": []}
    assert loop_pinning(paper, {2}) == nothing
    floating = short_scenario(tmp_path, controller={"cpu": -1}, file_name="floating.yaml")
    own = short_scenario(tmp_path, file_name="own.yaml", edit=lambda doc: doc["sim"][
        "ros__parameters"].update(cpu=1))  # fmt: skip
    assert loop_pinning(floating, {0, 1}) == loop_pinning(own) == nothing
    pins = loop_pinning(paper)
    for mode in ("lockstep", "realtime"):
        commands = node_commands(paper, None, tmp_path / "bag", sim_mode=mode)
        for name in ("sim", "controller"):
            assert not pins[name] or commands[name][-2:] == pins[name], commands[name]
    commands = node_commands(own, None, tmp_path / "bag", sim_mode="realtime")
    assert not any("cpu:=" in arg for args in commands.values() for arg in args)


def _allowed_cores(pid: int) -> set[str]:
    """Cpus_allowed_list of every thread of ``pid`` (the set of their distinct values)."""
    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                out.update(line.split()[1] for line in f if line.startswith("Cpus_allowed_list"))
        except OSError:
            pass  # a thread that ended meanwhile
    return out


def _policies(pid: int) -> set[int]:
    """The scheduling policy of every thread of ``pid`` (the set of their distinct values)."""
    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out.add(os.sched_getscheduler(int(tid)))
        except OSError:
            pass
    return out


def _fifo_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.parametrize("sim_mode", ["lockstep", "realtime"])
def test_the_sim_and_the_controller_run_every_thread_on_their_own_core(
        tmp_path, ros_env, domain_id, sim_mode):
    """The nodes started as the bringup starts them (real processes): every thread of each,
    the middleware's too, on the core it was given, the two cores distinct, under SCHED_FIFO
    in both modes (where this machine allows it)."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: nothing to pin apart")
    fifo = _fifo_allowed()
    scenario = _scenario(tmp_path)
    commands = node_commands(scenario, None, tmp_path / "bag", sim_mode=sim_mode)
    pins = {name: args[1].removeprefix("cpu:=") for name, args in loop_pinning(scenario).items()}
    env = child_env(domain_id, tmp_path / "ros_log")
    children = {name: start_child(name, commands[name], env, tmp_path)
                for name in ("sim", "controller")}
    try:
        deadline = time.monotonic() + 60.0
        seen: dict[str, set[str]] = {}
        policies: dict[str, set[int]] = {}
        want = {os.SCHED_FIFO} if fifo else {os.SCHED_OTHER}
        while time.monotonic() < deadline:
            for name, child in children.items():
                assert child.alive(), child.log_path.read_text()
                seen[name] = _allowed_cores(child.proc.pid)
                policies[name] = _policies(child.proc.pid)
            if all(seen[name] == {pins[name]} and policies[name] == want for name in children):
                break
            time.sleep(0.2)
        assert seen == {"sim": {pins["sim"]}, "controller": {pins["controller"]}}, seen
        assert pins["sim"] != pins["controller"]
        assert policies == {"sim": want, "controller": want}, policies
    finally:
        stop_children(children)


def test_the_balance_mpc_runs_through_ros_in_lockstep_as_offline(tmp_path, ros_env, domain_id):
    """``balance.method: mpc`` through the nodes (the sim in lockstep): the joint states the bag
    holds are the offline run's (the same scenario in one process, ``run_scenario``), and not the
    paper controller's: the MPC took over in the node as it does offline."""
    pytest.importorskip("crocoddyl")
    from dataclasses import replace

    import numpy as np
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from apc_controller.loop import run_scenario
    from apc_controller.scenario import Scenario

    out = tmp_path / "run"
    scenario = short_scenario(tmp_path, duration=1.5, start=0.5, force=(0.0, 7.0, 0.0),
                              controller={"balance": {"method": "mpc"}})  # fmt: skip
    result = _bringup([str(scenario), "--output", str(out), "--domain-id", str(domain_id)],
                      ros_env)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    q_ros = {}
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([out / "bag"], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            q_ros[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg.position
    loaded = Scenario.from_file(scenario)
    offline = run_scenario(loaded)
    paper = run_scenario(replace(loaded, controller=replace(loaded.controller, balance="none")))
    steps = sorted(q_ros)
    assert steps == [k * 1_000_000 for k in range(len(steps))]
    n = min(len(steps), len(offline.t))
    assert n >= 1500
    ros = np.array([q_ros[k * 1_000_000] for k in range(n)])
    assert "balance:mpc" in set(offline.status)
    assert np.max(np.abs(ros - offline.q[:n])) < 1e-6
    assert np.max(np.abs(ros - paper.q[:n])) > 1e-3


def test_a_node_that_dies_of_a_native_fault_leaves_its_python_stack_and_is_named(tmp_path):
    """A child started as the bringup starts its nodes, dying of a segfault (as Fast DDS can in a
    participant's teardown): its log holds the Python stack, the error names the signal."""
    env = child_env(90, tmp_path / "ros_log")
    crash = "import ctypes\ndef teardown():\n    ctypes.string_at(0)\nteardown()\n"
    child = start_child("disturbance", [sys.executable, "-c", crash], env, tmp_path)
    assert child.proc.wait(30) == -signal.SIGSEGV
    log = child.output()
    assert "Segmentation fault" in log and "in teardown" in log, log
    assert exit_codes_text({"sim": 1, "disturbance": -11}) == "sim: 1, disturbance: -11 (SIGSEGV)"
