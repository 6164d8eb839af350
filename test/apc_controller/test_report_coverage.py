"""The report checks a recording before it computes: per topic the steps it holds, every hole,
the window all topics cover; an incomplete bag gives ``"complete": false``, the holes listed, the
metrics of that window, exit code 3."""

from __future__ import annotations

import json

import numpy as np
import pytest
from report_bags import write_bag

from apc_controller import report
from apc_controller.report.coverage import (
    ANSWER_TOPICS,
    EXPLAIN_TOPICS,
    ON_CHANGE_TOPICS,
    STATE_TOPICS,
    check_coverage,
    run_topics,
)

MS = 1_000_000
DT = 0.001


def stamps(first: int, last: int, repeats_of_first: int = 0) -> np.ndarray:
    """Stamps [ns] of steps first..last, the first one repeated (the sim's re-sends)."""
    return np.array([first] * repeats_of_first + list(range(first, last + 1))) * MS


PUSH = "/sim/applied_wrench"


def whole_run(first: int = 0, last: int = 999) -> dict[str, np.ndarray]:
    out = {t: stamps(first, last, 40) for t in STATE_TOPICS}
    out.update({t: stamps(first, last - 1, 38) for t in ANSWER_TOPICS})  # last state unanswered
    # the push on change: with the first state (and its repeats), then a push's start and end
    out[PUSH] = np.array([first] * 41 + [first + 100, first + 225]) * MS
    return out


def counts(table: dict[str, np.ndarray]) -> dict[str, int]:
    return {t: len(s) for t, s in table.items()}


# ---------------------------------------------------------------- the check itself, by hand


def test_a_whole_run_with_repeated_messages_is_complete():
    table = whole_run()
    c = check_coverage(table, counts(table), DT)
    assert c.complete and c.holes == ()
    assert (c.first, c.last, c.window) == (0, 999, (0, 999))
    d = c.to_dict()
    assert d["topics"]["/joint_states"] == {"messages": 1040, "steps": 1000, "first": 0,
                                            "last": 999, "every_steps": 1, "on_change": False,
                                            "repeated": 40, "missing": 0, "holes": []}  # fmt: skip
    assert ON_CHANGE_TOPICS == (PUSH,)
    assert d["topics"][PUSH] == {"messages": 43, "steps": 3, "first": 0, "last": 225,
                                 "every_steps": 1, "on_change": True, "repeated": 40,
                                 "missing": 0, "holes": []}  # fmt: skip
    assert d["topics"]["/joint_commands"]["last"] == 998  # the last state needs no answer


def test_a_loss_at_the_end_is_a_hole_and_shrinks_the_window():
    table = whole_run(0, 10024)
    table["/foot/wrench"] = stamps(0, 9754)
    table["/joint_commands"] = stamps(0, 9753)
    table["/clock"] = stamps(0, 9750)[::10]  # /clock is not per step (clock_rate): no hole
    c = check_coverage(table, counts(table), DT)
    assert not c.complete
    holes = {(h.topic, h.first, h.last, h.where) for h in c.holes}
    assert holes == {("/foot/wrench", 9755, 10024, "end"),
                     ("/joint_commands", 9754, 10023, "end")}  # fmt: skip
    assert c.window == (0, 9754)  # state 9754 is the last one with a command


def test_a_recording_cut_inside_its_last_step_ends_with_the_last_state():
    """apc_record stopped while the sim runs cuts at one moment: the step after the last state
    may hold the wrench and the pose (published before the state), not more; anything else
    past the last state, or a further step, is a hole of the state."""
    table = whole_run(0, 999)
    for topic in ("/foot/wrench", "/sim/foot_pose"):
        table[topic] = stamps(0, 1000)
    c = check_coverage(table, counts(table), DT)
    assert c.complete and (c.first, c.last, c.window) == (0, 999, (0, 999)), c.holes
    table["/foot/wrench"] = stamps(0, 1001)  # two steps past the state: the state lost one
    c = check_coverage(table, counts(table), DT)
    assert [(h.topic, h.first, h.last, h.where) for h in c.holes if h.topic == "/joint_states"
            ] == [("/joint_states", 1000, 1001, "end")]  # fmt: skip
    table = whole_run(0, 999)
    table["/joint_commands"] = stamps(0, 1000)  # an answer to a state the bag lacks
    table["/foot/wrench"] = stamps(0, 1000)
    c = check_coverage(table, counts(table), DT)
    assert ("/joint_states", 1000, 1000, "end") in {(h.topic, h.first, h.last, h.where)
                                                    for h in c.holes}  # fmt: skip


