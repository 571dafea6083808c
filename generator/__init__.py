"""DMP core (pure numpy, no I/O): learning, open-loop rollout and the online runner.

Learn a primitive from a demonstration and run it online, coupled to the robot::

    import numpy as np
    from generator import Coupling, fit

    t = np.linspace(0.0, 2.0, 2001)                        # [s], 1 kHz
    y = np.column_stack([np.sin(t) ** 2, 1 - np.cos(t), t**3])  # (N, D): 3 DOFs, from rest
    prim = fit(t, y, n_kernels=50)                         # prim.rmse: per-DOF fit error
    runner = prim.runner(coupling=Coupling.autonomous(force_threshold=5.0))
    while not runner.done and runner.state.name not in ("STOPPED",):
        q_cmd, qd_cmd, _ = runner.step(0.001, measured=runner.y, force=0.0)

Modules, one concept each: :mod:`~generator.canonical` (phase and its coupling, 3.5/3.14/3.17),
:mod:`~generator.tracking` (the coupling's tracking error), :mod:`~generator.forcing` (kernels
in phase, 3.7/3.8), :mod:`~generator.transformation` (modified 3.9 and classic 3.1 systems,
forward Euler 4.8), :mod:`~generator.preprocess` (4.1-4.3, low-pass),
:mod:`~generator.demos` (demonstrations made ready, 4.1.2), :mod:`~generator.regression`
(3.10-3.13 and the joint ridge solve), :mod:`~generator.learning` (the fit),
:mod:`~generator.orientation` and :mod:`~generator.scalar_quat` (4.4/4.5, 4.1.2.3, quaternion
log/exp), :mod:`~generator.layout` (DOF groups), :mod:`~generator.primitive`,
:mod:`~generator.runner`, :mod:`~generator.serialize` (to_dict/from_dict);
:mod:`~cdmp.apps.bench_dmp` is the benchmark.

The generator process on top of it: :mod:`~generator.handguide` (the hand-guidance law),
:mod:`~generator.blend` (impedance blends), :mod:`~generator.validate` (request checks),
:mod:`~generator.machine` (the state machine), :mod:`~generator.core` (one loop pass: the
pure core) and :mod:`~generator.process` (the node on the bus).
"""

from .canonical import Coupling
from .layout import Group
from .learning import fit, fit_many
from .orientation import euler_to_quat, make_continuous, quat_exp, quat_log, quat_to_euler
from .primitive import Primitive, Rollout
from .runner import Runner, RunnerState

__all__ = [
    "fit",
    "fit_many",
    "Primitive",
    "Rollout",
    "Runner",
    "RunnerState",
    "Coupling",
    "Group",
    "euler_to_quat",
    "quat_to_euler",
    "make_continuous",
    "quat_log",
    "quat_exp",
]
