"""The cell: every section together, the processes' command lines, reading a cell file."""

from __future__ import annotations

import json
import math
import shlex
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from cdmp.config.schema import KeyDoc, Section, build, dump, key, keys_of, section, show
from cdmp.config.sections import (
    BusConfig,
    DriverConfig,
    GainsConfig,
    GeneratorConfig,
    LauncherConfig,
    LibraryConfig,
    LimitsConfig,
    RetreatConfig,
    RouterConfig,
    SensingConfig,
    SupervisorConfig,
    ThresholdsConfig,
)
from cdmp.errors import ConfigError, ProtocolError
from cdmp.protocol import Keys

__all__ = ["CellConfig", "PROCESSES", "SUPERVISOR_KEYS", "cell_keys", "unread_keys", "parse_cell",
           "load_cell"]

PROCESSES = ("router", "driver", "generator", "library", "supervisor")
"""Every process a cell can run, in start order."""

SUPERVISOR_KEYS: dict[str, str] = {
    "gains.autonomous_stiffness": "autonomous_stiffness",
    "gains.guidance_stiffness": "guidance_stiffness",
    "gains.hand_stiffness": "hand_stiffness",
    "gains.damping_ratio": "damping_ratio",
    "gains.hand_damping": "hand_damping_ratio",
    "thresholds.collision_force": "force_threshold",
    "thresholds.guidance_force": "guidance_force_threshold",
    "thresholds.crossing_task": "crossing_task",
    "thresholds.crossing_joint": "crossing_joint",
    "retreat.time": "retreat_time",
}
"""Cell key -> the ``controller.policy.SupervisorPolicy`` field it sets: what the supervisor
reads from the cell file it is started with (``cdmp supervisor --config``)."""

_NO_FLAG = ("gains", "thresholds", "limits", "retreat")
"""The sections no process has a flag for: of their keys only :data:`SUPERVISOR_KEYS` are
read (the driver's guard limits and hold impedance, the task steps' defaults and the retreat
policy are the processes' built-in values). The sim driver reads ``sensing`` (its flags)."""


