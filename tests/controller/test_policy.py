"""controller.policy: the supervisor's numbers, validated as configuration."""

from __future__ import annotations

import pytest
from supervisor_bench import Bench

from cdmp.errors import ConfigError, SupervisorError
from cdmp.protocol import Space
from controller.policy import SupervisorPolicy


@pytest.mark.parametrize(("kw", "match"), [
    ({"stale_after": -1.0}, r"policy stale_after must be a finite number >= 0, got -1\.0"),
    ({"retry_delay": float("inf")}, "policy retry_delay must be a finite number"),
    ({"generator_timeout": True}, "policy generator_timeout must be a finite number"),
    ({"generator_attempts": 0}, "policy generator_attempts must be an integer >= 1, got 0"),
    ({"n_kernels": 2.5}, "policy n_kernels must be an integer >= 1"),
    ({"autonomous_stiffness": (1.0, 2.0)}, "autonomous_stiffness must be 7 finite values"),
    ({"damping_ratio": (1.5,) * 7}, r"damping_ratio must be 7 finite values in \[0, 1\]"),
    ({"hand_stiffness": "stiff"}, "hand_stiffness must be 7 finite values"),
])
def test_a_bad_policy_is_a_config_error_naming_field_value_and_range(kw, match):
    with pytest.raises(ConfigError, match=match) as info:
        SupervisorPolicy(**kw)
    assert not isinstance(info.value, SupervisorError)  # a configuration, not a refusal
    assert info.value.value == next(iter(kw.values()))
    assert info.value.allowed


def test_the_policy_is_used(tmp_path):
    bench = Bench(tmp_path / "lib", policy=SupervisorPolicy(stale_after=1.0)).boot()
    bench.state_on = False
    bench.run_for(0.5)
    assert bench.mode == "IDLE"  # the default 0.3 s would have faulted


def test_policy_from_a_cell_file(tmp_path):
    cell = tmp_path / "cell.toml"
    cell.write_text("[thresholds]\ncollision_force = 7.0\n[gains]\n"
                    "autonomous_stiffness = [400.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0]\n")
    policy = SupervisorPolicy.from_cell(cell)
    assert policy.force_threshold == 7.0 and policy.autonomous_stiffness[0] == 400.0
    assert policy.autonomous_coupling(Space.JOINT)["force_threshold"] == 7.0
    assert SupervisorPolicy.from_cell(None) == SupervisorPolicy()
    cell.write_text("[thresholds]\ncollision_force = -1.0\n")
    with pytest.raises(ConfigError, match="thresholds.collision_force = -1 N outside"):
        SupervisorPolicy.from_cell(cell)
