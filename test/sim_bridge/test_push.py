"""Push windows and the schedule's policy (pure logic, no simulator)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from msg_tools.errors import ApcError
from sim_bridge.push import (
    Push,
    PushRejectedError,
    PushRequest,
    PushSchedule,
    accepted_from_json,
    accepted_to_json,
    push_request_from_json,
    push_to_json,
)

DT = 0.001
LINKS = ("foot", "ankle_link", "shank", "thigh", "hip_link", "waist", "trunk")


def paper_push(start: float = 2.5, link: str = "trunk") -> Push:
    """The paper's push: 2 N along x for 0.125 s."""
    return Push(link=link, force=(2.0, 0.0, 0.0), start=start, duration=0.125)


def test_paper_window_is_steps_2500_to_2624() -> None:
    push = paper_push()
    assert push.start_step(DT) == 2500
    assert push.end_step(DT) == 2625
    assert not push.active(2499, DT)
    assert push.active(2500, DT)
    assert push.active(2624, DT)
    assert not push.active(2625, DT)
    assert push.impulse(DT) == pytest.approx((0.25, 0.0, 0.0))


def test_all_three_paper_pushes_land_on_whole_steps() -> None:
    for start, first in ((2.5, 2500), (5.5, 5500), (8.5, 8500)):
        push = paper_push(start)
        assert (push.start_step(DT), push.end_step(DT)) == (first, first + 125)


def test_a_very_short_push_lasts_one_step() -> None:
    push = Push("trunk", (1.0, 0.0, 0.0), start=0.010, duration=1e-5)
    assert (push.start_step(DT), push.end_step(DT)) == (10, 11)


@given(
    start_steps=st.integers(min_value=0, max_value=100_000),
    steps=st.integers(min_value=1, max_value=10_000),
)
def test_windows_of_whole_step_times_are_exact(start_steps: int, steps: int) -> None:
    push = Push("trunk", (1.0, 0.0, 0.0), start=start_steps * DT, duration=steps * DT)
    assert push.start_step(DT) == start_steps
    assert push.end_step(DT) - push.start_step(DT) == steps


def test_push_is_normalised_to_float_tuples() -> None:
    push = Push("waist", [0, 2, 0], offset=[0.0, 0.01, 0.0], start=1, duration=1)  # type: ignore[arg-type]
    assert push.force == (0.0, 2.0, 0.0)
    assert push.offset == (0.0, 0.01, 0.0)
    assert isinstance(push.start, float)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"force": (math.nan, 0.0, 0.0)}, "force[0]"),
        ({"force": (0.0, math.inf, 0.0)}, "force[1]"),
        ({"force": (1.0, 0.0)}, "3 components"),
        ({"offset": (0.0, 0.0, math.nan)}, "offset[2]"),
        ({"duration": 0.0}, "duration"),
        ({"duration": -0.1}, "duration"),
        ({"start": -0.001}, "start"),
        ({"start": math.nan}, "start"),
        ({"link": ""}, "link"),
    ],
)
def test_invalid_pushes_are_refused_with_the_field(kwargs: dict, words: str) -> None:
    args = {"link": "trunk", "force": (2.0, 0.0, 0.0), "start": 1.0, "duration": 0.125}
    args.update(kwargs)
    with pytest.raises(PushRejectedError, match=words.replace("[", r"\[").replace("]", r"\]")):
        Push(**args)


def test_push_rejected_error_is_an_apc_value_error_with_reason() -> None:
    with pytest.raises(PushRejectedError) as info:
        Push("trunk", (1.0, 0.0, 0.0), duration=0.0)
    assert isinstance(info.value, ApcError)
    assert isinstance(info.value, ValueError)
    assert "duration" in info.value.reason


def test_forces_at_follows_the_window_exactly() -> None:
    schedule = PushSchedule(dt=DT, links=LINKS)
    schedule.add(paper_push())
    active = [k for k in range(2400, 2700) if schedule.forces_at(k)]
    assert active == list(range(2500, 2625))
    assert schedule.forces_at(2500) == (("trunk", (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)),)


def test_forces_at_queried_out_of_order_stays_right() -> None:
    # The cache must not assume monotonic steps (reset, replays).
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5))
    schedule.add(paper_push(5.5))
    for k in (5600, 2500, 0, 2624, 2625, 5499, 5500, 5624, 5625, 2499):
        expected = 2500 <= k < 2625 or 5500 <= k < 5625
        assert bool(schedule.forces_at(k)) == expected, k


def test_same_link_overlap_is_refused_and_changes_nothing() -> None:
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5))
    with pytest.raises(PushRejectedError, match="overlap"):
        schedule.add(Push("trunk", (0.0, 1.0, 0.0), start=2.6, duration=0.5))
    with pytest.raises(PushRejectedError, match="overlap"):
        schedule.add(Push("trunk", (0.0, 1.0, 0.0), start=2.0, duration=0.501))
    assert len(schedule.pushes) == 1


def test_back_to_back_pushes_on_one_link_are_allowed() -> None:
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5))
    schedule.add(Push("trunk", (0.0, 1.0, 0.0), start=2.625, duration=0.1))
    assert schedule.forces_at(2624)[0][1] == (2.0, 0.0, 0.0)
    assert schedule.forces_at(2625)[0][1] == (0.0, 1.0, 0.0)


def test_pushes_on_different_links_superpose() -> None:
    schedule = PushSchedule(dt=DT, links=LINKS)
    schedule.add(paper_push(2.5, "trunk"))
    schedule.add(Push("waist", (0.0, 2.0, 0.0), start=2.55, duration=0.125))
    assert [f[0] for f in schedule.forces_at(2560)] == ["trunk", "waist"]
    assert [f[0] for f in schedule.forces_at(2640)] == ["waist"]


