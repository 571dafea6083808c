"""The systemd units and the cell file: ordering (driver, then generator, then supervisor;
the library before the supervisor), restart policy with limits, and the committed units being
exactly what `cdmp deploy units` generates from deploy/cell.toml."""

from __future__ import annotations

import configparser
import graphlib
import shlex
import subprocess
import sys
from argparse import Namespace
from pathlib import Path

import pytest

from cdmp.apps.launch import process_specs
from cdmp.apps.units import main as deploy_main
from cdmp.apps.units import render_cell_file, render_units
from cdmp.config import CellConfig, load_cell, override
from cdmp.errors import ConfigError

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


def unit_at(path: Path) -> configparser.RawConfigParser:
    p = configparser.RawConfigParser(dict_type=_Multi, strict=False, interpolation=None)
    p.optionxform = str  # systemd keys are case-sensitive
    assert p.read(path), f"no unit {path}"
    return p


def unit(name: str) -> configparser.RawConfigParser:
    return unit_at(UNITS / name)


def words(section, key: str) -> list[str]:
    return " ".join(section.get(key, "").split("\n")).split()


def env_defaults(service) -> dict[str, str]:
    return dict(line.split("=", 1) for line in service.get("Environment", "").split("\n") if line)


def cell() -> CellConfig:
    return load_cell(DEPLOY / "cell.toml")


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
    assert float(s["RestartSec"]) <= float(s.get("RestartMaxDelaySec", s["RestartSec"])) <= 60
    assert 1 <= int(u["Unit"]["StartLimitBurst"]) <= 10
    assert float(u["Unit"]["StartLimitIntervalSec"]) >= int(u["Unit"]["StartLimitBurst"]) * float(
        s["RestartSec"]), "the start limit must be able to trip"
    assert s["KillSignal"] == "SIGTERM"  # every process closes its session on SIGTERM
    assert 0 < float(s["TimeoutStopSec"]) <= 30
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
    assert argv[argv.index("--ns") + 1] == cell().namespace
    defaults = env_defaults(s)
    for word in argv[2:]:
        if word.startswith("$"):
            assert word.strip("${}") in defaults, f"{word} has no default in {role}'s unit"
    sub = argv[1:3] if role == "library" else argv[1:2]
    help_text = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", *sub, "--help"],
                               capture_output=True, text=True, timeout=60).stdout
    for flag in (w for w in argv[2:] if w.startswith("--")):
        assert flag in help_text, f"cdmp {' '.join(sub)} has no {flag}"


def test_committed_units_are_the_ones_generated_from_the_cell_file():
    generated = render_units(cell())
    assert sorted(generated) == sorted(p.name for p in UNITS.iterdir())
    for name, text in generated.items():
        assert (UNITS / name).read_text() == text, (
            f"{name} differs: run cdmp deploy units --config deploy/cell.toml --out "
            "deploy/systemd")
    assert deploy_main(["units", "--config", str(DEPLOY / "cell.toml"), "--out", str(UNITS),
                        "--check"]) == 0


def test_committed_cell_file_is_the_documented_default_cell():
    assert (DEPLOY / "cell.toml").read_text() == render_cell_file(), (
        "run cdmp deploy cell --out deploy/cell.toml")
    assert cell() == CellConfig()


def test_units_follow_the_cell_file(tmp_path):
    """Change the cell, regenerate: the units carry the change (and --check sees it)."""
    path = tmp_path / "cell.toml"
    path.write_text('namespace = "cell1/iiwa"\n[bus]\nport = 27800\n'
                    '[driver]\nkind = "fri"\n[driver.fri]\nhost = "192.170.10.2"\n'
                    'transport = "pyfri"\n[generator]\nrate = 500\n[library]\n'
                    'root = "/srv/lib"\n[launcher]\ngrace = 7\n[launcher.restart]\n'
                    'backoff = 2\nbackoff_max = 2\nlimit = 3\nwindow = 30\n')
    out = tmp_path / "units"
    assert deploy_main(["units", "--config", str(path), "--out", str(out), "--exe",
                        "/usr/bin/cdmp", "--user", "robot"]) == 0
    assert deploy_main(["units", "--config", str(DEPLOY / "cell.toml"), "--out", str(out),
                        "--check"]) == 1
    drv, gen, lib = (unit_at(out / f"cdmp-{r}.service")["Service"]
                     for r in ("driver", "generator", "library"))
    assert shlex.split(drv["ExecStart"]) == ["/usr/bin/cdmp", "driver", "--ns", "cell1/iiwa",
                                             "fri", "--host", "192.170.10.2", "--transport",
                                             "pyfri"]
    assert shlex.split(gen["ExecStart"])[-2:] == ["--rate", "500.0"]
    assert shlex.split(lib["ExecStart"])[-2:] == ["--root", "/srv/lib"]
    assert "CDMP_LIBRARY" not in env_defaults(lib)
    for s in (drv, gen, lib):
        assert env_defaults(s)["CDMP_BUS_PORT"] == "27800"
        assert s["User"] == "robot" and s["TimeoutStopSec"] == "7" and s["RestartSec"] == "2"
        assert "RestartSteps" not in s
    u = unit_at(out / "cdmp-driver.service")["Unit"]
    assert (u["StartLimitBurst"], u["StartLimitIntervalSec"]) == ("3", "30")


