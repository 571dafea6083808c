"""The simulated iiwa 14: MuJoCo physics at 1 kHz under a KUKA-style joint impedance controller.

:class:`IiwaSim` is the in-process simulator core the MuJoCo driver wraps: no networking, no
threads, no clock. Each :meth:`IiwaSim.step` computes the drive torques the way the Sunrise joint
impedance controller does, advances physics by one 1 ms time step, and updates the state the
driver publishes (joint positions, velocities, measured and external torques, TCP wrench and
pose). The sim-only control surface (pushes, obstacles, gripper, reset, snapshots) is a set of
plain methods the driver's ``<ns>/sim/**`` queryables call.

The controller law (joint space, per joint i)::

    tau_i = K_i (q_des_i - q_i) - D_i qd_i + g_i(q) + tau_ff_i,  clipped to +-TAU_MAX_i
    D_i   = 2 zeta_i sqrt(K_i M_ii(q))

where ``M_ii`` is the diagonal of the joint-space inertia matrix including the reflected rotor
inertia (armature) and ``g(q)`` is the robot's own gravity torque (arm + gripper) as MuJoCo
computes it for the current state. Coriolis terms are not compensated (the iiwa's joint
impedance mode compensates gravity only).

Frames and units: world frame = the scene's (z up, robot base at the origin on the table top).
SI units, radians. Quaternions are ``w x y z`` with ``w >= 0``.

The simulator is not thread safe: call every method from the thread that steps it.
"""

from __future__ import annotations

import math
import os
import platform
import struct
import zlib
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np

from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14

__all__ = ["IiwaSim", "SimState", "Obstacle", "OBSTACLE_SHAPES"]

OBSTACLE_SHAPES: tuple[str, ...] = ("box", "cylinder")
_GEOM_TYPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}

_N = iiwa14.N_JOINTS
_WRENCH_DAMPING = 1e-6  # Tikhonov term of the Jacobian pseudo-inverse [m^2]
_GRIPPER_STROKE = 0.04  # per finger [m]


class SimState(NamedTuple):
    """One snapshot of the simulated robot (copies, safe to keep).

    Attributes:
        time: simulation time [s].
        q: joint positions [rad], shape (7,).
        qd: joint velocities [rad/s], shape (7,).
        tau_measured: joint torques applied by the drives [N*m], shape (7,).
        tau_ext: estimated external joint torques [N*m], shape (7,).
        wrench_tcp: estimated external wrench at the TCP, world-aligned, ``[fx fy fz tx ty tz]``
            [N, N*m], shape (6,).
        tcp_pose: TCP position [m] and orientation ``[x y z qw qx qy qz]`` in the world frame,
            shape (7,).
    """

    time: float
    q: np.ndarray
    qd: np.ndarray
    tau_measured: np.ndarray
    tau_ext: np.ndarray
    wrench_tcp: np.ndarray
    tcp_pose: np.ndarray


