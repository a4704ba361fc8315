"""The vehicle's mission states and every way between them, in one table (like h11's ``_state.py``).

Theory of operation: the mission is in one :class:`~shared.messages.MissionState` at a time. Only an
:class:`Event` moves it, and only along a row of :data:`TRANSITIONS`; an event with no row from the current
state changes nothing (the node says so where a person asked for it: an operator command). The node does
what entering a state means (:func:`holds_on_entry`: the autopilot holds; entering RUNNING restarts the step
clock), so the rules live here and the side effects in one place of the node.

Invariants: DONE and ABORTED are final (no row leaves them); RUNNING is entered only from IDLE, PAUSED or
HOLD; HOLD (autopilot lost) is left by the autopilot coming back, an operator PAUSE, or ABORT.
"""

from __future__ import annotations

import enum

from corobot.shared.messages import MissionState

__all__ = ["Event", "TRANSITIONS", "next_state", "is_final", "holds_on_entry"]


class Event(enum.StrEnum):
    """What can move the mission."""

    START = "start"  # operator START (or --autostart at setup)
    RESUME = "resume"  # operator RESUME
    PAUSE = "pause"  # operator PAUSE
    ABORT = "abort"  # operator ABORT
    AUTOPILOT_LOST = "autopilot_lost"  # no autopilot heartbeat / position
    AUTOPILOT_BACK = "autopilot_back"
    COMPLETE = "complete"  # the last step ran (or a restart finds every step done)


_S, _E = MissionState, Event
TRANSITIONS: dict[tuple[MissionState, Event], MissionState] = {
    (_S.IDLE, _E.START): _S.RUNNING,
    (_S.IDLE, _E.RESUME): _S.RUNNING,
    (_S.PAUSED, _E.START): _S.RUNNING,
    (_S.PAUSED, _E.RESUME): _S.RUNNING,
    (_S.RUNNING, _E.PAUSE): _S.PAUSED,
    (_S.HOLD, _E.PAUSE): _S.PAUSED,
    (_S.RUNNING, _E.AUTOPILOT_LOST): _S.HOLD,
    (_S.HOLD, _E.AUTOPILOT_BACK): _S.RUNNING,
    (_S.RUNNING, _E.COMPLETE): _S.DONE,
    (_S.IDLE, _E.COMPLETE): _S.DONE,
    **{(s, _E.ABORT): _S.ABORTED for s in (_S.IDLE, _S.RUNNING, _S.PAUSED, _S.HOLD)},
}


def next_state(state: MissionState, event: Event) -> MissionState | None:
    """The state ``event`` moves ``state`` to, or None if it does not apply there."""
    return TRANSITIONS.get((state, event))


def is_final(state: MissionState) -> bool:
    """DONE and ABORTED: the mission is over; nothing moves it again."""
    return state in (MissionState.DONE, MissionState.ABORTED)


def holds_on_entry(state: MissionState) -> bool:
    """Entering this state stops the vehicle where it is (every state but RUNNING and IDLE)."""
    return state in (MissionState.HOLD, MissionState.PAUSED, MissionState.DONE, MissionState.ABORTED)
