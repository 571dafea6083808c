"""The cell file (cdmp.config): defaults, every key round-trips, every bad value is named by
its key, the argv equals what `cdmp launch` starts today, and the bus takes its port."""

from __future__ import annotations

import enum
import inspect
import json
import math
import random
import re
import subprocess
import sys
import time
from argparse import Namespace
from pathlib import Path

import pytest

from cdmp.apps.cell import launch_config
from cdmp.apps.launch import process_specs
from cdmp.bus import DEFAULT_PORT, Bus, free_base_port, make_config
from cdmp.config import (
    SUPERVISOR_KEYS,
    CellConfig,
    cell_keys,
    load_cell,
    override,
    parse_cell,
    unread_keys,
)
from cdmp.config.schema import show
from cdmp.errors import BusError, ConfigError
from cdmp.protocol import RetreatPolicy
from cdmp.robot import iiwa14

CELL_FILE = Path(__file__).resolve().parents[2] / "deploy" / "cell.toml"
KEYS = {k.key: k for k in cell_keys()}
SEED = 16


def _spec(key: str):
    section, _, name = key.rpartition(".")
    obj = CellConfig()
    for part in filter(None, section.split(".")):
        obj = getattr(obj, part)
    return {f.name: f for f in obj.__dataclass_fields__.values()}[name].metadata["key"]


def _toml_for(key: str, value_text: str) -> str:
    section, _, name = key.rpartition(".")
    return (f"[{section}]\n" if section else "") + f"{name} = {value_text}\n"


# ------------------------------------------------------------------------------------------
# defaults


def test_defaults_load_and_the_committed_cell_file_is_them():
    assert load_cell(None) == CellConfig()
    assert load_cell(CELL_FILE) == CellConfig()
    assert parse_cell("") == CellConfig()


def test_every_key_is_documented_with_its_default_and_range_in_the_cell_file():
    text = CELL_FILE.read_text()
    for k in cell_keys():
        assert k.doc, k.key
        assert f"\n{k.key.rpartition('.')[2]} = " in text, k.key
        assert f"Default: {show(k.default)}." in " ".join(text.replace("# ", "").split()), k.key
        if k.allowed:
            assert k.allowed in " ".join(text.replace("\n# ", " ").split()), k.key
    assert len(KEYS) == len(cell_keys()) > 50


def test_defaults_are_the_processes_built_in_values():
    """Until the processes read them from the cell, the defaults must equal their constants."""
    from controller.policy import SupervisorPolicy, autonomous_coupling, guidance_coupling
    from drivers.contract import HOLD_DAMPING, HOLD_STIFFNESS, IIWA14_LIMITS
    from drivers.fri.driver import FriConfig
    from drivers.fri.sunrise import SEND_PERIODS
    from generator.handguide import D_FREE, K_FREE
    from library.task import PrimitiveStep

    c = CellConfig()
    policy = SupervisorPolicy()
    assert c.gains.autonomous_stiffness == policy.autonomous_stiffness
    assert c.gains.guidance_stiffness == policy.guidance_stiffness
    assert c.gains.damping_ratio == policy.damping_ratio
    assert c.gains.hand_stiffness == tuple(K_FREE) == policy.hand_stiffness
    assert c.gains.hand_damping == tuple(D_FREE) == policy.hand_damping_ratio
    assert (c.thresholds.collision_force, c.thresholds.guidance_force) == (
        policy.force_threshold, policy.guidance_force_threshold)
    assert (c.thresholds.crossing_task, c.thresholds.crossing_joint, c.retreat.time) == (
        policy.crossing_task, policy.crossing_joint, policy.retreat_time)
    assert c.gains.hold_stiffness == tuple(HOLD_STIFFNESS)
    assert c.gains.hold_damping == tuple(HOLD_DAMPING)
    lim = IIWA14_LIMITS
    assert math.radians(c.limits.joint_margin) == pytest.approx(lim.margin)
    assert (c.limits.stiffness_max, c.limits.damping_min, c.limits.damping_max) == (
        lim.stiffness_max, lim.damping_min, lim.damping_max)
    assert (c.limits.step_slack, c.limits.resume_tolerance, c.limits.max_age) == (
        lim.step_slack, lim.resume_tolerance, lim.max_age)
    auto = autonomous_coupling("task")
    assert auto["force_threshold"] == c.thresholds.collision_force
    assert auto["retreat_time"] == c.retreat.time
    assert guidance_coupling("task")["force_threshold"] == c.thresholds.guidance_force
    for space, crossing in (("task", c.thresholds.crossing_task),
                            ("joint", c.thresholds.crossing_joint)):
        d = autonomous_coupling(space)
        assert math.sqrt((1.0 - d["c"]) / d["b"]) == pytest.approx(crossing)
    step = PrimitiveStep(primitive="p")
    assert (step.threshold, step.timeout) == (c.thresholds.goal, c.thresholds.step_timeout)
    assert step.retreat == c.retreat.policy == RetreatPolicy.PHASE
    fri = FriConfig()
    assert (fri.port, fri.send_period, fri.transport) == (
        c.driver.fri.port, c.driver.fri.send_period, c.driver.fri.transport)
    assert _spec("driver.fri.send_period").choices == SEND_PERIODS
    assert c.bus.port == 0 and "7447" in KEYS["bus.port"].doc and DEFAULT_PORT == 7447
    try:
        from cdmp.apps.launcher import OnFailure, RestartPolicy
    except ImportError:  # the launcher that supervises is not in this checkout
        return
    r, p = c.launcher.restart, RestartPolicy()
    assert (r.backoff, r.backoff_max, r.limit, r.window) == (
        p.backoff, p.backoff_max, p.max_restarts, p.window)
    assert _spec("launcher.restart.on_failure").choices == tuple(m.value for m in OnFailure)