class Obstacle(NamedTuple):
    """A run-time obstacle.

    Attributes:
        name: the caller's name for it.
        shape: ``"box"`` or ``"cylinder"``.
        size: MuJoCo half-sizes [m]: box ``(hx, hy, hz)``, cylinder ``(radius, half_height)``.
        pos: centre in the world frame [m].
        quat: orientation in the world frame, ``w x y z``.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]


class _Slot(NamedTuple):
    shape: str
    mocap: int
    geom: int
    bvh: int  # the body's bounding-volume node, -1 if none
    park: tuple[float, float, float]


class _Push(NamedTuple):
    body: int
    site: int  # -1: at the body's centre of mass
    force: np.ndarray
    torque: np.ndarray
    t_end: float


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def _vector(value: Any, size: int, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SimError(f"{what} must be {size} numbers, got {value!r}", value=value) from exc
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise SimError(
            f"{what} must be {size} finite numbers, got {value!r}", value=value, allowed=size
        )
    return array


def _unit_quat(quat: Any, what: str = "quat") -> np.ndarray:
    if quat is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    q = _vector(quat, 4, what)
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise SimError(f"{what} must be a non-zero quaternion (w x y z), got {quat!r}", value=quat)
    return q / norm


class IiwaSim:
    """The iiwa 14 R820 in MuJoCo under joint impedance control.

    Construct from a compiled model with :meth:`load` (reads the packaged ``scene.xml`` or
    another scene that includes ``iiwa14.xml``). The constructor resets to the ``home``
    keyframe.

    Args:
        model: a compiled scene containing the arm joints ``joint1..joint7`` (first in the
            model), their motor actuators, the gripper actuators and the ``tcp`` site.

    Raises:
        DriverError: the model lacks something the simulator needs.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self._model = model
        self._data = mujoco.MjData(model)
        m, d = model, self._data
        self._check_model(m)

        self._tcp_id = m.site(iiwa14.TCP_SITE).id
        self._flange_id = m.site(iiwa14.FLANGE_SITE).id
        self._finger_act = np.array([m.actuator("finger_left").id, m.actuator("finger_right").id])
        self._finger_qpos = np.array(
            [m.jnt_qposadr[m.joint(f"finger_{s}_joint").id] for s in ("left", "right")]
        )
        # Diagonal of the joint-space inertia in MjData.M (CSR rows, diagonal last in each row).
        self._mdiag_index = np.array((m.M_rowadr + m.M_rownnz - 1)[:_N])
        self._gripper_body = m.body("gripper").id
        root = m.body_rootid[m.body(iiwa14.ARM_BODIES[1]).id]
        self._robot_geoms = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == root
                             and (m.geom_contype[g] or m.geom_conaffinity[g])]

        # Views into MjData (fixed memory for the life of the MjData).
        self._q = d.qpos[:_N]
        self._qd = d.qvel[:_N]
        self._ctrl = d.ctrl[:_N]
        self._g = d.qfrc_gravcomp[:_N]
        self._bias = d.qfrc_bias[:_N]
        self._passive = d.qfrc_passive[:_N]
        self._actuator = d.qfrc_actuator[:_N]

        # Preallocated work buffers.
        self._k = np.zeros(_N)
        self._zeta = np.zeros(_N)
        self._mdiag = np.zeros(_N)
        self._damping = np.zeros(_N)
        self._tmp = np.zeros(_N)
        self._tau_cmd = np.zeros(_N)
        self._tau_max = np.array(iiwa14.TAU_MAX)
        self._tau_min = -self._tau_max
        self._tau_measured = np.zeros(_N)
        self._tau_ext = np.zeros(_N)
        self._mqacc = np.zeros(m.nv)
        self._mqacc_arm = self._mqacc[:_N]
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._jac = np.zeros((6, _N))
        self._jjt = np.zeros((6, 6))
        self._wrench = np.zeros(6)
        self._pose = np.zeros(7)
        self._tcp_fresh = False

        self._keyframes = {
            name: i for i, name in enumerate(_names(m, mujoco.mjtObj.mjOBJ_KEY, m.nkey))
        }
        self._cameras = {n: i for i, n in enumerate(_names(m, mujoco.mjtObj.mjOBJ_CAMERA, m.ncam))}
        self._push_sites = {iiwa14.TCP_SITE: self._tcp_id, iiwa14.FLANGE_SITE: self._flange_id}
        self._push_bodies = self._pushable_bodies(m)
        self._slots = self._obstacle_slots(m)
        self._solref_default = m.geom_solref.copy()  # obstacles may be made softer per add
        self._free_slots = {shape: pool[::-1] for shape, pool in self._slots.items()}
        self._obstacles: dict[str, tuple[Obstacle, _Slot]] = {}
        self._welds = {
            name.removeprefix("grasp_"): i
            for i, name in enumerate(_names(m, mujoco.mjtObj.mjOBJ_EQUALITY, m.neq))
            if name.startswith("grasp_") and m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD
        }
        self._grasped: str | None = None
        self._pushes: list[_Push] = []
        self._renderers: dict[tuple[int, int], _Offscreen] = {}
        self.reset()

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> IiwaSim:
        """Compile a scene file and build the simulator on it.

        Args:
            path: the scene MJCF; default the packaged ``cdmp/robot/assets/scene.xml``.

        Raises:
            DriverError: the file does not exist or does not compile.
        """
        scene = Path(path) if path is not None else iiwa14.SCENE_XML
        if not scene.is_file():
            raise DriverError(f"no scene file at {str(scene)!r}", value=str(scene))
        try:
            model = mujoco.MjModel.from_xml_path(str(scene))
        except ValueError as exc:
            raise DriverError(f"cannot compile {str(scene)!r}: {exc}", value=str(scene)) from exc
        return cls(model)

    @staticmethod
    def _check_model(m: mujoco.MjModel) -> None:
        for i, name in enumerate(iiwa14.ARM_JOINTS):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0 or m.jnt_qposadr[jid] != i or m.jnt_dofadr[jid] != i:
                raise DriverError(f"model must start with the arm joint {name!r} at index {i}")
            aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if aid != i or m.actuator_trnid[aid, 0] != jid:
                raise DriverError(f"actuator {i} must be the motor {name!r} on joint {name!r}")
            limit = m.jnt_actfrcrange[jid]
            if not np.allclose(limit, [-iiwa14.TAU_MAX[i], iiwa14.TAU_MAX[i]]):
                raise DriverError(
                    f"{name} actuatorfrcrange {limit.tolist()} differs from the iiwa torque limit",
                    value=limit.tolist(),
                    allowed=float(iiwa14.TAU_MAX[i]),
                )
        for kind, names in (
            (mujoco.mjtObj.mjOBJ_SITE, (iiwa14.TCP_SITE, iiwa14.FLANGE_SITE)),
            (mujoco.mjtObj.mjOBJ_ACTUATOR, ("finger_left", "finger_right")),
            (mujoco.mjtObj.mjOBJ_JOINT, ("finger_left_joint", "finger_right_joint")),
            (mujoco.mjtObj.mjOBJ_BODY, ("gripper",)),
        ):
            for name in names:
                if mujoco.mj_name2id(m, kind, name) < 0:
                    raise DriverError(f"model has no {kind.name[6:].lower()} named {name!r}")

    @staticmethod
    def _pushable_bodies(m: mujoco.MjModel) -> dict[str, int]:
        """Robot bodies and free objects (bodies that move), by name."""
        bodies = {}
        for i in range(1, m.nbody):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)
            if name and m.body_mocapid[i] < 0 and m.body_weldid[i] != 0:
                bodies[name] = i
        return bodies

    @staticmethod
    def _obstacle_slots(m: mujoco.MjModel) -> dict[str, list[_Slot]]:
        """Obstacle slots by shape: mocap bodies ``obstacle_<shape>_<i>`` with one geom each."""
        slots: dict[str, list[_Slot]] = {}
        for shape in OBSTACLE_SHAPES:
            pool = slots[shape] = []
            while (
                bid := mujoco.mj_name2id(
                    m, mujoco.mjtObj.mjOBJ_BODY, f"obstacle_{shape}_{len(pool)}"
                )
            ) >= 0:
                name = f"obstacle_{shape}_{len(pool)}"
                gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
                if m.body_mocapid[bid] < 0 or gid < 0 or m.geom_bodyid[gid] != bid:
                    raise DriverError(
                        f"obstacle slot {name!r} must be a mocap body with a geom {name!r}"
                    )
                if m.body_geomnum[bid] != 1 or m.geom_type[gid] != _GEOM_TYPES[shape]:
                    raise DriverError(f"obstacle slot {name!r} must hold exactly one {shape} geom")
                bvh = int(m.body_bvhadr[bid]) if m.body_bvhnum[bid] == 1 else -1
                park = tuple(float(x) for x in m.body_pos[bid])
                pool.append(_Slot(shape, int(m.body_mocapid[bid]), gid, bvh, park))
        return slots

    # ------------------------------------------------------------------ read-only state

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (for a viewer; do not modify)."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (for a viewer; do not modify)."""
        return self._data

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self._data.time)

    @property
    def timestep(self) -> float:
        """Physics time step [s] (0.001)."""
        return float(self._model.opt.timestep)

    @property
    def q(self) -> np.ndarray:
        """Joint positions [rad], shape (7,) (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """Joint velocities [rad/s], shape (7,) (a copy)."""
        return self._qd.copy()

    @property
    def tau_measured(self) -> np.ndarray:
        """Joint torques the drives applied in the last step [N*m], shape (7,).

        What ideal joint torque sensors would read: the commanded torque after clipping,
        including the gravity compensation.
        """
        return self._tau_measured.copy()

    @property
    def tau_ext(self) -> np.ndarray:
        """Estimated external joint torques of the last step [N*m], shape (7,).

        ``tau_ext = tau_model - tau_measured`` with ``tau_model = M(q) qdd + c(q, qd) + g(q)
        + friction(qd)``, the torque the robot's own dynamics needed: the torque the environment
        (contacts, pushes, a grasped load, the joint-limit stops) exerted on the joints. Sign:
        a wrench ``W`` applied to the TCP gives ``tau_ext = J^T W``. No sensor noise is
        simulated.
        """
        return self._tau_ext.copy()

    @property
    def wrench_tcp(self) -> np.ndarray:
        """Estimated external wrench on the robot at the TCP [N, N*m], shape (6,).

        ``[fx fy fz tx ty tz]`` in the world-aligned frame at the TCP point (torque about the
        TCP), the force the environment applies to the robot. Computed as the iiwa does, as if
        all external torque came from the TCP: ``W = (J J^T + 1e-6 I)^-1 J tau_ext`` with ``J``
        the 6x7 TCP Jacobian (linear rows first).
        """
        self._update_tcp()
        return self._wrench.copy()

    @property
    def tcp_pose(self) -> np.ndarray:
        """TCP pose in the world frame ``[x y z qw qx qy qz]`` [m], shape (7,)."""
        self._update_tcp()
        return self._pose.copy()

    @property
    def flange_pose(self) -> np.ndarray:
        """Flange pose in the world frame ``[x y z qw qx qy qz]`` [m], shape (7,)."""
        return self._site_pose(self._flange_id)

    def state(self) -> SimState:
        """A snapshot of everything the driver publishes."""
        self._update_tcp()
        return SimState(
            time=float(self._data.time),
            q=self._q.copy(),
            qd=self._qd.copy(),
            tau_measured=self._tau_measured.copy(),
            tau_ext=self._tau_ext.copy(),
            wrench_tcp=self._wrench.copy(),
            tcp_pose=self._pose.copy(),
        )

    @property
    def keyframes(self) -> tuple[str, ...]:
        """Names of the model's keyframes."""
        return tuple(self._keyframes)

    @property
    def cameras(self) -> tuple[str, ...]:
        """Names of the model's cameras (for :meth:`render_png`)."""
        return tuple(self._cameras)

    @property
    def wrench_targets(self) -> tuple[str, ...]:
        """Valid targets of :meth:`apply_wrench`: the sites ``tcp``/``flange`` and moving bodies."""
        return (*self._push_sites, *self._push_bodies)

    # ------------------------------------------------------------------ control and physics

    def step(
        self,
        q_des: np.ndarray,
        stiffness: np.ndarray | float,
        damping_ratio: np.ndarray | float,
        tau_ff: np.ndarray | None = None,
    ) -> None:
        """Apply one cycle of joint impedance control and advance physics by one time step.

        ``tau = K (q_des - q) - D qd + g(q) + tau_ff`` with ``D_i = 2 zeta_i sqrt(K_i M_ii(q))``,
        clipped to the iiwa torque limits, held for one physics step (1 ms). The command is not
        range checked here beyond finiteness: the driver's command guard does that.

        Args:
            q_des: joint position setpoint [rad], shape (7,).
            stiffness: joint stiffness K [N*m/rad], shape (7,) or a scalar.
            damping_ratio: damping ratio zeta [-], shape (7,) or a scalar.
            tau_ff: optional feed-forward joint torque [N*m], shape (7,).

        Raises:
            DriverError: negative or NaN stiffness / damping ratio, or a non-finite torque
                (NaN/inf input); the simulation is then left untouched.
        """
        m, d = self._model, self._data
        k, tau, tmp, damping = self._k, self._tau_cmd, self._tmp, self._damping
        k[:] = stiffness
        self._zeta[:] = damping_ratio
        if not (k.min() >= 0.0 and self._zeta.min() >= 0.0):  # also refuses NaN
            raise DriverError(
                f"stiffness and damping ratio must be >= 0, got {k.tolist()}, "
                f"{self._zeta.tolist()}",
                value=(k.tolist(), self._zeta.tolist()),
                allowed=">= 0",
            )
        np.take(d.M, self._mdiag_index, out=self._mdiag)
        np.multiply(k, self._mdiag, out=tmp)
        np.sqrt(tmp, out=tmp)
        np.multiply(tmp, self._zeta, out=damping)
        damping *= 2.0
        np.subtract(q_des, self._q, out=tau)
        tau *= k
        np.multiply(damping, self._qd, out=tmp)
        tau -= tmp
        tau += self._g
        if tau_ff is not None:
            tau += tau_ff
        if not np.isfinite(tau).all():
            raise DriverError(
                "joint impedance command gives a non-finite torque (NaN/inf in q_des, "
                "stiffness or tau_ff)",
                value=tau.tolist(),
                allowed="finite q_des, stiffness, tau_ff",
            )
        np.clip(tau, self._tau_min, self._tau_max, out=tau)
        # MuJoCo adds g(q) to the actuator torque itself (actuatorgravcomp), then bounds the
        # total by actuatorfrcrange = the same torque limits.
        np.subtract(tau, self._g, out=self._ctrl)
        if self._pushes:
            self._apply_pushes()

        mujoco.mj_step2(m, d)
        # Derived quantities still belong to the state the step started from.
        self._tau_measured[:] = self._actuator
        mujoco.mj_mulM(m, d, self._mqacc, d.qacc)
        ext = self._tau_ext
        np.add(self._mqacc_arm, self._bias, out=ext)
        ext -= self._passive
        ext -= self._actuator
        mujoco.mj_step1(m, d)
        self._tcp_fresh = False

    def reset(
        self, q: np.ndarray | None = None, *, keyframe: str = "home", clear_obstacles: bool = False
    ) -> None:
        """Reset the simulation to a keyframe, optionally with other arm joint positions.

        Velocities, time, pushes and the grasp are cleared; the gripper takes the keyframe's
        command. Obstacles stay where they are unless ``clear_obstacles``.

        Args:
            q: arm joint positions [rad], shape (7,), within the joint limits; default the
                keyframe's.
            keyframe: name of the keyframe to start from.
            clear_obstacles: also remove every obstacle.

        Raises:
            SimError: unknown keyframe, or ``q`` malformed or outside the joint limits.
        """
        if keyframe not in self._keyframes:
            raise SimError(
                f"unknown keyframe {keyframe!r}", value=keyframe, allowed=sorted(self._keyframes)
            )
        q_start = None
        if q is not None:
            q_start = _vector(q, _N, "q")
            if np.any(q_start < iiwa14.Q_MIN) or np.any(q_start > iiwa14.Q_MAX):
                raise SimError(
                    f"q {q_start.tolist()} is outside the joint limits",
                    value=q_start.tolist(),
                    allowed=(iiwa14.Q_MIN.tolist(), iiwa14.Q_MAX.tolist()),
                )
        m, d = self._model, self._data
        mujoco.mj_resetDataKeyframe(m, d, self._keyframes[keyframe])
        if q_start is not None:
            self._q[:] = q_start
        d.ctrl[:_N] = 0.0
        self._pushes.clear()
        d.xfrc_applied[:] = 0.0
        for eq in self._welds.values():
            d.eq_active[eq] = 0
        self._grasped = None
        if clear_obstacles:
            for name in list(self._obstacles):
                self.remove_obstacle(name)
        for obstacle, slot in self._obstacles.values():
            d.mocap_pos[slot.mocap] = obstacle.pos
            d.mocap_quat[slot.mocap] = obstacle.quat
        mujoco.mj_forward(m, d)
        self._tau_measured[:] = self._actuator
        self._tau_ext[:] = 0.0
        self._tcp_fresh = False

    # ------------------------------------------------------------------ pushes

    def apply_wrench(self, body: str, wrench: np.ndarray, duration: float | None = None) -> None:
        """Push the robot (or a free object): a world-frame wrench held for a duration.

        The operator's hand or a pushing obstacle. The wrench acts at the site for ``"tcp"`` and
        ``"flange"``, at the body's centre of mass otherwise, and is held while the simulation
        time is less than ``now + duration``. Pushes add up.

        Args:
            body: ``"tcp"``, ``"flange"`` or a moving body (see :attr:`wrench_targets`).
            wrench: ``[fx fy fz tx ty tz]`` in the world frame [N, N*m].
            duration: how long [s] of simulation time; ``None`` until :meth:`clear_wrenches`.

        Raises:
            SimError: unknown target, malformed wrench, non-positive duration.
        """
        w = _vector(wrench, 6, "wrench")
        if duration is None:
            t_end = math.inf
        else:
            if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
                raise SimError(
                    f"duration must be a positive number of seconds, got {duration!r}",
                    value=duration,
                    allowed="> 0 or None",
                )
            t_end = float(self._data.time) + float(duration)
        if body in self._push_sites:
            site = self._push_sites[body]
            body_id = int(self._model.site_bodyid[site])
        elif body in self._push_bodies:
            site, body_id = -1, self._push_bodies[body]
        else:
            raise SimError(
                f"cannot push {body!r}: not a site or moving body",
                value=body,
                allowed=list(self.wrench_targets),
            )
        self._pushes.append(_Push(body_id, site, w[:3].copy(), w[3:].copy(), t_end))
        self._apply_pushes()

    def clear_wrenches(self) -> None:
        """Remove every push."""
        self._pushes.clear()
        self._data.xfrc_applied[:] = 0.0

    def _apply_pushes(self) -> None:
        d = self._data
        now = float(d.time)
        self._pushes = [p for p in self._pushes if p.t_end > now]
        d.xfrc_applied[:] = 0.0
        for p in self._pushes:
            row = d.xfrc_applied[p.body]
            row[:3] += p.force
            row[3:] += p.torque
            if p.site >= 0:  # xfrc_applied acts at the CoM: add the moment of the offset
                row[3:] += np.cross(d.site_xpos[p.site] - d.xipos[p.body], p.force)

    # ------------------------------------------------------------------ obstacles

    @property
    def obstacles(self) -> dict[str, Obstacle]:
        """The obstacles now in the scene, by name."""
        return {name: obstacle for name, (obstacle, _) in self._obstacles.items()}

    @property
    def obstacle_capacity(self) -> dict[str, int]:
        """How many obstacles of each shape the scene has slots for."""
        return {shape: len(pool) for shape, pool in self._slots.items()}

    def add_obstacle(
        self,
        name: str,
        *,
        shape: str = "box",
        size: Any,
        pos: Any,
        quat: Any = None,
        time_constant: float | None = None,
    ) -> Obstacle:
        """Place a static obstacle (it collides with the robot and free objects, not the table).

        Args:
            name: a new obstacle name.
            shape: ``"box"`` or ``"cylinder"`` (axis along its local z).
            size: MuJoCo half-sizes [m], each in (0, 2]: box ``(hx, hy, hz)``, cylinder
                ``(radius, half_height)``.
            pos: centre in the world frame [m].
            quat: orientation ``w x y z`` in the world frame (normalised); default identity.
            time_constant: contact time constant [s] (MuJoCo ``solref``, critically damped),
                in [0.002, 0.5]: how soft the obstacle is. Default the scene's (0.02 s: a
                hard object); ~0.1 s gives way like an operator's stopping hand (thesis 5.7).

        Returns:
            The obstacle as placed.

        Raises:
            SimError: duplicate name, unknown shape, bad size/pose, or no free slot.
        """
        if not isinstance(name, str) or not name:
            raise SimError(f"obstacle name must be a non-empty string, got {name!r}", value=name)
        if name in self._obstacles:
            raise SimError(f"obstacle {name!r} already exists", value=name, allowed="a new name")
        if shape not in OBSTACLE_SHAPES:
            raise SimError(
                f"unknown obstacle shape {shape!r}", value=shape, allowed=OBSTACLE_SHAPES
            )
        half = _vector(size, 3 if shape == "box" else 2, f"{shape} size")
        if np.any(half <= 0.0) or np.any(half > 2.0):
            raise SimError(
                f"{shape} half-sizes must be in (0, 2] m, got {half.tolist()}",
                value=half.tolist(),
                allowed="(0, 2]",
            )
        position = _vector(pos, 3, "pos")
        orientation = _unit_quat(quat)
        if time_constant is not None:
            try:
                tc = float(time_constant)
            except (TypeError, ValueError):
                tc = math.nan
            if not 0.002 <= tc <= 0.5:  # NaN fails too
                raise SimError(f"obstacle time_constant must be in [0.002, 0.5] s, got "
                               f"{time_constant!r}", value=time_constant, allowed=(0.002, 0.5))
        free = self._free_slots[shape]
        if not free:
            raise SimError(
                f"no free {shape} slot for {name!r}: all {len(self._slots[shape])} are in use",
                value=name,
                allowed=len(self._slots[shape]),
            )
        slot = free.pop()
        m, d = self._model, self._data
        gid = slot.geom
        if shape == "box":
            m.geom_size[gid] = half
            extent = half
        else:
            m.geom_size[gid] = (half[0], half[1], 0.0)
            extent = np.array([half[0], half[0], half[1]])
        # The broad and mid phase use these bounds; they were compiled for the placeholder size.
        m.geom_aabb[gid] = (0.0, 0.0, 0.0, *extent)
        m.geom_rbound[gid] = float(np.linalg.norm(extent))
        if slot.bvh >= 0:
            m.bvh_aabb[slot.bvh] = (0.0, 0.0, 0.0, *extent)
        m.geom_rgba[gid, 3] = 1.0
        m.geom_solref[gid] = (self._solref_default[gid] if time_constant is None
                              else (tc, 1.0))
        d.mocap_pos[slot.mocap] = position
        d.mocap_quat[slot.mocap] = orientation
        obstacle = Obstacle(
            name, shape, tuple(half.tolist()), tuple(position.tolist()), tuple(orientation.tolist())
        )
        self._obstacles[name] = (obstacle, slot)
        self._refresh()
        return obstacle

    def move_obstacle(self, name: str, pos: Any, quat: Any = None) -> Obstacle:
        """Move an obstacle (teleport: it is static, contacts resolve on the next step).

        Args:
            name: an existing obstacle.
            pos: new centre in the world frame [m].
            quat: new orientation ``w x y z``; default keep the current one.

        Raises:
            SimError: unknown obstacle or bad pose.
        """
        obstacle, slot = self._lookup_obstacle(name)
        position = _vector(pos, 3, "pos")
        orientation = np.array(obstacle.quat) if quat is None else _unit_quat(quat)
        self._data.mocap_pos[slot.mocap] = position
        self._data.mocap_quat[slot.mocap] = orientation
        moved = obstacle._replace(pos=tuple(position.tolist()), quat=tuple(orientation.tolist()))
        self._obstacles[name] = (moved, slot)
        self._refresh()
        return moved

    def remove_obstacle(self, name: str) -> None:
        """Remove an obstacle and free its slot.

        Raises:
            SimError: unknown obstacle.
        """
        _, slot = self._lookup_obstacle(name)
        self._model.geom_rgba[slot.geom, 3] = 0.0
        self._model.geom_solref[slot.geom] = self._solref_default[slot.geom]
        self._data.mocap_pos[slot.mocap] = slot.park
        self._data.mocap_quat[slot.mocap] = (1.0, 0.0, 0.0, 0.0)
        del self._obstacles[name]
        self._free_slots[slot.shape].append(slot)
        self._refresh()

    def clearance(self, name: str, distmax: float = 1.0) -> tuple[float, str]:
        """How far an obstacle is from the robot now: the smallest signed distance [m] between
        its geom and any collision geom of the arm and gripper (negative: they overlap), and
        that geom's name. Distances above ``distmax`` are reported as ``distmax``.

        Raises:
            SimError: unknown obstacle.
        """
        _, slot = self._lookup_obstacle(name)
        m, d = self._model, self._data
        best, which = float(distmax), ""
        for g in self._robot_geoms:
            dist = mujoco.mj_geomDistance(m, d, slot.geom, g, float(distmax), None)
            if dist < best:
                best, which = float(dist), m.geom(g).name or f"geom{g}"
        return best, which

    def _lookup_obstacle(self, name: str) -> tuple[Obstacle, _Slot]:
        try:
            return self._obstacles[name]
        except (KeyError, TypeError):
            raise SimError(
                f"unknown obstacle {name!r}", value=name, allowed=sorted(self._obstacles)
            ) from None

    def _refresh(self) -> None:
        """Recompute derived quantities after a scene change (keeps the dynamic state)."""
        mujoco.mj_forward(self._model, self._data)
        self._tcp_fresh = False

    # ------------------------------------------------------------------ gripper

    @property
    def gripper_opening(self) -> float:
        """Distance between the finger pads [m] (0 closed, 0.08 fully open)."""
        return float(self._data.qpos[self._finger_qpos].sum())

    @property
    def grasped(self) -> str | None:
        """The body held by the weld-style grasp, if any."""
        return self._grasped

    @property
    def graspable(self) -> tuple[str, ...]:
        """Bodies :meth:`grasp` can hold (those with a ``grasp_<body>`` weld in the scene)."""
        return tuple(self._welds)

    def set_gripper(self, command: str | float) -> None:
        """Command the finger servos (each finger pushes with at most 40 N).

        Args:
            command: ``"open"``, ``"close"``, or a pad distance [m] in [0, 0.08].

        Raises:
            SimError: any other command.
        """
        if command == "open":
            width = 2 * _GRIPPER_STROKE
        elif command == "close":
            width = 0.0
        elif (
            isinstance(command, int | float)
            and not isinstance(command, bool)
            and 0.0 <= command <= 2 * _GRIPPER_STROKE
        ):
            width = float(command)
        else:
            raise SimError(
                f"unknown gripper command {command!r}",
                value=command,
                allowed=("open", "close", f"a width in [0, {2 * _GRIPPER_STROKE}] m"),
            )
        self._data.ctrl[self._finger_act] = width / 2

    def grasp(self, body: str = "block", *, max_distance: float = 0.05) -> None:
        """Close the fingers and weld a body to the gripper where it is now.

        A weld-style grasp: the body then follows the gripper rigidly (its weight shows up in
        ``tau_ext``) until :meth:`release`.

        Args:
            body: a graspable body (see :attr:`graspable`).
            max_distance: how far [m] the body's origin may be from the TCP.

        Raises:
            SimError: unknown body, or the body is too far from the TCP.
        """
        if body not in self._welds:
            raise SimError(f"cannot grasp {body!r}", value=body, allowed=list(self._welds))
        m, d = self._model, self._data
        eq = self._welds[body]
        body1, body2 = int(m.eq_obj1id[eq]), int(m.eq_obj2id[eq])
        distance = float(np.linalg.norm(d.xpos[body2] - d.site_xpos[self._tcp_id]))
        if distance > max_distance:
            raise SimError(
                f"{body!r} is {distance:.3f} m from the TCP, farther than {max_distance} m",
                value=distance,
                allowed=max_distance,
            )
        # Weld data: anchor (in body2), relative position (in body1), relative quat, torquescale.
        rel_pos = d.xmat[body1].reshape(3, 3).T @ (d.xpos[body2] - d.xpos[body1])
        q1_inv = np.zeros(4)
        mujoco.mju_negQuat(q1_inv, d.xquat[body1])
        rel_quat = np.zeros(4)
        mujoco.mju_mulQuat(rel_quat, q1_inv, d.xquat[body2])
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = rel_pos
        m.eq_data[eq, 6:10] = rel_quat
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1
        self._grasped = body
        self.set_gripper("close")
        self._refresh()

    def release(self, *, open_gripper: bool = True) -> None:
        """Drop whatever is grasped (deactivate the weld) and, by default, open the fingers."""
        for eq in self._welds.values():
            self._data.eq_active[eq] = 0
        self._grasped = None
        if open_gripper:
            self.set_gripper("open")
        self._refresh()

    # ------------------------------------------------------------------ pictures

    def render_png(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        camera: str = "front",
        width: int = 640,
        height: int = 480,
    ) -> bytes:
        """Render the current scene offscreen to a PNG.

        Uses the OpenGL backend named by ``MUJOCO_GL`` (``egl``, ``osmesa``, ``glfw``); without
        it, EGL on a Linux machine without a display, GLFW otherwise.

        Args:
            path: where to write the PNG; ``None`` to only return it.
            camera: a camera name (see :attr:`cameras`).
            width: image width [px], at most the model's offscreen width.
            height: image height [px], at most the model's offscreen height.

        Returns:
            The PNG file's bytes.

        Raises:
            SimError: unknown camera, bad size, or no usable OpenGL backend.
        """
        if camera not in self._cameras:
            raise SimError(f"unknown camera {camera!r}", value=camera, allowed=list(self._cameras))
        vis = self._model.vis.global_
        for what, value, most in (
            ("width", width, vis.offwidth),
            ("height", height, vis.offheight),
        ):
            if not isinstance(value, int) or not 16 <= value <= most:
                raise SimError(
                    f"image {what} must be an integer in [16, {most}], got {value!r}",
                    value=value,
                    allowed=(16, most),
                )
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = _Offscreen(self._model, width, height)
        png = _encode_png(self._renderers[key].render(self._data, self._cameras[camera]))
        if path is not None:
            Path(path).write_bytes(png)
        return png

    def close(self) -> None:
        """Free the offscreen renderers (the simulation itself needs no closing)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def __enter__(self) -> IiwaSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers

    def _update_tcp(self) -> None:
        if self._tcp_fresh:
            return
        m, d = self._model, self._data
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._tcp_id)
        jac = self._jac
        jac[:3] = self._jacp[:, :_N]
        jac[3:] = self._jacr[:, :_N]
        np.matmul(jac, jac.T, out=self._jjt)
        self._jjt.flat[::7] += _WRENCH_DAMPING
        self._wrench[:] = np.linalg.solve(self._jjt, jac @ self._tau_ext)
        self._pose[:3] = d.site_xpos[self._tcp_id]
        mujoco.mju_mat2Quat(self._pose[3:], d.site_xmat[self._tcp_id])
        if self._pose[3] < 0.0:
            self._pose[3:] *= -1.0
        self._tcp_fresh = True

    def _site_pose(self, site: int) -> np.ndarray:
        pose = np.zeros(7)
        pose[:3] = self._data.site_xpos[site]
        mujoco.mju_mat2Quat(pose[3:], self._data.site_xmat[site])
        if pose[3] < 0.0:
            pose[3:] *= -1.0
        return pose


# ---------------------------------------------------------------------- offscreen rendering


def _gl_context(width: int, height: int) -> Any:
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    headless = platform.system() == "Linux" and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if backend in ("", "glfw", "1", "true", "on", "enable", "enabled"):
        candidates = ["egl", "osmesa"] if headless else ["glfw"]
    else:
        candidates = [backend]
    errors = []
    for name in candidates:
        try:
            if name == "egl":
                from mujoco.egl import GLContext
            elif name == "osmesa":
                from mujoco.osmesa import GLContext
            elif name == "glfw":
                from mujoco.glfw import GLContext
            else:
                raise ImportError(f"unsupported MUJOCO_GL backend {name!r}")
            return GLContext(width, height)
        except Exception as exc:  # noqa: BLE001 - any backend failure means "try the next"
            errors.append(f"{name}: {exc}")
    raise SimError(
        "no usable OpenGL backend for offscreen rendering (" + "; ".join(errors) + ")",
        value=backend or None,
        allowed=("egl", "osmesa", "glfw"),
    )


class _Offscreen:
    """One offscreen framebuffer of a fixed size with its own GL context."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self._model = model
        self._context = _gl_context(width, height)
        self._context.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.zeros((height, width, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData, camera_id: int) -> np.ndarray:
        self._context.make_current()
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self._model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._viewport, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, None, self._viewport, self._mjr)
        return np.flipud(self._rgb)

    def close(self) -> None:
        self._context.make_current()
        self._mjr.free()
        self._context.free()


def _encode_png(rgb: np.ndarray) -> bytes:
    """8-bit RGB image (rows top to bottom) -> PNG bytes (no filter, zlib level 6)."""
    height, width, _ = rgb.shape
    raw = np.zeros((height, 1 + 3 * width), dtype=np.uint8)
    raw[:, 1:] = rgb.reshape(height, 3 * width)

    def chunk(tag: bytes, payload: bytes) -> bytes:
        crc = zlib.crc32(tag + payload) & 0xFFFFFFFF
        return struct.pack(">I", len(payload)) + tag + payload + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
        + chunk(b"IEND", b"")
    )
