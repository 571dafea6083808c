"""The launcher's restart logic: the restart budget (pure) and :class:`Launcher` over real child
processes (small Python programs that crash, sleep or exit), without a bus. The full cell under
``cdmp launch`` is tests/scenarios/test_launch_restart.py."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from cdmp.apps.launch import Launcher, ProcessGroup, Spec, _cdmp, process_specs
from cdmp.apps.launcher import OnFailure, ProcState, RestartBudget, RestartPolicy
from cdmp.bus import Bus
from cdmp.errors import ConfigError
from cdmp.protocol import Severity

CRASH = Spec("crasher", (sys.executable, "-c", "import sys; sys.exit(3)"))
SLEEP = Spec("sleeper", (sys.executable, "-c", "import time; time.sleep(120)"))


def _poll_until(launcher: Launcher, predicate, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out; status {launcher.status()}"
        launcher.poll()
        time.sleep(0.005)


# ---------------------------------------------------------------------- the budget (pure)
def test_backoff_doubles_from_its_first_delay_up_to_its_cap_then_gives_up():
    budget = RestartBudget(RestartPolicy(backoff=0.2, backoff_max=1.0, max_restarts=5,
                                         window=60.0))
    delays = []
    for now in (0.0, 1.0, 2.0, 3.0, 4.0):
        delays.append(budget.delay(now))
        budget.restarted(now)
    assert delays == [0.2, 0.4, 0.8, 1.0, 1.0]
    assert budget.delay(5.0) is None  # a sixth death within the window: given up


def test_restarts_older_than_the_window_no_longer_count():
    budget = RestartBudget(RestartPolicy(backoff=0.2, max_restarts=2, window=10.0))
    budget.restarted(0.0)
    budget.restarted(1.0)
    assert budget.delay(5.0) is None
    assert budget.recent(10.5) == 1
    assert budget.delay(10.5) == pytest.approx(0.4)
    assert budget.delay(11.5) == pytest.approx(0.2)  # both aged out: the backoff starts over


def test_reading_the_budget_changes_nothing():
    """``recent`` is what a status request calls, from another thread: it only reads (the
    restarts that aged out for a later ``now`` still count for an earlier one)."""
    budget = RestartBudget(RestartPolicy(backoff=0.2, max_restarts=2, window=10.0))
    budget.restarted(0.0)
    budget.restarted(1.0)
    assert budget.recent(100.0) == 0
    assert budget.recent(5.0) == 2 and budget.delay(5.0) is None


@pytest.mark.parametrize(("field", "value"), [("backoff", -0.1), ("backoff_max", 0.1),
                                              ("window", float("nan")), ("max_restarts", -1),
                                              ("max_restarts", 2.5)])
def test_a_policy_out_of_range_names_the_setting(field, value):
    with pytest.raises(ConfigError, match=field):
        RestartPolicy(**{field: value})


def test_an_unknown_on_failure_policy_lists_the_known_ones():
    with pytest.raises(ConfigError, match="on-failure") as err:
        Launcher([SLEEP], on_failure="ignore", bus=False)
    assert err.value.allowed == ["restart", "stop"]


# ---------------------------------------------------------------------- real children
def test_a_process_that_keeps_dying_is_given_up_after_its_restarts_and_the_others_run_on():
    policy = RestartPolicy(backoff=0.05, backoff_max=0.2, max_restarts=3, window=60.0)
    with Launcher([SLEEP, CRASH], policy=policy, bus=False, stagger=0.0) as launcher:
        sleeper_pid = launcher.pids()["sleeper"]
        _poll_until(launcher, lambda: launcher.status()["processes"]["crasher"]["state"]
                    == ProcState.GAVE_UP.value)
        assert launcher.poll()  # the sleeper still runs: the launcher goes on
        view = launcher.status()["processes"]
        assert view["crasher"]["restarts"] == 3 and view["crasher"]["last_exit"] == 3
        assert view["sleeper"] == {**view["sleeper"], "pid": sleeper_pid, "restarts": 0,
                                   "state": "running"}
        kinds = [(e.kind, (e.data or {}).get("process")) for e in launcher.events]
        assert kinds == [("launched", None)] + [("process_exit", "crasher"),
                                                ("process_restart", "crasher")] * 3 + [
            ("process_gave_up", "crasher")]
        restarts = [e for e in launcher.events if e.kind == "process_restart"]
        assert [e.data["restarts"] for e in restarts] == [1, 2, 3]
        assert all(e.data["exit_code"] == 3 and e.source == "launcher" for e in restarts)
        gave_up = launcher.events[-1]
        assert gave_up.severity is Severity.ERROR and "giving up after 3 restarts" in (
            gave_up.message)
        # the backoff was waited: 0.05, 0.1, 0.2 s between a death and its restart
        exits = [e.stamp for e in launcher.events if e.kind == "process_exit"]
        waited = [r.stamp - x for x, r in zip(exits, restarts, strict=True)]
        assert all(w >= d - 0.01 for w, d in zip(waited, (0.05, 0.1, 0.2), strict=True)), waited
    assert launcher.exit_codes["sleeper"] == -15  # stopped by SIGTERM on the way out


def test_on_failure_stop_stops_everything_at_the_first_exit():
    launcher = Launcher([SLEEP, CRASH], on_failure=OnFailure.STOP, bus=False, stagger=0.0)
    launcher.start()
    try:
        _poll_until(launcher, lambda: launcher.failed is not None)
        assert not launcher.poll()
        assert launcher.failed == "crasher"
    finally:
        codes = launcher.stop()
    assert codes == {"sleeper": -15, "crasher": 3}
    assert [e.kind for e in launcher.events][-2:] == ["process_exit", "stopping"]
    assert "stopping the others" in launcher.events[-2].message


def test_a_dead_driver_is_left_down_loudly_when_asked():
    driver = Spec("driver", CRASH.argv)
    with Launcher([SLEEP, driver], restart_driver=False, bus=False, stagger=0.0) as launcher:
        _poll_until(launcher, lambda: launcher.status()["processes"]["driver"]["state"]
                    == ProcState.DOWN.value)
        time.sleep(0.3)
        launcher.poll()
        assert launcher.status()["processes"]["driver"]["restarts"] == 0
        ev = launcher.events[-1]
        assert ev.kind == "process_exit" and ev.severity is Severity.ERROR
        assert "left down" in ev.message and ev.data["action"] == "leave"


def test_a_restarted_driver_is_announced_as_an_error():
    driver = Spec("driver", CRASH.argv)
    supervisor = Spec("supervisor", SLEEP.argv)
    policy = RestartPolicy(backoff=0.05, max_restarts=1)
    with Launcher([driver, supervisor], policy=policy, bus=False, stagger=0.0) as launcher:
        _poll_until(launcher, lambda: launcher.status()["processes"]["driver"]["state"]
                    == ProcState.GAVE_UP.value)  # restarted once, then given up
    restart = next(e for e in launcher.events if e.kind == "process_restart")
    assert restart.severity is Severity.ERROR and "FAULT until ack" in restart.message


@pytest.mark.parametrize("supervisor", ["absent", "given up"])
def test_a_driver_restart_promises_no_fault_when_no_supervisor_runs(supervisor):
    """Under ``--no-supervisor``, or once the supervisor was given up, nothing holds FAULT:
    the driver's restart event must not say it does."""
    driver = Spec("driver", SLEEP.argv)
    specs = [driver] + ([Spec("supervisor", CRASH.argv)] if supervisor == "given up" else [])
    policy = RestartPolicy(backoff=0.01, max_restarts=1)
    with Launcher(specs, policy=policy, bus=False, stagger=0.0) as launcher:
        if supervisor == "given up":
            _poll_until(launcher, lambda: launcher.status()["processes"]["supervisor"][
                "state"] == ProcState.GAVE_UP.value)
        launcher.group.procs["driver"].kill()
        _poll_until(launcher, lambda: any(e.kind == "process_restart" and e.data["process"]
                                          == "driver" for e in launcher.events))
    restart = next(e for e in launcher.events if e.kind == "process_restart"
                   and e.data["process"] == "driver")
    assert restart.severity is Severity.ERROR
    assert "FAULT" not in restart.message.replace("no FAULT", "") and (
        "no supervisor runs" in restart.message), restart.message
    left = Launcher([driver], restart_driver=False, bus=False, stagger=0.0)
    with left:
        left.group.procs["driver"].kill()
        _poll_until(left, lambda: left.status()["processes"]["driver"]["state"] == "down")
    leave = next(e for e in left.events if e.kind == "process_exit")
    assert "no supervisor runs" in leave.message, leave.message