def test_the_cell_gives_the_guard_and_the_supervisor_policy_their_arguments():
    from controller.policy import SupervisorPolicy
    from drivers.contract import IIWA14_LIMITS, GuardLimits

    lim = IIWA14_LIMITS
    fixed = {"q_min": lim.q_min, "q_max": lim.q_max, "qd_max": lim.qd_max,
             "tau_max": lim.tau_max}
    guard = GuardLimits(**fixed, **CellConfig().guard_limits())
    for name in CellConfig().guard_limits():
        assert getattr(guard, name) == pytest.approx(getattr(lim, name)), name
    assert SupervisorPolicy(**CellConfig().supervisor_policy()) == SupervisorPolicy()
    cell = override(CellConfig(), {"limits.max_age": 0.5, "thresholds.collision_force": 7.0,
                                   "limits.joint_margin": 2.0})
    assert GuardLimits(**fixed, **cell.guard_limits()).max_age == 0.5
    assert cell.guard_limits()["margin"] == pytest.approx(math.radians(2.0))
    assert SupervisorPolicy(**cell.supervisor_policy()).force_threshold == 7.0


# ------------------------------------------------------------------------------------------
# round trip

# keys whose values are checked against another key: a change of one comes with these
_COMPANIONS = {
    "driver.sim.burndy_pose": {"driver.sim.burndy": True},
    "driver.sim.cycle_ms": {"driver.command_timeout": 0.5},
    "driver.sim.pair": {"driver.sim.lockstep": True},
    "launcher.restart.backoff": {"launcher.restart.backoff_max": 60.0},
    "limits.damping_min": {f"gains.{g}": (1.0,) * 7 for g in (
        "damping_ratio", "hand_damping", "hold_damping")},
    "limits.damping_max": {f"gains.{g}": (0.1,) * 7 for g in (
        "damping_ratio", "hand_damping", "hold_damping")},
    "limits.stiffness_max": {f"gains.{g}": (1.0,) * 7 for g in (
        "autonomous_stiffness", "guidance_stiffness", "hand_stiffness", "hold_stiffness")},
}