def test_a_cell_without_supervisor_is_a_target_without_it(tmp_path):
    c = override(CellConfig(), {"supervisor.enabled": False, "library.enabled": False})
    files = render_units(c)
    assert "cdmp-supervisor.service" not in files and "cdmp-library.service" not in files
    target = files["cdmp.target"]
    assert "cdmp-driver.service cdmp-generator.service\n" in target


def test_unit_order_is_cdmp_launch_order(services):
    args = Namespace(ns="iiwa", zenoh_config=None, driver="sim", lockstep=False, viewer=False,
                     rate=1000.0, no_supervisor=False, library=None)
    launched = [sp.name for sp in process_specs(args)]
    graph = _order_graph(services)
    for i, name in enumerate(launched):  # the launch order is one the units allow
        assert graph[name] & set(launched) <= set(launched[:i]), name
    assert list(cell().process_argv()) == launched


def test_deploy_check_prints_the_commands_and_warns_of_what_no_process_reads(tmp_path, capsys):
    path = tmp_path / "cell.toml"
    path.write_text("[bus]\nport = 27800\n[thresholds]\ncollision_force = 8\n")
    assert deploy_main(["check", "--config", str(path)]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines() == ["driver: cdmp driver --ns iiwa sim",
                                "generator: cdmp generator --ns iiwa --rate 1000.0",
                                "library: cdmp library serve --ns iiwa",
                                f"supervisor: cdmp supervisor --ns iiwa --config {path}",
                                "environment: CDMP_BUS_PORT=27800"]
    assert err == ""  # the supervisor reads collision_force from --config
    path.write_text("[thresholds]\ncollision_force = 8\ngoal = 0.02\n[gains]\n"
                    "hold_stiffness = [100, 100, 100, 100, 100, 100, 100]\n"
                    "[limits]\nmax_age = 0.5\n[retreat]\npolicy = \"retrace\"\n")
    assert deploy_main(["check", "--config", str(path)]) == 0
    err = capsys.readouterr().err
    warned = [line.split(": ", 1)[1].split()[0] for line in err.splitlines()]
    assert warned == ["gains.hold_stiffness", "thresholds.goal", "limits.max_age",
                      "retreat.policy"]
    path.write_text("[generator]\nrate = 0.5\n")
    with pytest.raises(ConfigError, match=r"^generator\.rate = 0\.5 Hz outside \[10, 5000\]$"):
        deploy_main(["check", "--config", str(path)])


def test_the_supervisor_unit_reads_the_installed_cell_file(tmp_path, services):
    argv = shlex.split(services["supervisor"]["Service"]["ExecStart"])
    assert argv[argv.index("--config") + 1] == "/etc/cdmp/cell.toml"
    for role in ("router", "driver", "generator", "library"):  # only the supervisor reads it
        assert "/etc/cdmp/cell.toml" not in services[role]["Service"]["ExecStart"], role
    out = tmp_path / "units"
    assert deploy_main(["units", "--out", str(out), "--cell-file", "/srv/cdmp/cell1.toml"]) == 0
    sup = shlex.split(unit_at(out / "cdmp-supervisor.service")["Service"]["ExecStart"])
    assert sup[-2:] == ["--config", "/srv/cdmp/cell1.toml"]
    assert deploy_main(["units", "--out", str(out), "--cell-file", ""]) == 0
    sup = shlex.split(unit_at(out / "cdmp-supervisor.service")["Service"]["ExecStart"])
    assert "--config" not in sup
    help_text = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", "deploy", "units",
                                "--help"], capture_output=True, text=True, timeout=60).stdout
    assert "--cell-file" in help_text and "/etc/cdmp/cell.toml" in help_text
