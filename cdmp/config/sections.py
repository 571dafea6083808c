"""The sections of the cell file: one frozen dataclass per table, every key documented."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from cdmp.config.schema import Section, key, section
from cdmp.errors import ConfigError
from cdmp.protocol import RetreatPolicy
from cdmp.robot import iiwa14

__all__ = ["BusConfig", "DriverConfig", "SimConfig", "FriConfig", "GeneratorConfig",
           "LibraryConfig", "SupervisorConfig", "RouterConfig", "GainsConfig",
           "ThresholdsConfig", "LimitsConfig", "SensingConfig", "RetreatConfig",
           "LauncherConfig", "RestartConfig"]

PORT_MAX = 65535 - 8
"""Highest base port: the role ports sit above it (cdmp.bus.ROLE_PORT_OFFSET)."""
SEND_PERIODS = (0.001, 0.002, 0.005, 0.010)
"""FRI send periods the Sunrise controller offers [s] (drivers.fri.sunrise.SEND_PERIODS)."""
_K_MAX = iiwa14.STIFFNESS_MAX
_D_LO, _D_HI = iiwa14.DAMPING_RATIO_RANGE


@dataclass(frozen=True)
class BusConfig(Section):
    """How the processes reach each other."""

    PATH: ClassVar[str] = "bus"
    port: int = key(0, "base port of the local profile; each process listens on base + its "
                     "role offset. 0: CDMP_BUS_PORT of the environment, else 7447",
                     lo=1024, hi=PORT_MAX, zero=True)
    zenoh_config: str = key("", "Zenoh JSON5 profile for every process (router, client, "
                             "secure). \"\": CDMP_ZENOH_CONFIG, else the packaged local profile")


@dataclass(frozen=True)
class SimConfig(Section):
    """The MuJoCo iiwa (cdmp driver sim)."""

    PATH: ClassVar[str] = "driver.sim"
    lockstep: bool = key(False, "one driver cycle per received command (deterministic, fast)")
    pair: bool = key(False, "lockstep only: the generator runs inside the driver's process, one "
                     "thread turning both on one Zenoh session (cdmp pair): the same code and "
                     "messages without a loopback round trip per cycle, several times faster; "
                     "the two live and die together, under the driver's restart policy, and "
                     "generator.rt_priority and generator.zenoh_config are the driver's")
    viewer: bool = key(False, "open the MuJoCo passive viewer")
    cycle_ms: float = key(1.0, "driver cycle: one command and one state per this much physics "
                           "(whole 1 ms steps)", "ms", lo=1.0, hi=10.0)
    scene: str = key("", "scene MJCF file. \"\": the packaged scene.xml")
    q0: tuple[float, ...] = key((), "start joints A1..A7. []: the home pose", "rad",
                                 lengths=(0, iiwa14.N_JOINTS))
    burndy: bool = key(False, "the burndy-connector scene (thesis 5.8)")
    burndy_pose: tuple[float, ...] = key((), "the connector's position x, y, z [m] and "
                                          "optionally yaw [rad]. []: the nominal pose",
                                          "m, rad", lengths=(0, 3, 4))

    def _check(self) -> None:
        for i, (q, lo, hi) in enumerate(zip(self.q0, iiwa14.Q_MIN, iiwa14.Q_MAX, strict=False)):
            if not lo <= q <= hi:
                raise ConfigError(f"driver.sim.q0[{i}] = {q:g} rad outside [{lo:g}, {hi:g}]",
                                  value=q, allowed=(float(lo), float(hi)))
        if self.pair and not self.lockstep:
            raise ConfigError("driver.sim.pair = true needs driver.sim.lockstep = true (a "
                              "real-time driver and its generator keep their own threads)",
                              value=True, allowed="lockstep = true")
        if self.burndy_pose and not self.burndy:
            raise ConfigError("driver.sim.burndy_pose is set but driver.sim.burndy = false",
                              value=self.burndy_pose, allowed="burndy = true")


@dataclass(frozen=True)
class FriConfig(Section):
    """The Sunrise FRI driver (cdmp driver fri)."""

    PATH: ClassVar[str] = "driver.fri"
    transport: str = key("fake", "native: this repository's FRI client; pyfri: KUKA's client "
                          "SDK; fake: native, starting a fake controller on loopback",
                          choices=("fake", "native", "pyfri"))
    host: str = key("", "FRI controller host (the robot: e.g. 192.170.10.2). \"\": the "
                     "transport's default")
    port: int = key(30200, "FRI port", lo=30200, hi=30209)
    send_period: float = key(0.002, "FRI send period; must match the robot's", "s",
                              choices=SEND_PERIODS)
    command_mode: str = key("position", "FRI client command mode. position: the Sunrise "
                             "joint impedance holds the positions sent (each setpoint's "
                             "stiffness is ignored); torque: the driver computes each "
                             "setpoint's joint impedance law every FRI cycle (the Sunrise "
                             "overlay at joint impedance stiffness 0)",
                             choices=("position", "torque"))


@dataclass(frozen=True)
class DriverConfig(Section):
    """The process that owns the robot clock."""

    PATH: ClassVar[str] = "driver"
    kind: str = key("sim", "sim: the MuJoCo iiwa; fri: the Sunrise FRI driver",
                     choices=("sim", "fri"))
    command_timeout: float = key(0.02, "watchdog: hold after this long without a valid "
                                  "command", "s", lo=0.002, hi=1.0)
    rt_priority: int = key(0, "SCHED_FIFO priority. 0: normal scheduling", lo=0, hi=99)
    zenoh_config: str = key("", "this process's Zenoh profile. \"\": bus.zenoh_config")
    sim: SimConfig = section(SimConfig)
    fri: FriConfig = section(FriConfig)

    def _check(self) -> None:
        if self.kind == "fri":
            for name in ("lockstep", "viewer"):
                if getattr(self.sim, name):
                    raise ConfigError(f"driver.sim.{name} = true needs driver.kind = \"sim\"",
                                      value=True, allowed="sim")
        elif self.command_timeout <= 2e-3 * self.sim.cycle_ms:
            raise ConfigError(f"driver.command_timeout = {self.command_timeout:g} s must exceed "
                              f"two driver cycles (driver.sim.cycle_ms = "
                              f"{self.sim.cycle_ms:g} ms)", value=self.command_timeout,
                              allowed=f"> {2e-3 * self.sim.cycle_ms:g} s")


@dataclass(frozen=True)
class GeneratorConfig(Section):
    """The fixed-rate DMP setpoint loop."""

    PATH: ClassVar[str] = "generator"
    rate: float = key(1000.0, "tick rate (the DMP step in real time)", "Hz", lo=10, hi=5000)
    rt_priority: int = key(0, "SCHED_FIFO priority. 0: normal scheduling", lo=0, hi=99)
    zenoh_config: str = key("", "this process's Zenoh profile. \"\": bus.zenoh_config")


@dataclass(frozen=True)
class LibraryConfig(Section):
    """The library service (primitives, demonstrations, tasks on disk)."""

    PATH: ClassVar[str] = "library"
    enabled: bool = key(True, "start the library service")
    root: str = key("", "library folder. \"\": $CDMP_LIBRARY, else ~/.local/share/cdmp "
                     "(the systemd units set CDMP_LIBRARY=/var/lib/cdmp/library)")
    nice: int = key(10, "CPU niceness. The library is never in the control loop: it yields "
                    "the cores to the driver and the generator, its start after a restart "
                    "included", lo=0, hi=19)
    zenoh_config: str = key("", "this process's Zenoh profile. \"\": bus.zenoh_config")


@dataclass(frozen=True)
class SupervisorConfig(Section):
    """Modes, teaching, task sequencing, collisions, health."""

    PATH: ClassVar[str] = "supervisor"
    enabled: bool = key(True, "start the supervisor")
    rate: float = key(100.0, "loop rate", "Hz", lo=1, hi=1000)
    zenoh_config: str = key("", "this process's Zenoh profile. \"\": bus.zenoh_config")


@dataclass(frozen=True)
class RouterConfig(Section):
    """A Zenoh router for a cell on several hosts without zenohd."""

    PATH: ClassVar[str] = "router"
    enabled: bool = key(False, "start cdmp router first (several hosts, no zenohd)")
    config: str = key("", "router JSON5 config. \"\": the packaged router.json5; secure: the "
                       "router.json5 that cdmp certs --configs wrote")


def _gain(default: tuple[float, ...], doc: str, unit: str, lo: float, hi: float, *,
          lo_open: bool = True) -> Any:
    return key(default, doc, unit, lo=lo, hi=hi, lo_open=lo_open, lengths=(iiwa14.N_JOINTS,))


@dataclass(frozen=True)
class GainsConfig(Section):
    """Joint impedance per mode (A1..A7)."""

    PATH: ClassVar[str] = "gains"
    autonomous_stiffness: tuple[float, ...] = _gain(
        iiwa14.AUTONOMOUS_STIFFNESS, "joint stiffness of autonomous runs (thesis table 5.6)",
        "N m/rad", 0.0, _K_MAX)
    guidance_stiffness: tuple[float, ...] = _gain(
        iiwa14.GUIDANCE_STIFFNESS, "joint stiffness of robot guidance", "N m/rad", 0.0, _K_MAX)
    damping_ratio: tuple[float, ...] = _gain(
        iiwa14.DAMPING_RATIO, "damping ratio (Lehr) of autonomous runs and guidance", "-",
        _D_LO, _D_HI, lo_open=False)
    hand_stiffness: tuple[float, ...] = _gain(
        iiwa14.HAND_STIFFNESS, "joint stiffness of hand guidance, nearly free (thesis table "
        "5.2)", "N m/rad", 0.0, _K_MAX)
    hand_damping: tuple[float, ...] = _gain(
        iiwa14.DAMPING_RATIO, "damping ratio of hand guidance", "-", _D_LO, _D_HI, lo_open=False)
    hold_stiffness: tuple[float, ...] = _gain(
        iiwa14.HOLD_STIFFNESS, "the driver's impedance before the first command", "N m/rad",
        0.0, _K_MAX)
    hold_damping: tuple[float, ...] = _gain(
        iiwa14.DAMPING_RATIO, "the driver's damping ratio before the first command", "-",
        _D_LO, _D_HI, lo_open=False)


@dataclass(frozen=True)
class ThresholdsConfig(Section):
    """When the supervisor calls a contact a collision, a step complete."""

    PATH: ClassVar[str] = "thresholds"
    collision_force: float = key(5.0, "TCP force that gates the autonomous coupling "
                                  "(collision detection)", "N", lo=0, hi=200, lo_open=True)
    guidance_force: float = key(2.0, "TCP force that advances robot guidance", "N", lo=0,
                                 hi=100, lo_open=True)
    crossing_task: float = key(0.02, "task space: the tracking error at which the coupling's "
                                "rate crosses zero (a collision)", "m", lo=0, hi=0.5,
                                lo_open=True)
    crossing_joint: float = key(0.05, "joint space: the same crossing", "rad", lo=0, hi=1.0,
                                 lo_open=True)
    goal: float = key(0.01, "default per-DOF distance to the goal that completes a task step",
                       "rad or m", lo=0, hi=1.0, lo_open=True)
    step_timeout: float = key(60.0, "default time after which a task step fails", "s", lo=0,
                               hi=3600, lo_open=True)


@dataclass(frozen=True)
class LimitsConfig(Section):
    """What the driver's command guard accepts (besides the iiwa 14's figures)."""

    PATH: ClassVar[str] = "limits"
    joint_margin: float = key(1.0, "distance kept from the hard joint limits", "deg", lo=0,
                               hi=10)
    stiffness_max: float = key(_K_MAX, "largest joint stiffness accepted", "N m/rad", lo=0,
                                hi=_K_MAX, lo_open=True)
    damping_min: float = key(_D_LO, "smallest damping ratio accepted", "-", lo=_D_LO, hi=_D_HI)
    damping_max: float = key(_D_HI, "largest damping ratio accepted", "-", lo=_D_LO, hi=_D_HI)
    step_slack: float = key(1.5, "allowed step = slack x max joint speed x elapsed time", "-",
                             lo=1.0, hi=10.0)
    resume_tolerance: float = key(0.01, "leaving HOLD: largest |q_des - q_hold|", "rad", lo=0,
                                   hi=0.5, lo_open=True)
    max_age: float = key(0.25, "a command stamped longer ago than this is stale", "s", lo=0,
                          hi=5.0, lo_open=True)

    def _check(self) -> None:
        if self.damping_min > self.damping_max:
            raise ConfigError(f"limits.damping_min = {self.damping_min:g} above limits."
                              f"damping_max = {self.damping_max:g}", value=self.damping_min,
                              allowed=f"<= {self.damping_max:g}")


def _per_joint(default: tuple[float, ...], doc: str, hi: float) -> Any:
    return key(default, doc, "N m", lo=0.0, hi=hi, lengths=(iiwa14.N_JOINTS,))


@dataclass(frozen=True)
class SensingConfig(Section):
    """The simulated iiwa's joint torque sensing and external torque estimate (sim only: the
    FRI driver reports the robot's own). Figures and sources: drivers/mujoco/SENSING.md."""

    PATH: ClassVar[str] = "sensing"
    ideal: bool = key(False, "the exact external torque and TCP wrench, no sensor model "
                       "(cdmp driver sim --ideal-sensing)")
    seed: int = key(0, "seed of the drawn bias, mass errors, drift and noise (cdmp driver sim "
                     "--sensing-seed)", lo=0, hi=999_999)
    noise: tuple[float, ...] = _per_joint(
        (0.4, 0.4, 0.3, 0.3, 0.2, 0.1, 0.1), "white noise of each joint torque sensor "
        "(standard deviation per 1 ms sample, before the low-pass), A1..A7", 10.0)
    bias: tuple[float, ...] = _per_joint(
        (0.1, 0.1, 0.08, 0.08, 0.05, 0.03, 0.03), "standard deviation of each joint's constant "
        "offset, drawn once per seed (what is left after zeroing), A1..A7", 10.0)
    drift: tuple[float, ...] = _per_joint(
        (0.08, 0.08, 0.06, 0.06, 0.04, 0.02, 0.02), "stationary standard deviation of each "
        "joint's slow drift (Ornstein-Uhlenbeck), A1..A7", 10.0)
    drift_time: float = key(30.0, "correlation time of the drift", "s", lo=0.01, hi=1e5)
    mass_error: float = key(0.05, "standard deviation of the estimator's relative error of "
                             "each arm body's mass and inertia (its inertial and Coriolis "
                             "torques; gravity counts as calibrated)", "-", lo=0.0, hi=0.5)
    friction: tuple[float, ...] = _per_joint(
        (0.1, 0.1, 0.08, 0.08, 0.04, 0.02, 0.02), "unmodelled Coulomb friction the estimate "
        "shows while a joint moves, A1..A7", 20.0)
    friction_velocity: float = key(0.02, "joint speed at which the unmodelled friction "
                                    "reaches 76 % of its level (tanh)", "rad/s", lo=0.0,
                                    hi=10.0, lo_open=True)
    cutoff: float = key(10.0, "cut-off of the estimate's first-order low-pass", "Hz", lo=0.1,
                         hi=500.0)

    def model_changes(self) -> dict[str, Any]:
        """The model's keys (all but ``ideal`` and ``seed``) that differ from the defaults, as
        plain TOML values: what ``cdmp driver sim --sensing`` takes as a JSON table."""
        default = SensingConfig()
        return {name: list(v) if isinstance(v, tuple) else v
                for name, v in ((f, getattr(self, f)) for f in _SENSING_MODEL)
                if v != getattr(default, name)}


