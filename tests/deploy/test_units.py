"""The systemd units and the launch spec: ordering (driver, then generator, then supervisor;
the library before the supervisor), restart policy with limits, and the two agreeing."""

from __future__ import annotations

import configparser
import graphlib
import shlex
import subprocess
import sys
import tomllib
from argparse import Namespace
from pathlib import Path

import pytest

from cdmp.apps.launch import process_specs

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNITS = DEPLOY / "systemd"
ROLES = ("driver", "generator", "library", "supervisor")


class _Multi(dict):
    """configparser storage that keeps repeated keys (Environment=, EnvironmentFile=)."""

    def __setitem__(self, key, value):
        if isinstance(value, list) and isinstance(self.get(key), list):
            self[key].extend(value)
        else:
            super().__setitem__(key, value)


def unit(name: str) -> configparser.RawConfigParser:
    p = configparser.RawConfigParser(dict_type=_Multi, strict=False, interpolation=None)
    p.optionxform = str  # systemd keys are case-sensitive
    assert p.read(UNITS / name), f"no unit {name}"
    return p


def words(section, key: str) -> list[str]:
    return " ".join(section.get(key, "").split("\n")).split()


def env_defaults(service) -> dict[str, str]:
    return dict(line.split("=", 1) for line in service.get("Environment", "").split("\n") if line)


def spec() -> dict:
    return tomllib.loads((DEPLOY / "launch.toml").read_text())


@pytest.fixture(scope="module")
def services() -> dict[str, configparser.RawConfigParser]:
    return {role: unit(f"cdmp-{role}.service") for role in (*ROLES, "router")}


def test_every_unit_file_is_listed_and_parses():
    names = sorted(p.name for p in UNITS.iterdir())
    assert names == sorted(["cdmp.target", *(f"cdmp-{r}.service" for r in (*ROLES, "router"))])


@pytest.mark.parametrize("role", (*ROLES, "router"))
def test_service_restarts_on_failure_with_limits_and_stops_in_bounded_time(services, role):
    u = services[role]
    s = u["Service"]
    assert s["Restart"] == "on-failure"
    assert 0 < float(s["RestartSec"]) <= 10
    assert 1 <= int(u["Unit"]["StartLimitBurst"]) <= 10
    assert int(u["Unit"]["StartLimitIntervalSec"]) >= int(u["Unit"]["StartLimitBurst"]) * float(
        s["RestartSec"]), "the start limit must be able to trip"
    assert s["KillSignal"] == "SIGTERM"  # every process closes its session on SIGTERM
    assert 0 < int(s["TimeoutStopSec"]) <= 30
    assert s["Type"] in ("exec", "simple", "notify")
    assert s["User"] != "root" and s["NoNewPrivileges"] == "yes"
    assert u["Unit"]["PartOf"] == "cdmp.target"
    assert u["Install"]["WantedBy"] == "cdmp.target"


def _order_graph(services) -> dict[str, set[str]]:
    """role -> roles that must have started before it (After= and the others' Before=)."""
    graph: dict[str, set[str]] = {r: set() for r in services}
    for role, u in services.items():
        for other in words(u["Unit"], "After"):
            if other.startswith("cdmp-"):
                graph[role].add(other.removeprefix("cdmp-").removesuffix(".service"))
        for other in words(u["Unit"], "Before"):
            graph[other.removeprefix("cdmp-").removesuffix(".service")].add(role)
    return graph


def test_start_order_driver_then_generator_then_supervisor_library_before_supervisor(services):
    graph = _order_graph(services)
    order = list(graphlib.TopologicalSorter(graph).static_order())  # raises on a cycle
    assert order.index("driver") < order.index("generator") < order.index("supervisor")
    assert order.index("library") < order.index("supervisor")
    assert order[0] == "router"
    # direct requirements, not only by transitivity
    assert "driver" in graph["generator"]
    assert {"generator", "library"} <= graph["supervisor"]
    assert not graph["driver"] - {"router"}, "the driver waits for nothing but the router"
    assert "driver" not in graph["library"], "the library needs no robot"


def test_target_pulls_in_the_four_processes_and_starts_at_boot():
    t = unit("cdmp.target")
    assert set(words(t["Unit"], "Wants")) >= {f"cdmp-{r}.service" for r in ROLES}
    assert "cdmp-router.service" not in words(t["Unit"], "Wants"), "the router is optional"
    assert t["Install"]["WantedBy"] == "multi-user.target"


@pytest.mark.parametrize("role", (*ROLES, "router"))
def test_exec_start_runs_the_role_with_options_the_cli_knows(services, role):
    s = services[role]["Service"]
    argv = shlex.split(s["ExecStart"])
    assert argv[0].startswith("/") and argv[0].endswith("/cdmp")
    assert argv[1] == role
    defaults = env_defaults(s)
    assert "CDMP_NS" in defaults
    for word in argv[2:]:
        if word.startswith("$"):
            assert word.strip("${}") in defaults, f"{word} has no default in {role}'s unit"
    sub = argv[1:3] if role == "library" else argv[1:2]
    help_text = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", *sub, "--help"],
                               capture_output=True, text=True, timeout=60).stdout
    for flag in (w for w in argv[2:] if w.startswith("--")):
        assert flag in help_text, f"cdmp {' '.join(sub)} has no {flag}"


def test_launch_spec_is_well_formed():
    s = spec()
    assert s["version"] == 1
    names = [p["name"] for p in s["process"]]
    assert len(set(names)) == len(names)
    seen: set[str] = set()
    for p in s["process"]:
        assert p["command"][0] == "cdmp"
        assert set(p["after"]) <= seen, f"{p['name']} starts after one listed later"
        assert p["ready"] in ("alive", "line")
        if p["ready"] == "line":
            assert p["ready_line"]
        seen.add(p["name"])
    assert s["restart"]["policy"] in ("never", "on-failure", "always")
    assert [n for n in names if n in ROLES][0] == "driver"


def test_launch_spec_agrees_with_the_units(services):
    s = spec()
    r = s["restart"]
    graph = _order_graph(services)
    for p in s["process"]:
        u = services[p["name"]]
        assert u["Service"]["Restart"] == p.get("restart", r["policy"])
        assert float(u["Service"]["RestartSec"]) == r["delay_s"]
        assert int(u["Unit"]["StartLimitBurst"]) == r["max_restarts"]
        assert int(u["Unit"]["StartLimitIntervalSec"]) == r["window_s"]
        assert int(u["Service"]["TimeoutStopSec"]) == s["group"]["stop_grace_s"]
        assert set(p["after"]) <= graph[p["name"]], p["name"]
        assert shlex.split(u["Service"]["ExecStart"])[1] == p["command"][1]


def test_launch_spec_order_is_cdmp_launch_order():
    args = Namespace(ns="iiwa", zenoh_config=None, driver="sim", lockstep=False, viewer=False,
                     rate=1000.0, no_supervisor=False, library=None)
    launched = [sp.name for sp in process_specs(args)]
    listed = [p["name"] for p in spec()["process"] if p.get("enabled", True)]
    assert [n for n in listed if n in launched] == launched