def test_status_from_another_thread_never_breaks_the_restarts():
    """``status()`` runs on the bus's serving thread while ``poll()`` restarts: a crasher
    restarted back to back, with a window so short that its restarts keep ageing out, and a
    thread asking for the status all the while. Neither side may raise, and the restarts
    go on."""
    policy = RestartPolicy(backoff=0.0, backoff_max=0.0, max_restarts=1000, window=0.02)
    errors: list[BaseException] = []
    done = threading.Event()
    views = 0

    def hammer() -> None:
        nonlocal views
        while not done.is_set():
            try:
                launcher.status()
                views += 1
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(e)
                return

    fast = Spec("crasher", ("/bin/false",))  # ~1 ms a start: hundreds of restarts a second
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # the threads interleave as finely as they can
    with Launcher([fast], policy=policy, bus=False, stagger=0.0) as launcher:
        reader = threading.Thread(target=hammer, daemon=True)
        reader.start()
        try:
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and not errors:
                assert launcher.poll(), launcher.status()
        finally:
            done.set()
            reader.join(5.0)
            sys.setswitchinterval(switch)
        restarts = launcher.status()["processes"]["crasher"]["restarts"]
    assert not errors, errors
    assert restarts >= 50 and views >= 100, (restarts, views)
    print(f"\n{restarts} restarts, {views} status reads from another thread, no error")


