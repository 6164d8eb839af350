"""Two lockstep runs of the paper scenario through apc_bringup give bit-identical bags.

The scenario is config/paper_squat.yaml with its three pushes (two 2 N on the trunk along +x, one
2 N on the waist along +y, 0.125 s each) moved to 0.3, 0.6 and 0.9 s and a 1.2 s duration, so
that the two runs take seconds. They run one after the other on two domains (different timing
and CPU load for each), and their recorded ``/joint_states`` and ``/joint_commands`` must be the
same bytes, message by message, stamp by stamp.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from ros_process import console_script, held_by_step

from msg_tools.bag import BagReader
from msg_tools.conversions import stamp_to_ns

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
MS = 1_000_000
PUSHES = {"dist1": 0.3, "dist2": 0.6, "dist3": 0.9}  # [s] new starts of the paper's pushes
DURATION = 1.2  # [s] of sim time


def short_paper_scenario(tmp_path: Path) -> Path:
    doc = yaml.safe_load((REPO / "config" / "paper_squat.yaml").read_text())
    schedule = doc["disturbance"]["ros__parameters"]["schedule"]
    assert schedule["names"] == list(PUSHES)
    for name, start in PUSHES.items():
        schedule[name]["start"] = start
    doc["bringup"]["ros__parameters"]["duration"] = DURATION
    path = tmp_path / "paper_short.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def by_stamp(reader: BagReader, topic: str) -> dict[int, bytes]:
    """Serialized messages of ``topic`` keyed by header stamp [ns]; repeats must be identical."""
    out: dict[int, bytes] = {}
    for raw in reader.messages([topic]):
        stamp = stamp_to_ns(reader.deserialize(raw).header.stamp)
        if stamp in out:
            assert out[stamp] == raw.data, f"{topic} at {stamp}: a repeat differs"
        out[stamp] = raw.data
    return out


def test_two_lockstep_runs_with_pushes_record_bit_identical_states_and_commands(
    tmp_path, ros_env, domain_id
):
    scenario = short_paper_scenario(tmp_path)
    other_domain = 60 + (domain_id - 60 + 21) % 42  # the far side of the per-test cycle
    recorded = []
    for i, domain in enumerate((domain_id, other_domain)):
        env = dict(ros_env, ROS_DOMAIN_ID=str(domain))
        out = tmp_path / f"run{i}"
        result = subprocess.run(
            [console_script("apc_bringup"), str(scenario), "--output", str(out),
             "--domain-id", str(domain)],
            env=env, capture_output=True, text=True, timeout=240,
        )
        assert result.returncode == 0, result.stdout + result.stderr
        with BagReader(out / "bag") as reader:
            assert reader.complete, reader.notes
            states = by_stamp(reader, "/joint_states")
            commands = by_stamp(reader, "/joint_commands")
            pushed = held_by_step(  # published on change: held on each step
                ((stamp_to_ns(m.header.stamp) // MS, m.header.frame_id)
                 for _, m in reader.read(["/sim/applied_wrench"])["/sim/applied_wrench"]),
                max(states) // MS)  # fmt: skip
            statuses = [(stamp_to_ns(a.header.stamp), s)
                        for _, a in reader.read(["/diagnostics"])["/diagnostics"]
                        for s in a.status]
        # A healthy run: every node said OK while the run was under way (sim time > 0, before
        # the last state: once the bringup has paused the sim at the end, the controller rightly
        # says it gets no state; the recorder stamps with the wall clock). The controller may
        # WARN about its step time only.
        names = {s.name for _, s in statuses}
        assert {"sim: simulator", "apc_controller", "disturbance: pushes", "recorder: bag"} <= names
        end = max(states)
        # The sim says where it paused at the run's end at once (this run lasts under the 1 s
        # of the periodic status in lockstep), so the bag has the whole run's counters.
        last_stamp, last = [(t, s) for t, s in statuses if s.name == "sim: simulator"][-1]
        state = {kv.key: kv.value for kv in last.values}.get("state")
        assert (last_stamp, state) == (end, "paused"), (last_stamp, end, last.message)
        for stamp, s in statuses:
            if s.name.startswith("recorder") or 0 < stamp < end:
                timing = s.name == "apc_controller" and s.message.startswith("step p99")
                assert s.level == 0 or timing, (s.name, s.level, s.message)
        recorded.append((states, commands))
        # Every push of the schedule was applied, on its exact steps.
        for link, start in (("trunk", 0.3), ("trunk", 0.6), ("waist", 0.9)):
            first = round(start * 1000)
            assert all(pushed.get(k) == link for k in range(first, first + 125)), (link, start)
            assert pushed.get(first + 125, "world") == "world", (link, start)  # and it ended

    (states_a, commands_a), (states_b, commands_b) = recorded
    n = round(DURATION * 1000)
    for name, a, b in (("/joint_states", states_a, states_b),
                       ("/joint_commands", commands_a, commands_b)):
        common = sorted(set(a) & set(b))
        missing = [[k for k in range(n) if k * MS not in run] for run in (a, b)]
        assert not any(missing), f"{name}: steps missing from the bags: {missing}"
        differ = [s for s in common if a[s] != b[s]]
        assert not differ, f"{name}: {len(differ)} of {len(common)} differ, first at {differ[0]}"
    print(f"bit-identical: {len(set(states_a) & set(states_b))} states and "
          f"{len(set(commands_a) & set(commands_b))} commands")