def _valid(rng: random.Random, key: str):
    """A random value ``key`` allows, other than its default where there is another."""
    k, spec = KEYS[key], _spec(key)
    if key == "namespace":
        return rng.choice(["cell1/iiwa", "lab_2", "r-3"])
    if key == "driver.sim.q0":
        return tuple(round(rng.uniform(0.5 * lo, 0.5 * hi), 4) for lo, hi in zip(
            [-2.9, -2.0, -2.9, -2.0, -2.9, -2.0, -3.0], [2.9, 2.0, 2.9, 2.0, 2.9, 2.0, 3.0],
            strict=True))
    if spec.choices is not None:
        others = [c for c in spec.choices if c != k.default] or list(spec.choices)
        return rng.choice(others)
    if k.type is bool:
        return not k.default
    if isinstance(k.type, type) and issubclass(k.type, enum.Enum):
        return rng.choice([m for m in k.type if m != k.default])
    if k.type is str:
        return f"/tmp/cell-{rng.randrange(1000)}.json5"

    def number(kind):
        lo = spec.lo if spec.lo is not None else -100.0
        hi = spec.hi if spec.hi is not None else 100.0
        x = lo + (hi - lo) * rng.uniform(0.01, 1.0)
        return int(round(x)) if kind is int else round(x, 6)

    if k.type in (int, float):
        return number(k.type)
    n = rng.choice([n for n in spec.lengths if n] or [0])
    return tuple(float(number(float)) for _ in range(n))


@pytest.mark.parametrize("key", sorted(KEYS))
def test_every_key_round_trips_through_a_cell_file(key, tmp_path):
    rng = random.Random(f"{SEED}:{key}")
    for _ in range(3):
        changes = {**_COMPANIONS.get(key, {}), key: _valid(rng, key)}
        cell = override(CellConfig(), changes)
        path = tmp_path / "cell.toml"
        path.write_text(cell.to_toml())
        back = load_cell(path)
        assert back == cell
        got = back
        for part in key.split("."):
            got = getattr(got, part)
        want = changes[key]
        assert got == (tuple(want) if isinstance(want, list) else want)
        assert parse_cell(cell.to_toml(comments=True)) == cell


def test_a_paired_cell_runs_the_generator_in_the_lockstep_drivers_process():
    cell = override(CellConfig(), {"driver.sim.lockstep": True, "driver.sim.pair": True,
                                   "generator.rate": 500.0, "sensing.seed": 3})
    argv = cell.process_argv()
    assert "generator" not in argv
    assert argv["driver"][:4] == ("cdmp", "pair", "--rate", "500.0")
    plain = override(CellConfig(), {"driver.sim.lockstep": True, "generator.rate": 500.0,
                                    "sensing.seed": 3}).process_argv()
    assert argv["driver"][4:] == plain["driver"][2:]  # the driver's own flags, unchanged
    assert cell.roles() == ("driver", "generator", "library", "supervisor")
    assert set(cell.niceness()) == set(argv)
    with pytest.raises(ConfigError, match="needs driver.sim.lockstep"):
        override(CellConfig(), {"driver.sim.pair": True})
    with pytest.raises(ConfigError, match="needs driver.kind"):
        override(CellConfig(), {"driver.kind": "fri", "driver.sim.lockstep": True,
                                "driver.sim.pair": True})


def test_all_keys_changed_at_once_round_trip():
    rng = random.Random(SEED)
    changes = {}
    for key in KEYS:
        if key not in ("driver.kind", "driver.sim.lockstep", "driver.sim.viewer") and not any(
                key in c for c in _COMPANIONS.values()) and key not in _COMPANIONS:
            changes[key] = _valid(rng, key)
    cell = override(CellConfig(), changes)
    assert parse_cell(cell.to_toml()) == cell
    assert set(cell.unapplied_keys()) == {k for k in changes if k.split(".")[0] in (
        "gains", "thresholds", "limits", "retreat") and k not in SUPERVISOR_KEYS}


# ------------------------------------------------------------------------------------------
# bad files