class _ZenohRefuses(Launcher):
    """A launcher whose declarations on its (real) session fail with Zenoh's own error, as a
    declare_queryable refused by Zenoh does (not a CdmpError)."""

    def _declare(self, bus: Bus):
        return bus.session.declare_queryable("no?such/key")  # '?' is forbidden: ZError


def test_a_zenoh_error_on_the_bus_costs_the_events_never_the_supervision(bus_port):
    out = io.StringIO()
    policy = RestartPolicy(backoff=0.01, max_restarts=2)
    with _ZenohRefuses([SLEEP, CRASH], policy=policy, stagger=0.0, out=out) as launcher:
        assert launcher._bus is None and launcher._events_pub is None
        _poll_until(launcher, lambda: launcher.status()["processes"]["crasher"]["state"]
                    == ProcState.GAVE_UP.value)
        assert launcher.poll() and launcher.status()["processes"]["sleeper"]["state"] == (
            "running")
    said = out.getvalue()
    assert "no bus session (ZError" in said and "cdmp status" in said, said
    assert [e.kind for e in launcher.events].count("process_restart") == 2


def test_the_events_publisher_drops_rather_than_blocks(bus_port):
    """The events go out from poll(): a stalled subscriber must not hold up a restart."""
    with Launcher([SLEEP], stagger=0.0) as launcher:
        assert launcher._events_pub is not None
        assert launcher._events_pub.congestion_control == zenoh.CongestionControl.DROP


@pytest.mark.parametrize("nice", [0, 7])
def test_a_command_that_cannot_start_counts_as_a_death(nice):
    missing = Spec("ghost", ("/nonexistent/cdmp-ghost",), nice)
    policy = RestartPolicy(backoff=0.01, max_restarts=2)
    with Launcher([SLEEP, missing], policy=policy, bus=False, stagger=0.0) as launcher:
        _poll_until(launcher, lambda: launcher.status()["processes"]["ghost"]["state"]
                    == ProcState.GAVE_UP.value)
        assert launcher.status()["processes"]["sleeper"]["state"] == "running"
        # refused as a program that cannot start, niced or not (not a child that exited)
        exits = [e for e in launcher.events if e.kind == "process_exit"]
        assert exits and all("failed to start" in e.message and e.data["pid"] == 0
                             for e in exits), [e.message for e in launcher.events]


def test_a_niced_process_runs_niced_from_its_first_start_and_after_every_restart(tmp_path):
    """The child itself reports its niceness (written before anything else it does); the
    launcher's pid is the child's own (``nice`` execs it), so signals and restarts reach it."""
    base = os.nice(0)
    out = tmp_path / "nice.txt"
    report = (sys.executable, "-c", "import os, sys; open(sys.argv[1], 'a').write("
              "f'{os.getpid()} {os.nice(0)}\\n'); sys.exit(3)", str(out))
    policy = RestartPolicy(backoff=0.05, backoff_max=0.05, max_restarts=2, window=60.0)
    with Launcher([SLEEP, Spec("niced", report, nice=7)], policy=policy, bus=False,
                  stagger=0.0) as launcher:
        sleeper = launcher.pids()["sleeper"]
        assert os.getpriority(os.PRIO_PROCESS, sleeper) == base  # nice 0: unchanged
        _poll_until(launcher, lambda: launcher.status()["processes"]["niced"]["state"]
                    == ProcState.GAVE_UP.value)
        exits = [e.data for e in launcher.events if e.kind == "process_exit"]
    lines = [tuple(map(int, line.split())) for line in out.read_text().splitlines()]
    assert [n for _, n in lines] == [min(base + 7, 19)] * 3, lines
    # the pids the launcher saw die are the ones that wrote (the last one: given up)
    assert len(exits) == len(lines) - 1, (lines, exits)
    assert [pid for pid, _ in lines][:len(exits)] == [e["pid"] for e in exits], (lines, exits)


