"""Stopping a whole run: SIGINT/SIGTERM/SIGKILL to apc_bringup, SIGKILL of its recorder.

Each test starts ``apc_bringup`` on the paper scenario with a long duration, waits (on /clock)
until the loop is running, then delivers the signal and checks that every child process is gone
within 5 s and what the bag holds.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from bag_check import coverage_line, lost_answers
from bag_check import holes as bag_holes
from ros_process import TopicProbe, console_script
from rosgraph_msgs.msg import Clock

from msg_tools.bag import BagReader
from msg_tools.conversions import stamp_to_ns

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_squat.yaml"
STOP_WITHIN = 5.0  # [s] from the signal until every child is gone


def children_of(pid: int) -> dict[int, str]:
    """Direct children of ``pid``: {pid: command line} (from /proc)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            if ppid == pid:
                cmdline = (entry / "cmdline").read_bytes()
                out[int(entry.name)] = cmdline.replace(b"\0", b" ").decode()
        except (OSError, ValueError):
            continue
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"  # a zombie has stopped


class Bringup:
    """apc_bringup as a child process, with a probe on its domain watching /clock."""

    def __init__(self, tmp_path: Path, env: dict[str, str], domain_id: int) -> None:
        self.out = tmp_path / "run"
        self.log = open(tmp_path / "bringup.log", "w+")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [console_script("apc_bringup"), str(PAPER), "--duration", "120", "--output",
             str(self.out), "--domain-id", str(domain_id)],
            env=env, stdout=self.log, stderr=subprocess.STDOUT,
        )
        self.probe = TopicProbe(domain_id, "shutdown_probe")
        self.probe.subscribe("/clock", Clock, 10)

    def sim_time(self) -> float:
        clocks = self.probe.messages["/clock"]
        return stamp_to_ns(clocks[-1].clock) * 1e-9 if clocks else 0.0

    def wait_running(self, sim_time: float, timeout: float = 90.0) -> dict[int, str]:
        """Wait until the sim is past ``sim_time`` [s]; returns the bringup's children."""
        ok = self.probe.spin_until(
            lambda: self.sim_time() >= sim_time or self.proc.poll() is not None, timeout)
        assert ok and self.proc.poll() is None, self.output()
        kids = children_of(self.proc.pid)
        assert len(kids) == 4, kids  # sim, disturbance, recorder, controller
        return kids

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def close(self) -> None:
        self.probe.close()
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        for pid in children_of(self.proc.pid):
            os.kill(pid, signal.SIGKILL)
        self.log.close()


@pytest.fixture
def bringup(tmp_path, ros_env, domain_id):
    run = Bringup(tmp_path, ros_env, domain_id)
    yield run
    run.close()


def wait_gone(pids: list[int], since: float, limit: float) -> float:
    """Seconds from ``since`` until every pid has exited (fails past ``limit``)."""
    while any(alive(p) for p in pids):
        if time.monotonic() - since > limit:
            pytest.fail(f"still running {limit} s after the signal: "
                        f"{[p for p in pids if alive(p)]}")
        time.sleep(0.02)
    return time.monotonic() - since


def assert_no_traceback(out: Path) -> None:
    for name in ("sim", "controller", "disturbance", "recorder"):
        log = (out / "logs" / f"{name}.log").read_text(errors="replace")
        assert "Traceback" not in log, f"{name}:\n{log[-2000:]}"


