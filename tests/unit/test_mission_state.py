"""vehicle.mission_state: the transition table against a matrix written out by hand, and its invariants."""

import pytest

from corobot.shared.messages import MissionState as S
from corobot.vehicle.mission_state import TRANSITIONS, holds_on_entry, is_final, next_state
from corobot.vehicle.mission_state import Event as E

# every (state, event) pair: where it goes, or None (ignored). Written from the design, not from the table.
EXPECTED = {
    S.IDLE: {
        E.START: S.RUNNING,
        E.RESUME: S.RUNNING,
        E.PAUSE: None,
        E.ABORT: S.ABORTED,
        E.AUTOPILOT_LOST: None,
        E.AUTOPILOT_BACK: None,
        E.COMPLETE: S.DONE,
    },
    S.RUNNING: {
        E.START: None,
        E.RESUME: None,
        E.PAUSE: S.PAUSED,
        E.ABORT: S.ABORTED,
        E.AUTOPILOT_LOST: S.HOLD,
        E.AUTOPILOT_BACK: None,
        E.COMPLETE: S.DONE,
    },
    S.PAUSED: {
        E.START: S.RUNNING,
        E.RESUME: S.RUNNING,
        E.PAUSE: None,
        E.ABORT: S.ABORTED,
        E.AUTOPILOT_LOST: None,
        E.AUTOPILOT_BACK: None,
        E.COMPLETE: None,
    },
    S.HOLD: {
        E.START: None,
        E.RESUME: None,
        E.PAUSE: S.PAUSED,
        E.ABORT: S.ABORTED,
        E.AUTOPILOT_LOST: None,
        E.AUTOPILOT_BACK: S.RUNNING,
        E.COMPLETE: None,
    },
    S.DONE: {e: None for e in E},
    S.ABORTED: {e: None for e in E},
}


@pytest.mark.parametrize("state", list(S))
def test_every_pair_goes_where_the_design_says(state):
    for event in E:
        assert next_state(state, event) == EXPECTED[state][event], (state, event)


def test_final_states_have_no_way_out_and_running_is_entered_only_from_idle_paused_or_hold():
    assert {s for s in S if is_final(s)} == {S.DONE, S.ABORTED}
    assert not any(is_final(src) for src, _ in TRANSITIONS)
    assert {src for (src, _), dst in TRANSITIONS.items() if dst is S.RUNNING} == {S.IDLE, S.PAUSED, S.HOLD}


def test_entering_every_state_but_running_and_idle_holds_the_vehicle():
    assert {s for s in S if holds_on_entry(s)} == {S.HOLD, S.PAUSED, S.DONE, S.ABORTED}
