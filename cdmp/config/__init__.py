"""The cell file: one typed definition of a robot cell, read from TOML into frozen dataclasses.

A cell is a namespace, a bus, the processes (driver, generator, library, supervisor and the
optional router) with their options, the gains, thresholds and limits they run with, the
sensing model, the retreat policy and the launcher's restart policy. Every key has a default,
a unit and a range (listed by :func:`cell_keys`); the documented default file is
``deploy/cell.toml`` (``cdmp deploy cell`` writes it). Example::

    cell = load_cell("deploy/cell.toml")      # or load_cell(None): every default
    for name, argv in cell.process_argv().items():   # start order, driver first
        subprocess.Popen(argv, env={**os.environ, **cell.environment()})

A bad file (bad TOML, an unknown key, a wrong type, a value out of range) raises
:class:`~cdmp.errors.ConfigError` whose message starts with the dotted key and says what was
allowed: ``generator.rate = 0.5 Hz outside [10, 5000]``.

What reaches the processes: :meth:`CellConfig.process_argv` passes every option a process has a
flag for (``cdmp driver --command-timeout``, ``cdmp generator --rate``...). The gains,
thresholds, limits and retreat policy are the processes' built-in values today (the defaults
here equal them, which tests/cdmp/test_config.py checks); no process reads them from the cell
yet, and :meth:`CellConfig.unapplied_keys` names those a file changed.
:meth:`CellConfig.guard_limits` and :meth:`CellConfig.supervisor_policy` are them as the keyword
arguments of ``drivers.contract.GuardLimits`` and ``controller.policy.SupervisorPolicy``, for
the processes to adopt.
"""

from cdmp.config.cell import PROCESSES, CellConfig, cell_keys, load_cell, parse_cell
from cdmp.config.schema import KeyDoc, override
from cdmp.config.sections import (
    BusConfig,
    DriverConfig,
    FriConfig,
    GainsConfig,
    GeneratorConfig,
    LauncherConfig,
    LibraryConfig,
    LimitsConfig,
    RestartConfig,
    RetreatConfig,
    RouterConfig,
    SensingConfig,
    SimConfig,
    SupervisorConfig,
    ThresholdsConfig,
)

__all__ = [
    "CellConfig",
    "BusConfig",
    "DriverConfig",
    "SimConfig",
    "FriConfig",
    "GeneratorConfig",
    "LibraryConfig",
    "SupervisorConfig",
    "RouterConfig",
    "GainsConfig",
    "ThresholdsConfig",
    "LimitsConfig",
    "SensingConfig",
    "RetreatConfig",
    "LauncherConfig",
    "RestartConfig",
    "KeyDoc",
    "PROCESSES",
    "cell_keys",
    "load_cell",
    "parse_cell",
    "override",
]