def test_a_topic_on_change_is_known_from_its_first_message_on():
    """The push holds from a message's stamp on: its last message may be anywhere before the
    end, and one stamped before the span (a late recorder served the sim's history) covers it;
    a recording that lacks the value at the span's first step has a hole at the start."""
    table = {t: s[s >= 500 * MS] for t, s in whole_run(0, 999).items()}
    table[PUSH] = np.array([0, 600]) * MS  # the history: the value since 0, a change at 600
    c = check_coverage(table, counts(table), DT)
    assert c.complete and (c.first, c.last, c.window) == (500, 999, (500, 999))
    table[PUSH] = np.array([600, 725]) * MS  # the value over 500..599 unknown
    c = check_coverage(table, counts(table), DT)
    assert [(h.topic, h.first, h.last, h.where) for h in c.holes] == [(PUSH, 500, 599, "start")]
    assert c.window == (600, 999)
    assert c.to_dict()["topics"][PUSH]["missing"] == 100


def test_a_recording_started_mid_run_is_said_so():
    table = whole_run(5000, 7999)
    table["/joint_commands"] = stamps(5274, 7998)
    c = check_coverage(table, counts(table), DT)
    (hole,) = c.holes
    assert (hole.topic, hole.first, hole.last, hole.where, hole.steps) == (
        "/joint_commands", 5000, 5273, "start", 274)
    assert hole.describe(DT).startswith("/joint_commands begins 274 steps late")
    assert c.window == (5274, 7999)


