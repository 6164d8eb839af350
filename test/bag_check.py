"""Is a bag whole? Read with `rosbags` (an independent reader, not the package's own).

A whole bag (issue "every recording is whole"): ``/joint_states`` holds steps 0..K, each once;
every other per-step topic of the simulator holds the same steps, each once; the controller's
answers hold the same steps, or all but the last (the run may stop between a state and its
answer); ``/apc/active`` (no stamp) has one message per answer; ``/sim/applied_wrench``
(published on change) holds state 0's and then only steps of the bag, each once. These are
lockstep runs of ``apc_bringup``, whose controller explains every state (``explain_period`` 0).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

STATE_TOPICS = ("/joint_states", "/foot/wrench",
                "/sim/foot_pose")  # not /clock: the sim publishes it at clock_rate
#: The push, published on change (with state 0, then on each change).
PUSH_TOPIC = "/sim/applied_wrench"
#: Published every step only when the sim's publish_ankle_wrench asks for it.
ANKLE_TOPIC = "/foot/ankle_wrench"
ANSWER_TOPICS = ("/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/reference")


def stamps_by_topic(bag: Path) -> tuple[dict[str, list[int]], dict[str, int]]:
    """({stamped per-step topic: stamps [ns] in bag order}, {topic: message count})."""
    stamps: dict[str, list[int]] = {
        t: [] for t in (*STATE_TOPICS, ANKLE_TOPIC, PUSH_TOPIC, *ANSWER_TOPICS)}
    counts: Counter[str] = Counter()
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as reader:
        for conn, _, raw in reader.messages():
            counts[conn.topic] += 1
            if conn.topic in stamps:
                msg = reader.deserialize(raw, conn.msgtype)
                t = msg.clock if conn.topic == "/clock" else msg.header.stamp
                stamps[conn.topic].append(t.sec * 1_000_000_000 + t.nanosec)
    return stamps, dict(counts)


def holes(bag: Path, dt_ns: int = 1_000_000, crashed: bool = False,
          ankle_wrench: bool = False) -> list[str]:
    """What keeps ``bag`` from being whole, one line each (empty: whole).

    ``ankle_wrench``: the run's sim published /foot/ankle_wrench (a controller on the ankle
    sensor), so it must hold every step like the other state topics; else it must hold none.

    ``crashed``: the controller died mid-run; it publishes the command first, then what
    explains it, so the explanatory topics may lack the answer to one more state; and its
    answers may end earlier than the states (what a dead writer sent and the recorder had not
    received is gone: `lost_answers`), but hold every step from 0 up to where they end.
    """
    stamps, counts = stamps_by_topic(bag)
    problems: list[str] = []
    states = stamps["/joint_states"]
    if not states:
        return ["no /joint_states"]
    last = max(states) // dt_ns
    every = list(range(last + 1))
    state_topics = (*STATE_TOPICS, ANKLE_TOPIC) if ankle_wrench else STATE_TOPICS
    if not ankle_wrench and counts.get(ANKLE_TOPIC):
        problems.append(f"{ANKLE_TOPIC}: {counts[ANKLE_TOPIC]} messages, not asked for")
    for topic in (*state_topics, *ANSWER_TOPICS):
        steps = [s // dt_ns for s in stamps[topic]]
        repeated = sorted(k for k, n in Counter(steps).items() if n > 1)
        if repeated:
            problems.append(f"{topic}: {len(repeated)} steps more than once, e.g. {repeated[:5]}")
        want = every if topic in state_topics else every[:-1]
        if crashed and topic in ANSWER_TOPICS[1:]:
            want = every[:-2]
        if crashed and topic in ANSWER_TOPICS and steps:
            want = [k for k in want if k <= max(steps)]
        missing = sorted(set(want) - set(steps))
        if missing:
            problems.append(f"{topic}: {len(missing)} of steps 0..{want[-1] if want else -1} "
                            f"missing, e.g. {missing[:5]} ... {missing[-3:]}")
        extra = sorted(set(steps) - set(every))
        if extra:
            problems.append(f"{topic}: steps after the last state: {extra[:5]}")
    pushes = [s // dt_ns for s in stamps[PUSH_TOPIC]]
    if not pushes or min(pushes) != 0:
        problems.append(f"{PUSH_TOPIC}: no message of state 0 (steps {sorted(pushes)[:5]})")
    repeated = sorted(k for k, n in Counter(pushes).items() if n > 1)
    if repeated:
        problems.append(f"{PUSH_TOPIC}: {len(repeated)} steps more than once, e.g. {repeated[:5]}")
    if set(pushes) - set(every):
        problems.append(f"{PUSH_TOPIC}: steps after the last state: "
                        f"{sorted(set(pushes) - set(every))[:5]}")
    active, commands = counts.get("/apc/active", 0), counts.get("/joint_commands", 0)
    # Crashed: /apc/active (no stamp, so no steps to check) may end early like the others.
    if not (active == commands or (crashed and active <= commands + 1)):
        problems.append(f"/apc/active has {counts.get('/apc/active', 0)} messages, "
                        f"/joint_commands {counts.get('/joint_commands', 0)}")
    return problems


def coverage_line(bag: Path, dt_ns: int = 1_000_000) -> str:
    """One line for a log: the states the bag holds and, per per-step topic that misses some
    of them, how many and which (read with rosbags)."""
    stamps, _ = stamps_by_topic(bag)
    states = sorted({s // dt_ns for s in stamps["/joint_states"]})
    if not states:
        return "no /joint_states"
    parts = []
    ankle = (ANKLE_TOPIC,) if stamps[ANKLE_TOPIC] else ()
    for topic in (*STATE_TOPICS, *ankle, *ANSWER_TOPICS):
        missing = sorted(set(states) - {s // dt_ns for s in stamps[topic]})
        if missing:
            parts.append(f"{topic} lacks {len(missing)} ({missing[0]}..{missing[-1]})")
    return (f"states {states[0]}..{states[-1]} ({len(states)}); "
            + ("every per-step topic holds every state" if not parts else "; ".join(parts)))


def lost_answers(bag: Path, dt_ns: int = 1_000_000) -> dict[str, int]:
    """{answer topic: steps it lacks at its end} against the answers a run should hold (every
    state's but the last's), for the topics that end early (a crashed controller)."""
    stamps, counts = stamps_by_topic(bag)
    last = max(stamps["/joint_states"], default=-dt_ns) // dt_ns
    short = {}
    for topic in ANSWER_TOPICS:
        end = max(stamps[topic], default=-dt_ns) // dt_ns
        if end < last - 1:
            short[topic] = last - 1 - end
    active = counts.get("/apc/active", 0)  # one per answer from step 0; may lack the last
    if active < last - 1:
        short["/apc/active"] = last - 1 - active
    return short