def test_start_in_the_past_is_refused() -> None:
    schedule = PushSchedule(dt=DT)
    with pytest.raises(PushRejectedError, match="past"):
        schedule.add(paper_push(2.5), now_step=2501)
    schedule.add(paper_push(2.5), now_step=2500)  # starting on the next step is fine
    assert len(schedule.pushes) == 1


def test_unknown_link_is_refused_with_the_valid_names() -> None:
    schedule = PushSchedule(dt=DT, links=LINKS)
    with pytest.raises(PushRejectedError, match="unknown link 'torso'.*trunk"):
        schedule.add(paper_push(link="torso"))


def test_force_above_max_is_refused() -> None:
    schedule = PushSchedule(dt=DT, max_force=10.0)
    schedule.add(Push("trunk", (6.0, 8.0, 0.0), start=1.0))  # exactly 10 N
    with pytest.raises(PushRejectedError, match="max_force"):
        schedule.add(Push("waist", (6.0, 8.0, 0.1), start=1.0))


def test_cancel_drops_pending_and_cuts_running() -> None:
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5, "trunk"))
    schedule.add(paper_push(2.5, "waist"))
    schedule.add(paper_push(5.5, "trunk"))
    assert schedule.cancel(now_step=2550) == 3
    assert schedule.forces_at(2549) != ()
    assert schedule.forces_at(2550) == ()
    assert schedule.forces_at(5500) == ()
    assert [p.link for p in schedule.pushes] == ["trunk", "waist"]
    assert schedule.pushes[0].duration == pytest.approx(0.050)
    # The cut window is free again from now on.
    schedule.add(paper_push(2.55, "trunk"), now_step=2550)


def test_cancel_before_start_removes_everything() -> None:
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5))
    assert schedule.cancel(now_step=100) == 1
    assert schedule.pushes == ()
    assert schedule.forces_at(2500) == ()


def test_clear_forgets_all() -> None:
    schedule = PushSchedule(dt=DT)
    schedule.add(paper_push(2.5))
    schedule.forces_at(2500)
    schedule.clear()
    assert schedule.forces_at(2500) == ()


@given(
    windows=st.lists(
        st.tuples(
            st.sampled_from(("trunk", "waist", "foot")),
            st.integers(min_value=0, max_value=300),
            st.integers(min_value=1, max_value=60),
        ),
        max_size=8,
    ),
    queries=st.lists(st.integers(min_value=0, max_value=400), min_size=1, max_size=40),
    cancel_at=st.one_of(st.none(), st.integers(min_value=0, max_value=400)),
)
def test_forces_at_matches_a_brute_force_scan(
    windows: list[tuple[str, int, int]], queries: list[int], cancel_at: int | None
) -> None:
    # The cached forces_at must agree with Push.active for any accepted set and query order.
    schedule = PushSchedule(dt=DT)
    for i, (link, start, steps) in enumerate(windows):
        try:
            schedule.add(
                Push(link, (float(i + 1), 0.0, 0.0), start=start * DT, duration=steps * DT)
            )
        except PushRejectedError:
            pass
    if cancel_at is not None:
        schedule.forces_at(cancel_at)  # warm the cache before mutating
        schedule.cancel(cancel_at)
    for k in queries:
        expected = [(p.link, p.force) for p in schedule.pushes if p.active(k, DT)]
        assert [(link, force) for link, force, _ in schedule.forces_at(k)] == expected
        if cancel_at is not None and k >= cancel_at:
            assert schedule.forces_at(k) == ()


# -- the /sim/push request and /sim/accepted_pushes codec ---------------------------------------


def test_push_request_round_trips_through_json():
    push = Push(link="trunk", force=(2.0, -1.5, 0.25), offset=(0.0, 0.0, 0.03), start=2.5,
                duration=0.125)
    request = push_request_from_json(push_to_json(7, push))
    assert request == PushRequest(push, 7)
    assert push_request_from_json('{"link": "waist", "force": [0, 1, 0], "duration": 1}') == \
        PushRequest(Push(link="waist", force=(0.0, 1.0, 0.0), start=0.0, duration=1.0), None)
    assert push_request_from_json('{"cancel": true}') is None


@pytest.mark.parametrize("text, reason", [
    ("nope", "not JSON"),
    ("[1, 2]", "must be a JSON object"),
    ('{"link": "trunk", "force": [1, 0, 0], "duration": 0.1, "colour": 1}', "unknown keys"),
    ('{"link": "trunk", "force": [1, 0, 0]}', "missing keys"),
    ('{"link": "trunk", "force": [1, 0, 0], "duration": 0.1, "id": "a"}', "id='a'"),
    ('{"link": "trunk", "force": [1, 0, 0], "duration": 0.1, "id": true}', "id=True"),
    ('{"link": 3, "force": [1, 0, 0], "duration": 0.1}', "link=3"),
    ('{"cancel": false}', "cancel request"),
])
def test_malformed_push_requests_are_rejected_with_the_reason(text, reason):
    with pytest.raises(PushRejectedError, match=re.escape(reason)):
        push_request_from_json(text)


def test_accepted_pushes_round_trip_and_reject_other_text():
    entries = [(1, 2500), (2, 5500), (40, 8500)]
    assert accepted_from_json(accepted_to_json(entries)) == entries
    assert accepted_from_json(accepted_to_json([])) == []
    for text in ("", "{}", '{"accepted": [[1]]}', '{"accepted": 3}'):
        with pytest.raises(PushRejectedError):
            accepted_from_json(text)