def _bad_values(rng: random.Random, key: str) -> list[tuple[str, str]]:
    """(TOML text of a bad value, what the message must say) for ``key``."""
    k, spec = KEYS[key], _spec(key)
    wrong_type = {bool: ["1", '"yes"'], int: ["1.5", '"3"', "true"], float: ['"fast"', "true",
                  "[1.0]"], str: ["3", "true", "[]"]}
    out = [(t, key) for t in wrong_type.get(k.type, [])]
    if isinstance(k.type, type) and issubclass(k.type, enum.Enum):
        out += [('"sideways"', key), ("2", key)]
    if k.type == tuple[float, ...]:
        out += [('"1, 2"', key), ("[" + ", ".join(["1.0"] * 9) + "]", key),
                ('[0.5, "a", 0.5, 0.5, 0.5, 0.5, 0.5]', key)]
    if spec.choices is not None and k.type is not bool:
        out.append(('"nope"' if k.type is str else "0.0042", key))
    if k.type in (int, float) and spec.choices is None:
        if spec.lo is not None:
            below = spec.lo - rng.uniform(0.5, 10) * max(1.0, abs(spec.lo))
            if spec.zero:
                below = rng.randrange(1, int(spec.lo))
            out.append((repr(int(below) if k.type is int else below), spec.allowed()))
            if spec.lo_open:
                out.append((repr(type(spec.lo)(spec.lo) if k.type is float else int(spec.lo)),
                            spec.allowed()))
        if spec.hi is not None:
            above = spec.hi + rng.uniform(0.5, 10) * max(1.0, abs(spec.hi))
            out.append((repr(int(above) + 1 if k.type is int else above), spec.allowed()))
    if k.type == tuple[float, ...] and spec.hi is not None:
        n = spec.lengths[-1]
        out.append(("[" + ", ".join([repr(spec.hi * 2 + 1)] * n) + "]", spec.allowed()))
    if key == "namespace":
        out.append(('"a b"', key))
    return out


@pytest.mark.parametrize("key", sorted(KEYS))
def test_every_bad_value_is_a_config_error_naming_the_key_and_the_range(key):
    rng = random.Random(f"{SEED}:bad:{key}")
    cases = _bad_values(rng, key)
    assert cases, key
    for text, says in cases:
        with pytest.raises(ConfigError) as e:
            parse_cell(_toml_for(key, text))
        msg = str(e.value)
        assert msg.startswith(key), (text, msg)
        assert says.removeprefix("0 or ") in msg, (text, msg)  # bus.port: "... (or 0)"


def test_examples_of_messages():
    with pytest.raises(ConfigError, match=r"^generator\.rate = 0\.5 Hz outside \[10, 5000\]$"):
        parse_cell("[generator]\nrate = 0.5\n")
    with pytest.raises(ConfigError, match=r"^generator\.rte: unknown key; \[generator\] has "
                                          r"rate, rt_priority, zenoh_config$"):
        parse_cell("[generator]\nrte = 1\n")
    with pytest.raises(ConfigError, match=r"^driver\.sim\.q0\[1\] = 3 rad outside"):
        parse_cell("[driver.sim]\nq0 = [0, 3, 0, 0, 0, 0, 0]\n")
    with pytest.raises(ConfigError, match=r"^driver\.sim\.lockstep = true needs driver\.kind"):
        parse_cell('[driver]\nkind = "fri"\n[driver.sim]\nlockstep = true\n')
    with pytest.raises(ConfigError, match=r"^driver\.command_timeout = 0\.015 s must exceed"):
        parse_cell("[driver]\ncommand_timeout = 0.015\n[driver.sim]\ncycle_ms = 8\n")
    with pytest.raises(ConfigError, match=r"^gains\.autonomous_stiffness\[0\] = 300 N m/rad "
                                          r"above limits\.stiffness_max = 200"):
        parse_cell("[limits]\nstiffness_max = 200\n")
    with pytest.raises(ConfigError, match=r"^launcher\.restart\.backoff = 9 s above"):
        parse_cell("[launcher.restart]\nbackoff = 9\n")
    with pytest.raises(ConfigError, match=r"^driver is a string, expected a table"):
        parse_cell('driver = "sim"\n')


@pytest.mark.parametrize("seed", range(40))
def test_random_unknown_keys_and_broken_toml_are_config_errors(seed, tmp_path):
    rng = random.Random(seed)
    key = rng.choice(sorted(KEYS))
    section = key.rpartition(".")[0]
    bogus = f"{section + '.' if section else ''}x{rng.randrange(100)}"
    with pytest.raises(ConfigError, match="^" + re.escape(bogus) + ": unknown key"):
        parse_cell(_toml_for(bogus, "1"))
    lines = CellConfig().to_toml().splitlines()
    at = rng.randrange(len(lines))
    lines[at] = rng.choice(["[", "= =", '"', "[[x]", "x = [1, 2", "y = ="]) + lines[at]
    path = tmp_path / "cell.toml"
    path.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match=r"cell\.toml: not valid TOML"):
        load_cell(path)


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read cell file"):
        load_cell(tmp_path / "none.toml")