_SENSING_MODEL = ("noise", "bias", "drift", "drift_time", "mass_error", "friction",
                  "friction_velocity", "cutoff")


@dataclass(frozen=True)
class RetreatConfig(Section):
    """What the generator does after a collision."""

    PATH: ClassVar[str] = "retreat"
    policy: RetreatPolicy = key(RetreatPolicy.PHASE, "phase: the DMP runs backwards in phase "
                                 "(eq. 3.17); retrace: back out along the executed path")
    time: float = key(2.0, "how long a retreat lasts", "s", lo=0, hi=30, lo_open=True)


@dataclass(frozen=True)
class RestartConfig(Section):
    """What the launcher does when a process dies."""

    PATH: ClassVar[str] = "launcher.restart"
    on_failure: str = key("restart", "restart: restart a crashed generator, supervisor or "
                           "library (never silently a driver that was commanding); stop: stop "
                           "every process (scripts)", choices=("restart", "stop"))
    backoff: float = key(0.2, "wait before the first restart; doubled for each further one",
                          "s", lo=0, hi=10, lo_open=True)
    backoff_max: float = key(5.0, "longest wait before a restart", "s", lo=0, hi=60,
                              lo_open=True)
    limit: int = key(5, "at most this many restarts of one process within window, then it "
                      "stays down", lo=0, hi=100)
    window: float = key(60.0, "the window of limit", "s", lo=1, hi=3600)

    def _check(self) -> None:
        if self.backoff > self.backoff_max:
            raise ConfigError(f"launcher.restart.backoff = {self.backoff:g} s above launcher."
                              f"restart.backoff_max = {self.backoff_max:g} s",
                              value=self.backoff, allowed=f"<= {self.backoff_max:g}")


@dataclass(frozen=True)
class LauncherConfig(Section):
    """How cdmp launch (and the systemd units) start and stop the cell."""

    PATH: ClassVar[str] = "launcher"
    grace: float = key(10.0, "stop: SIGTERM, then SIGKILL after this long", "s", lo=0, hi=60,
                        lo_open=True)
    stagger: float = key(0.3, "pause between starting two processes", "s", lo=0, hi=5)
    restart: RestartConfig = section(RestartConfig)
