"""The mode machine: every transition the table allows, every one it refuses, FAULT always."""

from __future__ import annotations

import itertools

import pytest

from cdmp.errors import SupervisorError
from cdmp.protocol import Mode
from controller.modes import ALLOWED, ModeMachine, Transition

PAIRS = [(a, b) for a, b in itertools.product(Mode, Mode) if a is not b]


def _machine_in(mode: Mode) -> ModeMachine:
    m = ModeMachine()
    m.mode = mode
    return m


def test_starts_idle_with_no_history():
    m = ModeMachine()
    assert m.mode is Mode.IDLE and m.history == []


def test_the_table_is_the_documented_one():
    assert {
        Mode.IDLE: {Mode.HAND_GUIDANCE, Mode.ROBOT_GUIDANCE, Mode.AUTONOMOUS, Mode.HOLD},
        Mode.HAND_GUIDANCE: {Mode.IDLE, Mode.HOLD},
        Mode.ROBOT_GUIDANCE: {Mode.IDLE, Mode.HOLD},
        Mode.AUTONOMOUS: {Mode.IDLE, Mode.HOLD, Mode.RETREAT},
        Mode.RETREAT: {Mode.HOLD, Mode.IDLE},
        Mode.HOLD: {Mode.IDLE, Mode.AUTONOMOUS},
        Mode.FAULT: {Mode.IDLE},
    } == ALLOWED


@pytest.mark.parametrize("old, new", [p for p in PAIRS if p[1] in ALLOWED[p[0]]
                                      or p[1] is Mode.FAULT], ids=str)
def test_allowed_transitions_change_the_mode_and_are_recorded(old, new):
    m = _machine_in(old)
    assert m.can(new) and new in m.allowed()
    t = m.go(new, "because")
    assert t == Transition(old, new, "because")
    assert m.mode is new and m.history == [t]


@pytest.mark.parametrize("old, new", [p for p in PAIRS if p[1] not in ALLOWED[p[0]]
                                      and p[1] is not Mode.FAULT], ids=str)
def test_refused_transitions_name_the_allowed_ones_and_change_nothing(old, new):
    m = _machine_in(old)
    assert not m.can(new) and new not in m.allowed()
    with pytest.raises(SupervisorError, match=f"cannot go from {old.value} to {new.value}") as e:
        m.go(new, "no")
    assert e.value.value == new.value
    assert e.value.allowed == sorted(x.value for x in ALLOWED[old])
    assert m.mode is old and m.history == []


def test_staying_in_a_mode_is_no_transition():
    m = ModeMachine()
    t = m.go(Mode.IDLE, "again")
    assert (t.old, t.new) == (Mode.IDLE, Mode.IDLE) and m.history == []


def test_fault_is_reachable_from_everywhere_and_left_only_to_idle():
    for mode in Mode:
        assert _machine_in(mode).can(Mode.FAULT)
    m = _machine_in(Mode.FAULT)
    assert m.allowed() == {Mode.IDLE, Mode.FAULT}


def test_history_is_bounded():
    m = ModeMachine()
    for i in range(1001):
        m.go(Mode.HOLD if m.mode is Mode.IDLE else Mode.IDLE, str(i))
    assert len(m.history) == 501
    assert m.history[-1].reason == "1000" and m.history[0].reason == "500"