@dataclass(frozen=True)
class CellConfig(Section):
    """One robot cell. Construct with :func:`load_cell`; every section defaults."""

    PATH: ClassVar[str] = ""
    namespace: str = key("iiwa", "robot namespace: the first segments of every key expression")
    bus: BusConfig = section(BusConfig)
    driver: DriverConfig = section(DriverConfig)
    generator: GeneratorConfig = section(GeneratorConfig)
    library: LibraryConfig = section(LibraryConfig)
    supervisor: SupervisorConfig = section(SupervisorConfig)
    router: RouterConfig = section(RouterConfig)
    gains: GainsConfig = section(GainsConfig)
    thresholds: ThresholdsConfig = section(ThresholdsConfig)
    limits: LimitsConfig = section(LimitsConfig)
    sensing: SensingConfig = section(SensingConfig)
    retreat: RetreatConfig = section(RetreatConfig)
    launcher: LauncherConfig = section(LauncherConfig)

    def _check(self) -> None:
        try:
            Keys(self.namespace)
        except ProtocolError:
            raise ConfigError(f"namespace = {show(self.namespace)} is not a plain key "
                              "expression: use letters, digits, '_', '-' and '/'",
                              value=self.namespace) from None
        for name in ("autonomous_stiffness", "guidance_stiffness", "hand_stiffness",
                     "hold_stiffness"):
            for i, k in enumerate(getattr(self.gains, name)):
                if k > self.limits.stiffness_max:
                    raise ConfigError(f"gains.{name}[{i}] = {k:g} N m/rad above "
                                      f"limits.stiffness_max = {self.limits.stiffness_max:g}",
                                      value=k, allowed=f"<= {self.limits.stiffness_max:g}")
        lo, hi = self.limits.damping_min, self.limits.damping_max
        for name in ("damping_ratio", "hand_damping", "hold_damping"):
            for i, d in enumerate(getattr(self.gains, name)):
                if not lo <= d <= hi:
                    raise ConfigError(f"gains.{name}[{i}] = {d:g} outside [limits.damping_min, "
                                      f"limits.damping_max] = [{lo:g}, {hi:g}]", value=d,
                                      allowed=(lo, hi))

    # --------------------------------------------------------------------------------------
    def process_argv(self, program: tuple[str, ...] = ("cdmp",), *,
                     cell_file: str | Path | None = None) -> dict[str, tuple[str, ...]]:
        """The command line of each process of the cell, in start order (router if enabled,
        driver, generator, then library and supervisor if enabled).

        Args:
            program: what runs ``cdmp``: ``("cdmp",)``, or ``(sys.executable, "-m",
                "cdmp.apps.cli")`` for a child of this interpreter.
            cell_file: the file this cell was read from (or will be, where it is
                installed): the supervisor then gets ``--config`` with it and reads its
                gains, thresholds and retreat time (:data:`SUPERVISOR_KEYS`).

        Only a flag whose value is not the process's own default is written (the generator's
        ``--rate`` always is), so the default cell starts exactly what ``cdmp launch`` did.
        """
        out: dict[str, tuple[str, ...]] = {}
        if self.router.enabled:
            router = ["router", "--ns", self.namespace]
            out["router"] = (*program, *router, *_opt("--config", self.router.config))
        d = self.driver
        drv = ["driver", *self._common(d.zenoh_config)]
        if d.command_timeout != 0.02:
            drv += ["--command-timeout", str(d.command_timeout)]
        if d.rt_priority:
            drv += ["--rt-priority", str(d.rt_priority)]
        if d.kind == "sim":
            s = d.sim
            drv += ["sim", *(["--lockstep"] if s.lockstep else []),
                    *(["--viewer"] if s.viewer else []), *self._sensing_flags()]
            if s.cycle_ms != 1.0:
                drv += ["--cycle-ms", str(s.cycle_ms)]
            drv += _opt("--scene", s.scene)
            if s.q0:
                drv += ["--q0", json.dumps(list(s.q0))]
            if s.burndy:
                drv += ["--burndy", *(f"{v:.6f}" for v in s.burndy_pose)]
        else:
            f = d.fri
            drv += ["fri", *_opt("--host", f.host)]
            if f.port != 30200:
                drv += ["--port", str(f.port)]
            if f.send_period != 0.002:
                drv += ["--send-period", str(f.send_period)]
            if f.transport != "fake":
                drv += ["--transport", f.transport]
            if f.command_mode != "position":
                drv += ["--command-mode", f.command_mode]
        g = self.generator
        if self.paired:  # the generator in the driver's process (cdmp pair)
            out["driver"] = (*program, "pair", "--rate", str(g.rate), *drv[1:])
        else:
            out["driver"] = (*program, *drv)
            gen = ["generator", *self._common(g.zenoh_config), "--rate", str(g.rate)]
            if g.rt_priority:
                gen += ["--rt-priority", str(g.rt_priority)]
            out["generator"] = (*program, *gen)
        if self.library.enabled:
            lib = ["library", "serve", *self._common(self.library.zenoh_config),
                   *_opt("--root", self.library.root)]
            out["library"] = (*program, *lib)
        if self.supervisor.enabled:
            sup = ["supervisor", *self._common(self.supervisor.zenoh_config)]
            if self.supervisor.rate != 100.0:
                sup += ["--rate", str(self.supervisor.rate)]
            if cell_file is not None:
                sup += ["--config", str(cell_file)]
            out["supervisor"] = (*program, *sup)
        return out

    @property
    def paired(self) -> bool:
        """The generator runs in the driver's process (``driver.sim.pair``, a sim driver):
        :meth:`process_argv` has no ``generator`` and its ``driver`` runs ``cdmp pair``."""
        return self.driver.kind == "sim" and self.driver.sim.pair

    def roles(self) -> tuple[str, ...]:
        """The roles the cell's processes announce (liveliness tokens), in start order: the
        names of :meth:`process_argv`, with ``generator`` after a paired driver."""
        names = tuple(self.process_argv())
        if not self.paired:
            return names
        i = names.index("driver") + 1
        return (*names[:i], "generator", *names[i:])

    def niceness(self) -> dict[str, int]:
        """The CPU niceness of each process of :meth:`process_argv` above the launcher's own
        (``library.nice``; the others 0: the driver and the generator are the loop, the
        supervisor watches it with a 0.3 s bound, the router carries it)."""
        return {name: self.library.nice if name == "library" else 0
                for name in self.process_argv()}

    def _sensing_flags(self) -> list[str]:
        """The sim driver's sensor-model flags for the ``sensing`` keys off their defaults."""
        sn = self.sensing
        flags = ["--ideal-sensing"] if sn.ideal else []
        if sn.seed:
            flags += ["--sensing-seed", str(sn.seed)]
        model = sn.model_changes()
        return flags + (["--sensing", json.dumps(model)] if model else [])

    def _common(self, zenoh_config: str) -> list[str]:
        return ["--ns", self.namespace, *_opt("--zenoh-config",
                                              zenoh_config or self.bus.zenoh_config)]

    def environment(self) -> dict[str, str]:
        """Variables every process of the cell needs besides its argv (add them to
        ``os.environ``): ``CDMP_BUS_PORT`` when ``bus.port`` is set."""
        return {"CDMP_BUS_PORT": str(self.bus.port)} if self.bus.port else {}

    def unapplied_keys(self) -> tuple[str, ...]:
        """Dotted keys this cell sets away from their default that no process reads yet (see
        :func:`unread_keys`; with ``driver.kind = "fri"`` also the sim's ``sensing`` keys; in a
        paired cell the generator's ``rt_priority`` and ``zenoh_config``), in
        file order: ``cdmp deploy check`` warns of each."""
        default = CellConfig()
        unread = unread_keys() + (tuple(k.key for k in cell_keys() if k.key.startswith(
            "sensing.")) if self.driver.kind != "sim" else ())  # the sim's sensor model
        if self.paired:  # the pair runs on the driver's priority and profile
            unread += ("generator.rt_priority", "generator.zenoh_config")
        return tuple(k for k in unread if _get(self, k) != _get(default, k))

    def guard_limits(self) -> dict[str, float]:
        """``limits`` as keyword arguments of ``drivers.contract.GuardLimits`` (SI units: the
        joint margin in rad), for a driver that takes its guard from the cell."""
        lim = self.limits
        return {"margin": math.radians(lim.joint_margin), "stiffness_max": lim.stiffness_max,
                "damping_min": lim.damping_min, "damping_max": lim.damping_max,
                "step_slack": lim.step_slack, "resume_tolerance": lim.resume_tolerance,
                "max_age": lim.max_age}

    def supervisor_policy(self) -> dict[str, Any]:
        """The gains, thresholds and retreat time (:data:`SUPERVISOR_KEYS`) as keyword
        arguments of ``controller.policy.SupervisorPolicy``: what the supervisor takes from
        the cell file of its ``--config``."""
        return {field: _get(self, k) for k, field in SUPERVISOR_KEYS.items()}

    def to_toml(self, *, comments: bool = False) -> str:
        """This cell as a TOML cell file (every key; :func:`parse_cell` reads it back).

        Args:
            comments: above each section and key, its documentation: what it does, the unit,
                the allowed values and the default (how ``deploy/cell.toml`` is written).
        """
        lines: list[str] = []
        notes = {**{k: _READ_BY_SUPERVISOR for k in SUPERVISOR_KEYS},
                 **{k: _UNREAD for k in unread_keys()}}
        dump(self, "", lines, comments, notes)
        return "\n".join(lines).lstrip("\n") + "\n"

    def shell_commands(self, *, cell_file: str | Path | None = None) -> dict[str, str]:
        """:meth:`process_argv` as shell command lines."""
        return {name: shlex.join(argv)
                for name, argv in self.process_argv(cell_file=cell_file).items()}


