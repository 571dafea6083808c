"""An in-process contact cell: the real MuJoCo iiwa and the real generator machine in lockstep.

No bus and no processes: each robot cycle the machine ticks on the newest DriverState (built
from the simulator's state, as the sim driver builds it), its setpoint is applied for one
physics step, and the simulator's contact log (:mod:`drivers.mujoco.contact_log`) records the
true force on the obstacle. Deterministic (no wall clock anywhere), about 1 s of CPU per 3 s of
robot time. Used by tests/generator/test_contact.py and ``scripts/measure/contact.py``; the
multi-process benchmark is ``cdmp bench contact``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cdmp.config import SensingConfig
from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
)
from cdmp.robot.kinematics import Kinematics
from controller.policy import SupervisorPolicy
from drivers.mujoco.sim import IiwaSim
from generator import fit, make_continuous
from generator.machine import GeneratorMachine

GROUPS = {"joints": 7, "position": 3, "quaternion": "quaternion"}
THRESHOLD = SupervisorPolicy().force_threshold  # the supervisor's contact threshold [N]


def reach(kin: Kinematics, q0: np.ndarray, dq: np.ndarray, duration: float):
    """A minimum-jerk joint reach ``q0 -> q0 + dq`` learned as a primitive (joints, TCP
    position and orientation), and the TCP path it was learned from [m]."""
    t = np.linspace(0.0, duration, int(duration * 500) + 1)
    u = t / duration
    q = q0 + np.outer(10 * u**3 - 15 * u**4 + 6 * u**5, dq)
    poses = [kin.fk(qi) for qi in q]
    pos = np.array([p for p, _ in poses])
    quat = make_continuous(np.array([o for _, o in poses]))
    return fit(t, np.hstack([q, pos, quat]), groups=GROUPS), pos


@dataclass
class Outcome:
    """What one run did. Forces are the simulator's true normal force on the obstacle."""

    contact_s: float  # robot time the force was above the threshold [s]
    peak_10ms: float  # largest 10 ms mean of the force [N]
    impulse: float  # integral of the force [N s]
    left: float  # mean force over the last 0.2 s [N]
    clearance: float  # obstacle to the nearest link at the end [m]
    end: str  # the generator's state at the end
    events: list = field(default_factory=list)
    tcp: np.ndarray | None = None  # measured TCP positions, one per cycle [m]
    q_des: np.ndarray | None = None  # commanded joint positions, one per cycle [rad]
    force: np.ndarray | None = None  # the force on the obstacle, one per cycle [N]
    counters: dict = field(default_factory=dict)
    bodies: dict = field(default_factory=dict)  # body name -> positions, one per cycle [m]


class ContactCell:
    """The simulator and a generator machine running one primitive, stepped together.

    Args:
        kin: the Pinocchio model.
        primitive: a primitive with the :data:`GROUPS` layout.
        space: ``"task"`` or ``"joint"``.
        options: the RUN's options (``retreat``, ``contact``...).
        sensing_seed: the seed of the sim's sensor model (:mod:`drivers.mujoco.sensing`, the
            cell's defaults), or ``None`` for the exact external torque and wrench.
    """

    def __init__(self, kin: Kinematics, primitive, *, space: str = "task",
                 options: dict | None = None, policy: SupervisorPolicy | None = None,
                 sensing_seed: int | None = None) -> None:
        self.sim = IiwaSim.load(sensing=None if sensing_seed is None else SensingConfig(
            seed=sensing_seed))
        self.kin = kin
        self.policy = policy or SupervisorPolicy()
        self.machine = GeneratorMachine(kinematics=kin)
        self.seq, self.time, self.q_cmd = 0, 0.0, self.sim.q.copy()
        self.machine.on_state(self._state(), 0.0)
        self.machine.tick(0.0, 0.0)
        self.machine.handle(GeneratorControl(op=GeneratorOp.LOAD, name="reach",
                                             primitive=primitive.to_dict()), 0.0)
        self.space, self.options = space, dict(options or {})

    def _state(self) -> DriverState:
        s = self.sim.state()
        return DriverState(seq=self.seq, stamp=1.8e9 + self.time, robot_time=self.time, q=s.q,
                           qd=s.qd, tau_measured=s.tau_measured, tau_ext=s.tau_ext,
                           wrench_tcp=s.wrench_tcp, tcp_pose=s.tcp_pose, q_cmd=self.q_cmd,
                           last_command_seq=self.seq, status=DriverStatus.COMMANDING,
                           clock=ClockMode.LOCKSTEP, driver="sim",
                           grasped=self.sim.grasped is not None)

    def start(self) -> None:
        p = self.policy
        self.machine.handle(GeneratorControl(
            op=GeneratorOp.RUN, name="reach", space=self.space, stiffness=p.stiffness(),
            damping_ratio=p.damping(), coupling=p.autonomous_coupling(self.space),
            options=self.options), self.time)

    def step(self) -> np.ndarray:
        """One robot cycle; returns the measured TCP position [m]."""
        tick = self.machine.tick(0.001, self.time)
        self.q_cmd = tick.q_des.copy()
        self.seq += 1
        self.sim.step(tick.q_des, tick.stiffness, tick.damping_ratio, tick.tau_ff)
        self.time += 0.001
        st = self._state()
        self.machine.on_state(st, self.time)
        return st.tcp_pose[:3]

    def run(self, seconds: float, *, obstacle: str | None = None, hook=None,
            bodies: tuple[str, ...] = ()) -> Outcome:
        """Start the primitive and step ``seconds`` of robot time; ``hook(cell, k)`` runs
        before each cycle ``k`` (to move an obstacle, push the arm...); the positions of
        ``bodies`` (MuJoCo body names) are kept in ``Outcome.bodies``."""
        t0 = self.time
        self.start()
        n = int(round(seconds * 1000))
        tcp, q_des = np.zeros((n, 3)), np.zeros((n, 7))
        ids = [self.sim.model.body(b).id for b in bodies]
        paths = {b: np.zeros((n, 3)) for b in bodies}
        for k in range(n):
            if hook is not None:
                hook(self, k)
            tcp[k] = self.step()
            q_des[k] = self.q_cmd
            for b, i in zip(bodies, ids, strict=True):
                paths[b][k] = self.sim.data.xpos[i]
        rows = self.sim.contact_log.since(t0)
        f = rows.total if obstacle is None else rows.forces[obstacle]
        f = np.asarray(f, dtype=float)[:n]
        ma = np.convolve(f, np.ones(10) / 10.0, mode="valid") if f.size >= 10 else f
        clearance = self.sim.clearance(obstacle)[0] if obstacle is not None else np.inf
        return Outcome(
            contact_s=float((f > THRESHOLD).sum()) * 1e-3,
            peak_10ms=float(ma.max()) if ma.size else 0.0, impulse=float(f.sum()) * 1e-3,
            left=float(f[-200:].mean()) if f.size else 0.0, clearance=float(clearance),
            end=self.machine.state.value, events=list(self.machine.events), tcp=tcp,
            q_des=q_des, force=f, counters=dict(self.machine.counters), bodies=paths)


def box_on_path(pos: np.ndarray, fraction: float, half: float) -> np.ndarray:
    """Centre [m] of a cube of half size ``half`` whose face the TCP path meets at
    ``fraction`` of its length."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    i = int(np.searchsorted(arc, fraction * arc[-1]))
    i = min(i, len(pos) - 2)
    tangent = pos[i + 1] - pos[i]
    return pos[i] + tangent / np.linalg.norm(tangent) * half