def finalized_bag(out: Path) -> tuple[dict[str, int], list[int]]:
    """(message count per topic, sorted distinct /joint_states stamps [ns]) of a bag that must
    be complete (metadata.yaml written, every message readable)."""
    bag = out / "bag"
    assert (bag / "metadata.yaml").is_file()
    with BagReader(bag) as reader:
        assert reader.complete, reader.notes
        counts = {t: i.message_count for t, i in reader.topics.items()}
        states = reader.read(["/joint_states"])["/joint_states"]
    return counts, sorted({stamp_to_ns(m.header.stamp) for _, m in states})


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_to_bringup_stops_every_child_within_5_s_and_finalizes_the_bag(bringup, sig):
    kids = bringup.wait_running(0.3)
    t_signal = bringup.sim_time()
    sent = time.monotonic()
    bringup.proc.send_signal(sig)
    bringup.proc.wait(STOP_WITHIN + 5.0)
    took = wait_gone([bringup.proc.pid, *kids], sent, STOP_WITHIN)
    out = bringup.output()
    print(f"{sig.name}: every process gone {took:.2f} s after the signal")
    assert bringup.proc.returncode == 130, out
    assert "interrupted: nodes stopped, bag finalized" in out
    assert_no_traceback(bringup.out)

    # A complete bag: metadata.yaml, every message readable, the run up to the signal.
    counts, stamps = finalized_bag(bringup.out)
    holes = sorted(set(range(stamps[-1] // 1_000_000 + 1)) - {s // 1_000_000 for s in stamps})
    assert not holes, f"{len(holes)} states missing: {holes[:10]} of {len(stamps)}"
    assert stamps[-1] * 1e-9 >= t_signal - 0.01, (stamps[-1], t_signal)
    for topic in ("/joint_commands", "/foot/wrench", "/apc/zmp", "/clock", "/diagnostics"):
        assert counts.get(topic, 0) > 0, counts
    # Whole, read by rosbags: every per-step topic holds every step, each once.
    print(f"{sig.name} bag: {coverage_line(bringup.out / 'bag')}")
    assert bag_holes(bringup.out / "bag") == []


def test_a_node_that_dies_mid_run_stops_the_bringup_and_the_bag_is_whole(bringup):
    """The controller is killed (SIGKILL) while the loop runs: the bringup says which node died,
    freezes the sim and lets the recorder take what is in flight. The sim's topics cover every
    step up to the sim's last; the dead controller's answers cover every step from 0 until
    they end: all but the last, or, if the recorder had not received its last answers when it
    died (Fast DDS cannot resend what a dead writer sent; once in 25 runs with both cores
    busy), fewer, and then the bringup names each topic that falls short."""
    kids = bringup.wait_running(0.3)
    controller = next(p for p, cmd in kids.items() if "controller_node" in cmd)
    os.kill(controller, signal.SIGKILL)
    bringup.proc.wait(30.0)
    out = bringup.output()
    assert bringup.proc.returncode == 1, out
    assert "node 'controller' died" in out
    _, stamps = finalized_bag(bringup.out)
    assert stamps[-1] >= 300_000_000
    print(f"controller SIGKILL bag: {coverage_line(bringup.out / 'bag')}")
    assert bag_holes(bringup.out / "bag", crashed=True) == [], out
    for topic in lost_answers(bringup.out / "bag"):
        assert re.search(rf"did not get every step.*{re.escape(topic)} \d+/\d+", out), out


def test_sigkill_of_the_recorder_leaves_a_readable_bag_and_stops_the_rest(bringup):
    kids = bringup.wait_running(0.3)
    recorder = next(p for p, cmd in kids.items() if "msg_tools.recorder" in cmd)
    # Past at least two flushes (every 0.5 s of wall time) of the running loop.
    bringup.probe.spin_until(lambda: False, 1.2)
    t_kill = bringup.sim_time()
    sent = time.monotonic()
    os.kill(recorder, signal.SIGKILL)
    bringup.proc.wait(30.0)
    took = wait_gone([bringup.proc.pid, *kids], sent, 2 * STOP_WITHIN)
    out = bringup.output()
    print(f"recorder SIGKILL: the rest stopped {took:.2f} s later")
    assert bringup.proc.returncode == 1, out
    assert "node 'recorder' died" in out

    bag = bringup.out / "bag"
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as reader:
        assert not reader.complete and reader.notes
        states = reader.read(["/joint_states"])["/joint_states"]
    stamps = sorted({stamp_to_ns(m.header.stamp) for _, m in states})
    # Up to the last flush: from step 0 on, no hole, and most of what ran before the kill.
    assert stamps and stamps[0] == 0
    assert stamps == [k * 1_000_000 for k in range(len(stamps))]
    print(f"bag holds {len(stamps)} states; sim time at the kill {t_kill:.3f} s")
    assert len(stamps) >= 100


def test_sigkill_of_bringup_stops_every_child_and_the_recorder_finalizes_the_bag(bringup):
    """SIGKILL cannot be caught: the kernel tells the children (PR_SET_PDEATHSIG, set by
    apc_controller.child), which stop as on SIGTERM, so nothing runs on as an orphan."""
    kids = bringup.wait_running(0.3)
    sent = time.monotonic()
    bringup.proc.kill()
    bringup.proc.wait(5.0)
    try:
        took = wait_gone(list(kids), sent, STOP_WITHIN)
    finally:
        for pid in kids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
    print(f"bringup SIGKILL: every child gone {took:.2f} s after the signal")
    assert_no_traceback(bringup.out)

    # The recorder got its SIGTERM: a finalized bag, from step 0 on without a hole. How far it
    # goes depends on how far behind the recorder was (the sim stops at the same moment, with
    # no pause to drain): 96 of 300+ states in a run with one core kept busy.
    _, stamps = finalized_bag(bringup.out)
    print(f"bringup SIGKILL bag: {coverage_line(bringup.out / 'bag')}")
    assert stamps and stamps == [k * 1_000_000 for k in range(len(stamps))]
