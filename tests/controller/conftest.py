"""Fixtures of the controller tests: the supervisor bench (bench.py), the kinematics, a
recorded demonstration."""

from __future__ import annotations

import pytest
from supervisor_bench import Bench, swing_states

from cdmp.robot.kinematics import Kinematics
from controller.teach import Recorder, build_demo


@pytest.fixture(scope="session")
def kinematics() -> Kinematics:
    return Kinematics.from_mjcf()


@pytest.fixture
def bench(tmp_path) -> Bench:
    return Bench(tmp_path / "library").boot()


@pytest.fixture(scope="session")
def swing_demo(kinematics) -> dict:
    """A demo body recorded from :func:`swing_states` (the real recorder and builder)."""
    rec = Recorder(started_at=1.7e9)
    for st in swing_states(kinematics):
        rec.add(st)
    return build_demo(rec, label="swing")