_READ_BY_SUPERVISOR = "Read by the supervisor (from its --config cell file)."
_UNREAD = "Not read by any process yet: the built-in value applies."


def _opt(flag: str, value: str) -> list[str]:
    return [flag, value] if value else []


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def cell_keys() -> tuple[KeyDoc, ...]:
    """Every key of the cell file, in file order, with its default and documentation."""
    return keys_of(CellConfig)


def unread_keys() -> tuple[str, ...]:
    """The dotted keys no process reads yet, in file order: those of the sections no process
    has a flag for (gains, thresholds, limits, retreat) but the supervisor's
    (:data:`SUPERVISOR_KEYS`): the guard limits, the hold impedance, the task steps' goal
    and time-out and the retreat policy."""
    return tuple(k.key for k in cell_keys()
                 if k.key.split(".")[0] in _NO_FLAG and k.key not in SUPERVISOR_KEYS)


def parse_cell(text: str, *, source: str = "<cell>") -> CellConfig:
    """A cell from the text of a cell file.

    Raises:
        ConfigError: bad TOML, an unknown key, a wrong type or a value out of range (the
            message starts with the dotted key, or ``source`` for bad TOML).
    """
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}", value=source) from None
    return build(CellConfig, table, "")


def load_cell(path: str | Path | None = None) -> CellConfig:
    """The cell of a cell file; ``None``: every default.

    Raises:
        ConfigError: the file cannot be read, or see :func:`parse_cell`.
    """
    if path is None:
        return CellConfig()
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read cell file {str(path)!r}: {e}", value=str(path)) from None
    return parse_cell(text, source=str(path))