def test_sections_built_in_code_are_checked_too():
    from cdmp.config import GeneratorConfig

    with pytest.raises(ConfigError, match=r"^generator\.rate = 1e\+06 Hz outside"):
        GeneratorConfig(rate=1e6)
    with pytest.raises(ConfigError, match=r"^bus\.port = 80 outside \[1024, 65527\] \(or 0\)$"):
        override(CellConfig(), {"bus.port": 80})
    with pytest.raises(ConfigError, match=r"^bus\.prt: unknown key"):
        override(CellConfig(), {"bus.prt": 1})
    assert GeneratorConfig(rate=500).rate == 500.0 and isinstance(GeneratorConfig(rate=500).rate,
                                                                 float)


# ------------------------------------------------------------------------------------------
# argv and environment: what `cdmp launch` starts


_LAUNCH_CASES = {
    "default": ({}, {}),
    "lockstep-viewer": ({"lockstep": True, "viewer": True},
                        {"driver.sim.lockstep": True, "driver.sim.viewer": True}),
    "rate": ({"rate": 500.0}, {"generator.rate": 500.0}),
    "ns-library-zenoh": ({"ns": "cell1/iiwa", "library": "/srv/lib",
                          "zenoh_config": "/etc/cdmp/zenoh/client.json5"},
                         {"namespace": "cell1/iiwa", "library.root": "/srv/lib",
                          "bus.zenoh_config": "/etc/cdmp/zenoh/client.json5"}),
    "fri": ({"driver": "fri"}, {"driver.kind": "fri"}),
    "no-supervisor": ({"no_supervisor": True},
                      {"supervisor.enabled": False, "library.enabled": False}),
    "ideal-sensing": ({"ideal_sensing": True}, {"sensing.ideal": True}),
}


@pytest.mark.parametrize("case", sorted(_LAUNCH_CASES))
def test_argv_equals_what_cdmp_launch_starts_for_the_same_options(case):
    options, changes = _LAUNCH_CASES[case]
    args = Namespace(**{"ns": "iiwa", "zenoh_config": None, "driver": "sim", "lockstep": False,
                        "viewer": False, "rate": 1000.0, "no_supervisor": False, "library": None,
                        **options})
    launched = {s.name: s.argv for s in process_specs(args)}
    cell = override(CellConfig(), changes)
    assert cell.process_argv((sys.executable, "-m", "cdmp.apps.cli")) == launched
    assert list(cell.process_argv()) == list(launched)  # start order, driver first
    assert all(argv[0] == "cdmp" for argv in cell.process_argv().values())


def test_every_flag_the_cell_writes_is_a_flag_of_the_process():
    cell = override(CellConfig(), {
        "router.enabled": True, "router.config": "/etc/cdmp/zenoh/router.json5",
        "driver.command_timeout": 0.05, "driver.rt_priority": 10, "driver.sim.cycle_ms": 2.0,
        "driver.sim.scene": "/tmp/scene.xml", "driver.sim.q0": (0.0,) * 7,
        "driver.sim.burndy": True, "driver.sim.burndy_pose": (0.6, 0.1, 0.2),
        "generator.rt_priority": 5, "supervisor.rate": 50.0, "library.root": "/tmp/lib",
        "sensing.ideal": True, "sensing.seed": 3, "sensing.cutoff": 20.0})
    fri = override(cell, {"driver.kind": "fri", "driver.fri.host": "192.170.10.2",
                          "driver.fri.port": 30201, "driver.fri.send_period": 0.005,
                          "driver.fri.transport": "pyfri"})
    program = (sys.executable, "-m", "cdmp.apps.cli")
    argvs = list(cell.process_argv(program).items()) + [("fri", fri.process_argv(program)[
        "driver"])]
    seen: dict[tuple[str, ...], str] = {}  # --help text of each (sub)command
    for name, argv in argvs:
        cmd = argv[3:]
        sub = [cmd[0], *(w for w in cmd if w in ("sim", "fri", "serve"))]
        helps = ""
        for prefix in {tuple(cmd[:1]), tuple(sub)}:
            if prefix not in seen:
                seen[prefix] = subprocess.run([*program, *prefix, "--help"], capture_output=True,
                                              text=True, timeout=120).stdout
            helps += seen[prefix]
        for flag in (w for w in cmd if w.startswith("--")):
            assert flag in helps, f"{name}: cdmp {' '.join(sub)} has no {flag}"
    assert cell.process_argv()["driver"][-4:] == ("--burndy", "0.600000", "0.100000",
                                                  "0.200000")