def explained_every(table: dict[str, np.ndarray], every: int, jitter: bool = False) -> None:
    """The controller's explanation once per ``every`` steps: the first state answered in each
    period (``jitter``: in some periods a step or two after its start, as in realtime, where
    the controller may skip a state)."""
    last = int(table["/joint_commands"].max() // MS)
    for topic in EXPLAIN_TOPICS:
        starts = np.arange(0, last + 1, every)
        late = (starts // every % 7 == 3) + 2 * (starts // every % 13 == 5) if jitter else 0
        table[topic] = (starts + late) * MS


@pytest.mark.parametrize("jitter", [False, True])
def test_an_explanation_once_per_period_is_complete_and_a_lost_period_is_a_hole(jitter):
    table = whole_run(0, 999)
    explained_every(table, 10, jitter)
    c = check_coverage(table, counts(table), DT)
    assert c.complete and c.window == (0, 999), [h.describe(DT) for h in c.holes]
    topics = c.to_dict()["topics"]
    assert [topics[t]["every_steps"] for t in EXPLAIN_TOPICS] == [10] * 4
    assert topics["/joint_commands"]["every_steps"] == 1
    # a lost message is a whole period without explanation; the end shortens the window
    table["/apc/zmp_model"] = np.delete(table["/apc/zmp_model"], [40, 41])
    table["/apc/reference"] = table["/apc/reference"][table["/apc/reference"] < 700 * MS]
    c = check_coverage(table, counts(table), DT)
    assert [(h.topic, h.first, h.last, h.where) for h in c.holes] == [
        ("/apc/zmp_model", 400, 419, "inside"), ("/apc/reference", 700, 998, "end")]
    assert c.window == (0, 700)


def test_the_foot_pose_at_its_rate_is_complete_and_a_lost_pose_is_a_hole():
    """/sim/foot_pose at the sim's foot_pose_rate (100 Hz in a realtime bringup: every 10th
    step, state 0 included) is judged per period like an explanation topic; a pose the
    recorder lost leaves its period empty: a hole of 10 steps."""
    table = whole_run(0, 999)
    table["/sim/foot_pose"] = np.arange(0, 1000, 10) * MS
    c = check_coverage(table, counts(table), DT)
    assert c.complete and c.window == (0, 999), [h.describe(DT) for h in c.holes]
    assert c.to_dict()["topics"]["/sim/foot_pose"]["every_steps"] == 10
    table["/sim/foot_pose"] = np.delete(table["/sim/foot_pose"], 50)
    c = check_coverage(table, counts(table), DT)
    assert [(h.topic, h.first, h.last, h.where) for h in c.holes] == [
        ("/sim/foot_pose", 500, 509, "inside")]


def test_an_explanation_once_per_period_recorded_from_mid_run_costs_no_window():
    """A recording that begins inside a period lacks that period's message (sent before it
    began): not a hole, and the window still begins where the recording does."""
    table = whole_run(0, 999)
    explained_every(table, 10)
    table = {t: s if t == PUSH else s[s >= 505 * MS] for t, s in table.items()}  # push: history
    c = check_coverage(table, counts(table), DT)
    assert c.complete and (c.first, c.window) == (505, (505, 999))


def test_holes_inside_declared_empty_and_absent_topics():
    table = whole_run()
    table["/sim/foot_pose"] = np.setdiff1d(table["/sim/foot_pose"], np.arange(500, 517) * MS)
    del table["/foot/ankle_wrench"]  # not recorded at all: absent, not a hole
    declared = [*table, "/apc/zmp_model_extra", "/foot/wrench"]
    table.pop("/foot/wrench")  # declared by the bag, but no message: a hole over the span
    c = check_coverage(table, counts(table), DT, declared=declared)
    holes = {(h.topic, h.first, h.last, h.where) for h in c.holes}
    assert holes == {("/sim/foot_pose", 500, 516, "inside"), ("/foot/wrench", 0, 999, "all")}
    assert c.absent == ("/foot/ankle_wrench",)
    assert c.window == (0, 999)  # a hole inside does not cut the window


def test_the_ankle_sensor_topic_is_absent_when_the_sim_did_not_publish_it():
    """/foot/ankle_wrench is published only when asked (the sim's publish_ankle_wrench): a bag
    that declares it (the recorder subscribes to the whole interface) and holds none of it is
    complete; one that holds some of it must hold every step."""
    table = whole_run()
    declared = list(table)
    del table["/foot/ankle_wrench"]
    c = check_coverage(table, counts(table), DT, declared=declared)
    assert c.complete and c.absent == ("/foot/ankle_wrench",)
    assert "/foot/ankle_wrench" not in c.to_dict()["topics"]
    assert run_topics(False) == tuple(t for t in STATE_TOPICS + ON_CHANGE_TOPICS + ANSWER_TOPICS
                                      if t != "/foot/ankle_wrench")  # fmt: skip
    table["/foot/ankle_wrench"] = stamps(0, 899)
    c = check_coverage(table, counts(table), DT, declared=declared)
    assert {(h.topic, h.first, h.last, h.where) for h in c.holes} == {
        ("/foot/ankle_wrench", 900, 999, "end")}
    assert c.window == (0, 899)


# ---------------------------------------------------------------- the report on bags


def test_a_complete_bag_reports_complete_and_exits_0(tmp_path, capsys):
    write_bag(tmp_path / "bag")
    code = report.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--no-figures"])
    out = capsys.readouterr().out
    assert code == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["complete"] is True and m["coverage"]["holes"] == []
    assert m["steps"] == 2000 and m["coverage"]["span_steps"] == [0, 1999]
    assert m["coverage"]["topics"]["/joint_states"]["repeated"] == 30
    assert "coverage: complete, every per-step topic holds steps 0..1999" in out
    assert all(topic in out for topic in STATE_TOPICS + ANSWER_TOPICS)  # one line per topic


def test_a_bag_with_holes_is_refused_as_complete(tmp_path, capsys):
    lose = {"/foot/wrench": range(1730, 2000), "/joint_commands": range(1730, 2000),
            "/sim/foot_pose": range(800, 817)}  # fmt: skip
    write_bag(tmp_path / "bag", lose=lose)
    code = report.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--no-figures"])
    captured = capsys.readouterr()
    assert code == report.EXIT_INCOMPLETE == 3
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["complete"] is False
    holes = {(h["topic"], h["first"], h["last"]) for h in m["coverage"]["holes"]}
    assert holes == {("/foot/wrench", 1730, 1999), ("/joint_commands", 1730, 1998),
                     ("/sim/foot_pose", 800, 816)}  # fmt: skip
    # metrics on the window every topic covers: /foot/wrench holds 0..1729
    assert m["coverage"]["window_steps"] == [0, 1729]
    assert m["steps"] == 1730 and m["duration_s"] == pytest.approx(1.729)
    assert "INCOMPLETE RECORDING" in captured.out
    assert "/foot/wrench ends 270 steps early" in captured.out
    assert "/sim/foot_pose misses 17 steps (steps 800..816" in captured.out
    assert "incomplete" in captured.err and "Traceback" not in captured.err


def test_a_recording_started_mid_run_computes_on_the_common_window(tmp_path, capsys):
    first = 5000
    write_bag(tmp_path / "bag", first=first, last=6999, repeats=0, push=range(5100, 5225),
              active=range(5500, 5600), lose={"/joint_commands": range(first, first + 274)})
    code = report.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--no-figures"])
    out = capsys.readouterr().out
    assert code == report.EXIT_INCOMPLETE
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert "/joint_commands begins 274 steps late (steps 5000..5273" in out
    assert m["coverage"]["window_steps"] == [5274, 6999]
    assert m["steps"] == 6999 - 5274 + 1
    assert m["tracking_pairs"] == m["steps"] - 1  # every state of the window but the last
    assert m["max_abs_torque_nm"] is not None
    # the push (5100..5224) is before the window, the activity (5500..5599) inside it
    assert m["pushes"] == []
    assert m["apc_activations"] == [[pytest.approx(5.5), pytest.approx(5.6)]]
    assert any("cut to steps 5274..6999" in note for note in m["notes"])
