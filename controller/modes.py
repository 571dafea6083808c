"""The supervisor's mode state machine: explicit allowed transitions.

IDLE -> HAND_GUIDANCE | ROBOT_GUIDANCE | AUTONOMOUS | HOLD
HAND_GUIDANCE, ROBOT_GUIDANCE -> IDLE | HOLD
AUTONOMOUS -> IDLE (done, stop) | HOLD (pause, timeout) | RETREAT (collision)
RETREAT -> HOLD (retreat finished: wait for the operator) | IDLE (abort)
HOLD -> IDLE (abort) | AUTONOMOUS (resume, skip)
any -> FAULT (a process lost, driver state stale, driver fault)
FAULT -> IDLE (operator acknowledges, and only when the system is healthy again)
"""

from __future__ import annotations

from dataclasses import dataclass

from cdmp.errors import SupervisorError
from cdmp.protocol import Mode

__all__ = ["ALLOWED", "ModeMachine", "Transition"]

ALLOWED: dict[Mode, frozenset[Mode]] = {
    Mode.IDLE: frozenset({Mode.HAND_GUIDANCE, Mode.ROBOT_GUIDANCE, Mode.AUTONOMOUS, Mode.HOLD}),
    Mode.HAND_GUIDANCE: frozenset({Mode.IDLE, Mode.HOLD}),
    Mode.ROBOT_GUIDANCE: frozenset({Mode.IDLE, Mode.HOLD}),
    Mode.AUTONOMOUS: frozenset({Mode.IDLE, Mode.HOLD, Mode.RETREAT}),
    Mode.RETREAT: frozenset({Mode.HOLD, Mode.IDLE}),
    Mode.HOLD: frozenset({Mode.IDLE, Mode.AUTONOMOUS}),
    Mode.FAULT: frozenset({Mode.IDLE}),
}


@dataclass(frozen=True)
class Transition:
    old: Mode
    new: Mode
    reason: str


class ModeMachine:
    """Holds the mode and refuses transitions the table does not allow."""

    def __init__(self) -> None:
        self.mode = Mode.IDLE
        self.history: list[Transition] = []

    def allowed(self) -> frozenset[Mode]:
        return ALLOWED[self.mode] | {Mode.FAULT}

    def can(self, new: Mode) -> bool:
        return new is Mode.FAULT or new in ALLOWED[self.mode]

    def go(self, new: Mode, reason: str) -> Transition:
        """Change mode. FAULT is always reachable; everything else must be in the table.

        Raises:
            SupervisorError: the transition is not allowed (names the allowed ones).
        """
        if new is self.mode:
            return Transition(self.mode, new, reason)
        if not self.can(new):
            raise SupervisorError(
                f"cannot go from {self.mode.value} to {new.value}",
                value=new.value,
                allowed=sorted(m.value for m in ALLOWED[self.mode]),
            )
        t = Transition(self.mode, new, reason)
        self.mode = new
        self.history.append(t)
        if len(self.history) > 1000:
            del self.history[:500]
        return t