def test_the_sim_driver_reads_the_sensing_section_from_its_flags():
    from drivers.cli import _sensing
    from drivers.cli import parser as _parser

    def driver_sensing(cell: CellConfig):
        argv = cell.process_argv()["driver"]
        return argv, _sensing(_parser().parse_args(argv[2:]))

    argv, got = driver_sensing(CellConfig())  # the default: noisy, and no flag for it
    assert got == CellConfig().sensing and not got.ideal
    assert not any(w.startswith("--sensing") or w == "--ideal-sensing" for w in argv)
    changed = override(CellConfig(), {"sensing.ideal": True, "sensing.seed": 42,
                                      "sensing.noise": (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7),
                                      "sensing.mass_error": 0.1, "sensing.cutoff": 25.0})
    argv, got = driver_sensing(changed)
    assert got == changed.sensing
    assert "--ideal-sensing" in argv and argv[argv.index("--sensing-seed") + 1] == "42"
    assert set(json.loads(argv[argv.index("--sensing") + 1])) == {"noise", "mass_error",
                                                                   "cutoff"}
    for bad, says in (('{"cutoff": 0}', "sensing.cutoff"), ('{"noise": [1, 2]}', "sensing.noise"),
                      ('{"gain": 1}', "sensing.gain"), ('[1]', "--sensing"),
                      ('{"seed": 1}', "--sensing"), ("{cutoff", "--sensing")):
        with pytest.raises(ConfigError) as e:
            _sensing(_parser().parse_args(["sim", "--sensing", bad]))
        assert str(e.value).startswith(says), (bad, str(e.value))
    with pytest.raises(ConfigError, match="sensing.seed"):
        _sensing(_parser().parse_args(["sim", "--sensing-seed", "-1"]))


def test_environment_carries_the_bus_port_only_when_set():
    assert CellConfig().environment() == {}
    assert override(CellConfig(), {"bus.port": 27800}).environment() == {
        "CDMP_BUS_PORT": "27800"}


def test_unapplied_keys_name_what_no_process_reads_yet():
    assert CellConfig().unapplied_keys() == ()
    cell = override(CellConfig(), {"thresholds.collision_force": 8.0, "generator.rate": 500.0,
                                   "retreat.policy": "retrace", "retreat.time": 3.0,
                                   "gains.hold_stiffness": (100.0,) * 7,
                                   "gains.autonomous_stiffness": (200.0,) * 7,
                                   "limits.max_age": 0.5, "thresholds.goal": 0.02})
    # the supervisor reads its keys from --config; the driver's guard and hold, the steps'
    # defaults and the retreat policy are built in
    assert cell.unapplied_keys() == ("gains.hold_stiffness", "thresholds.goal",
                                     "limits.max_age", "retreat.policy")
    unread = set(unread_keys())
    assert unread.isdisjoint(SUPERVISOR_KEYS) and set(SUPERVISOR_KEYS) <= set(KEYS)
    assert unread | set(SUPERVISOR_KEYS) == {
        k for k in KEYS if k.split(".")[0] in ("gains", "thresholds", "limits", "retreat")}
    assert {k for k in unread if not k.startswith("limits.")} == {
        "gains.hold_stiffness", "gains.hold_damping", "thresholds.goal",
        "thresholds.step_timeout", "retreat.policy"}
    # the sim driver reads the sensor model; an FRI cell does not
    sensed = override(CellConfig(), {"sensing.ideal": True, "sensing.cutoff": 20.0})
    assert sensed.unapplied_keys() == ()
    assert override(sensed, {"driver.kind": "fri"}).unapplied_keys() == (
        "sensing.ideal", "sensing.cutoff")