def test_the_default_cell_runs_the_library_niced_and_the_loop_not():
    from cdmp.apps.launch import launcher_from_args

    specs = {s.name: s for s in launcher_from_args(_args()).group.specs}
    assert specs["library"].nice == 10
    assert {n: s.nice for n, s in specs.items() if n != "library"} == {
        "driver": 0, "generator": 0, "supervisor": 0}


def test_the_process_group_keeps_its_behaviour():
    group = ProcessGroup([SLEEP, CRASH])
    group.start(stagger=0.0)
    deadline = time.monotonic() + 10
    while group.exited() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert group.exited() == ("crasher", 3)
    assert group.stop(grace=5.0) == {"sleeper": -15, "crasher": 3}


def test_launch_lists_the_cell_and_documents_the_failure_options():
    from argparse import Namespace

    args = Namespace(ns="r2", zenoh_config=None, driver="sim", lockstep=True, viewer=False,
                     rate=500.0, no_supervisor=False, library="/tmp/lib")
    specs = process_specs(args)
    assert [s.name for s in specs] == ["driver", "generator", "library", "supervisor"]
    assert specs[0].argv == _cdmp("driver", "--ns", "r2", "sim", "--lockstep")
    out = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", "launch", "--help"],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    for option in ("--on-failure", "--max-restarts", "--restart-window", "--backoff",
                   "--no-driver-restart"):
        assert option in out


def _args(*argv: str):
    from cdmp.apps.launch import _parser

    return _parser().parse_args(list(argv))


def test_a_cell_file_gives_the_processes_the_namespace_and_the_restart_policy(tmp_path):
    from cdmp.apps.launch import launcher_from_args

    cell = tmp_path / "cell.toml"
    cell.write_text('namespace = "r7"\n[driver.sim]\nlockstep = true\n'
                    '[launcher.restart]\nbackoff = 0.3\nlimit = 2\non_failure = "stop"\n')
    launcher = launcher_from_args(_args("--config", str(cell), "--restart-window", "30"))
    argv = {s.name: s.argv for s in launcher.group.specs}
    assert list(argv) == ["driver", "generator", "library", "supervisor"]
    assert argv["driver"] == _cdmp("driver", "--ns", "r7", "sim", "--lockstep")
    # the supervisor reads its gains and thresholds from the same file
    assert argv["supervisor"] == _cdmp("supervisor", "--ns", "r7", "--config", str(cell))
    assert launcher.ns == "r7" and launcher.on_failure is OnFailure.STOP
    assert (launcher.policy.backoff, launcher.policy.max_restarts, launcher.policy.window) == (
        0.3, 2, 30.0)  # the command line overrides the file
    with pytest.raises(ConfigError, match="--lockstep"):
        launcher_from_args(_args("--config", str(cell), "--lockstep"))
    cell.write_text("[launcher.restart]\nlimit = -1\n")
    with pytest.raises(ConfigError, match="launcher.restart.limit"):
        launcher_from_args(_args("--config", str(cell)))


def test_without_a_cell_file_the_defaults_are_those_of_the_old_launch():
    from cdmp.apps.launch import launcher_from_args

    launcher = launcher_from_args(_args())
    assert [s.argv for s in launcher.group.specs][:2] == [
        _cdmp("driver", "--ns", "iiwa", "sim"),
        _cdmp("generator", "--ns", "iiwa", "--rate", "1000.0")]
    assert launcher.policy == RestartPolicy() and launcher.grace == 5.0
    assert launcher.on_failure is OnFailure.RESTART and launcher.restart_driver


def test_fri_options_map_onto_the_cell_files_fri_keys():
    from cdmp.apps.launch import launcher_from_args

    launcher = launcher_from_args(_args("--driver", "fri", "--transport", "pyfri", "--host",
                                        "192.170.10.2", "--port", "30203", "--send-period",
                                        "0.005", "--command-mode", "torque",
                                        "--command-timeout", "0.1"))
    assert launcher.group.specs[0].argv == _cdmp(
        "driver", "--ns", "iiwa", "--command-timeout", "0.1", "fri", "--host", "192.170.10.2",
        "--port", "30203", "--send-period", "0.005", "--transport", "pyfri",
        "--command-mode", "torque")
    with pytest.raises(ConfigError, match="--transport --port: FRI options.*--driver fri"):
        launcher_from_args(_args("--transport", "native", "--port", "30201"))
    with pytest.raises(ConfigError, match="driver.fri.send_period"):
        launcher_from_args(_args("--driver", "fri", "--send-period", "0.003"))
    with pytest.raises(ConfigError, match="driver.fri.port"):
        launcher_from_args(_args("--driver", "fri", "--port", "7447"))
    with pytest.raises(ConfigError, match="--transport"):
        launcher_from_args(_args("--config", "cell.toml", "--transport", "native"))