def test_the_supervisor_policy_is_exactly_the_supervisor_keys():
    from controller.policy import SupervisorPolicy

    cell = CellConfig()
    for i, k in enumerate(SUPERVISOR_KEYS):  # each key reaches its own policy field
        value = 0.01 + i / 1000 if KEYS[k].type is float else (0.5 + i / 100,) * 7
        changed = SupervisorPolicy(**override(cell, {k: value}).supervisor_policy())
        assert getattr(changed, SUPERVISOR_KEYS[k]) == value, k
        others = [f for f in SUPERVISOR_KEYS.values() if f != SUPERVISOR_KEYS[k]]
        assert all(getattr(changed, f) == getattr(SupervisorPolicy(), f) for f in others), k


def test_the_cell_file_says_which_keys_no_process_reads():
    text = " ".join(CELL_FILE.read_text().replace("# ", "").split())
    for k in cell_keys():
        name = k.key.rpartition(".")[2]
        doc = text[text.index(f"Default: {show(k.default)}.", text.index(
            " ".join(k.doc.split()))):text.index(f" {name} = ")]
        assert ("Not read by any process yet" in doc) == (k.key in unread_keys()), k.key
        assert ("Read by the supervisor" in doc) == (k.key in SUPERVISOR_KEYS), k.key


def test_default_gains_are_the_robot_models():
    from controller.policy import AUTONOMOUS_STIFFNESS, DAMPING, GUIDANCE_STIFFNESS
    from drivers.contract import HOLD_DAMPING, HOLD_STIFFNESS

    g = CellConfig().gains
    assert g.autonomous_stiffness == iiwa14.AUTONOMOUS_STIFFNESS == tuple(AUTONOMOUS_STIFFNESS)
    assert g.guidance_stiffness == iiwa14.GUIDANCE_STIFFNESS == tuple(GUIDANCE_STIFFNESS)
    assert g.hand_stiffness == iiwa14.HAND_STIFFNESS
    assert g.hold_stiffness == iiwa14.HOLD_STIFFNESS == tuple(HOLD_STIFFNESS)
    assert g.damping_ratio == g.hand_damping == g.hold_damping == iiwa14.DAMPING_RATIO == tuple(
        DAMPING) == tuple(HOLD_DAMPING)


# ------------------------------------------------------------------------------------------
# Cell.launch starts the cell's processes


_PY = (sys.executable, "-m", "cdmp.apps.cli")
_CELL_LAUNCH_CASES = {  # Cell.launch's options -> the driver and generator it started before
    "default": ({"pair": False}, ("driver", "--ns", "iiwa", "sim", "--lockstep"), "1000.0"),
    "demo": ({"lockstep": True, "pair": False, "burndy": True, "library": Path("/tmp/lib")},
             ("driver", "--ns", "iiwa", "sim", "--lockstep", "--burndy"), "1000.0"),
    "demo-pose": ({"burndy": [0.6, 0.1, 0.2, 0.5], "pair": False},
                  ("driver", "--ns", "iiwa", "sim", "--lockstep", "--burndy", "0.600000",
                   "0.100000", "0.200000", "0.500000"), "1000.0"),
    "soak": ({"lockstep": False, "rate": 500.0, "command_timeout": 0.05, "port": 27800,
              "scene": "/tmp/scene.xml", "ns": "r2", "zenoh_config": Path("/tmp/z.json5")},
             ("driver", "--ns", "r2", "--zenoh-config", "/tmp/z.json5", "--command-timeout",
              "0.05", "sim", "--scene", "/tmp/scene.xml"), "500.0"),
    "fri": ({"driver": "fri"}, ("driver", "--ns", "iiwa", "fri"), "1000.0"),
}


@pytest.mark.parametrize("options", [{}, {"lockstep": True}, {"burndy": True}])
def test_cell_launch_runs_a_lockstep_sim_as_a_pair_unless_told_otherwise(options):
    cell = launch_config(None, **options)
    argv = cell.process_argv(_PY)
    assert list(argv) == ["driver", "library", "supervisor"]
    assert argv["driver"][:len(_PY) + 5] == (*_PY, "pair", "--rate", "1000.0", "--ns", "iiwa")
    assert cell.roles() == ("driver", "generator", "library", "supervisor")
    two = launch_config(None, pair=False, **options).process_argv(_PY)
    assert argv["driver"][len(_PY) + 3:] == two["driver"][len(_PY) + 1:]
    assert "generator" in two
    # real time: two processes
    assert "generator" in launch_config(None, **{**options, "lockstep": False}).process_argv(_PY)


@pytest.mark.parametrize("case", sorted(_CELL_LAUNCH_CASES))
def test_cell_launch_options_start_what_they_started_before(case):
    options, driver, rate = _CELL_LAUNCH_CASES[case]
    cell = launch_config(None, **options)
    argv = cell.process_argv(_PY)
    assert list(argv) == ["driver", "generator", "library", "supervisor"]
    assert argv["driver"] == (*_PY, *driver)
    common = driver[1:driver.index("sim" if "sim" in driver else "fri")]
    common = tuple(w for i, w in enumerate(common) if w != "--command-timeout" and (
        i == 0 or common[i - 1] != "--command-timeout"))
    assert argv["generator"] == (*_PY, "generator", *common, "--rate", rate)
    assert argv["supervisor"] == (*_PY, "supervisor", *common)
    root = options.get("library")
    assert argv["library"] == (*_PY, "library", "serve", *common,
                               *(("--root", str(root)) if root else ()))
    if "port" in options:
        assert cell.environment() == {"CDMP_BUS_PORT": "27800"}


def test_cell_launch_takes_a_cell_and_dotted_keys_and_names_a_bad_option():
    cell = override(CellConfig(), {"generator.rate": 250.0, "gains.hand_stiffness": (1.0,) * 7})
    got = launch_config(cell, **{"driver.sim.viewer": True, "ns": "r3"})
    assert got == override(cell, {"driver.sim.viewer": True, "namespace": "r3"})
    assert not got.driver.sim.lockstep  # a given cell keeps its own clock
    assert launch_config(None, rate=None) == launch_config(None)  # None: unchanged
    with pytest.raises(ConfigError, match="unknown option 'lokstep'"):
        launch_config(None, lokstep=True)
    with pytest.raises(ConfigError, match=r"^driver\.kind = \"ur5\" is not one of"):
        launch_config(None, driver="ur5")
    with pytest.raises(ConfigError, match=r"^burndy: sim options, but driver\.kind = \"fri\""):
        launch_config(None, driver="fri", burndy=True)
    with pytest.raises(ConfigError, match=r"^driver\.sim\.lockstep = true needs driver\.kind"):
        launch_config(None, driver="fri", lockstep=True)
    with pytest.raises(ConfigError, match=r"^generator\.rate = 0\.5 Hz outside"):
        launch_config(None, rate=0.5)


# ------------------------------------------------------------------------------------------
# the bus takes its port


def test_bus_port_argument_is_checked(monkeypatch):
    monkeypatch.delenv("CDMP_ZENOH_CONFIG", raising=False)  # the local profile takes the port
    with pytest.raises(BusError, match=r"port=80 out of range \[1024, 65527\]"):
        make_config("driver", port=80)
    with pytest.raises(BusError, match="not a port number"):
        make_config("driver", port="7447")  # type: ignore[arg-type]


_TALKER = """
import sys, time
from cdmp.bus import running
with running("driver", port=int(sys.argv[1])) as bus:
    pub = bus.telemetry_publisher("cfgtest/hello")
    print("up", flush=True)
    end = time.monotonic() + 30
    while time.monotonic() < end:
        pub.put(b"hello")
        time.sleep(0.02)
"""


def test_two_processes_talk_on_the_port_given_as_an_argument(monkeypatch):
    monkeypatch.delenv("CDMP_ZENOH_CONFIG", raising=False)
    port, other = free_base_port(), free_base_port()
    monkeypatch.setenv("CDMP_BUS_PORT", str(other))  # the argument wins over the environment
    talker = subprocess.Popen([sys.executable, "-c", _TALKER, str(port)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert talker.stdout.readline().strip() == "up"
        with Bus(None, port=port) as bus:
            latest = bus.latest("cfgtest/hello")
            deadline = time.monotonic() + 20
            while latest.received == 0 and time.monotonic() < deadline:
                latest.wait(0.5)
            assert latest.take() == b"hello"
        assert talker.poll() is None
    finally:
        talker.kill()
        talker.wait(10)


def test_the_api_of_the_bus_has_a_port_everywhere():
    from cdmp.bus import running

    for fn in (make_config, Bus, running):
        assert "port" in inspect.signature(fn).parameters
