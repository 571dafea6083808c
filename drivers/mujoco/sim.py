"""The simulated iiwa 14: MuJoCo physics at 1 kHz under a KUKA-style joint impedance controller.

:class:`IiwaSim` is the in-process simulator core the MuJoCo driver wraps: no networking, no
threads, no clock. Each :meth:`IiwaSim.step` computes the drive torques the way the Sunrise joint
impedance controller does, advances physics by one 1 ms time step, and updates the state the
driver publishes (joint positions, velocities, measured and external torques, TCP wrench and
pose). The external torque and wrench pass the iiwa-like sensor model of :mod:`.sensing`
(noise, bias, drift, model error, friction, low-pass) unless the sim is built ideal; the exact
values stay available (:attr:`IiwaSim.tau_ext_true`). The sim-only control surface is a set
of plain methods the driver's ``<ns>/sim/**`` queryables call; each delegates to the part that
owns it: pushes (:mod:`.pushes`), obstacles (:mod:`.obstacles`), the gripper and its weld
(:mod:`.gripper`) and offscreen snapshots (:mod:`.render`). This module keeps the impedance
physics and the state.

The controller law (joint space, per joint i)::

    tau_i = K_i (q_des_i - q_i) - D_i qd_i + g_i(q) + tau_ff_i,  clipped to +-TAU_MAX_i
    D_i   = 2 zeta_i sqrt(K_i M_ii(q))

where ``M_ii`` is the diagonal of the joint-space inertia matrix including the reflected rotor
inertia (armature) and ``g(q)`` is the robot's own gravity torque (arm + gripper) as MuJoCo
computes it for the current state. Coriolis terms are not compensated (the iiwa's joint
impedance mode compensates gravity only). Everything but ``g`` is
:class:`drivers.impedance.JointImpedanceLaw`, the very code the FRI driver runs in TORQUE
mode (where the robot adds the gravity compensation), so a setpoint means the same on both.

Frames and units: world frame = the scene's (z up, robot base at the origin on the table top).
SI units, radians. Quaternions are ``w x y z`` with ``w >= 0``.

The simulator is not thread safe: call every method from the thread that steps it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np

from cdmp.config import SensingConfig
from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14
from drivers.impedance import JointImpedanceLaw

from .contact_log import ContactLog
from .gripper import Gripper
from .inputs import as_vector, check_arm_model, object_names
from .obstacles import OBSTACLE_SHAPES, Obstacle, ObstacleSlots
from .pushes import Push, Pushes
from .render import Snapshots
from .sensing import TorqueSensing

__all__ = ["IiwaSim", "SimState", "Obstacle", "OBSTACLE_SHAPES", "Push"]

_N = iiwa14.N_JOINTS
_WRENCH_DAMPING = 1e-6  # Tikhonov term of the Jacobian pseudo-inverse [m^2]
_CHOL_MINDIAG = 1e-15  # MuJoCo's mjMINVAL: no pivot of J J^T + 1e-6 I comes near it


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


class IiwaSim:
    """The iiwa 14 R820 in MuJoCo under joint impedance control.

    Construct from a compiled model with :meth:`load` (reads the packaged ``scene.xml`` or
    another scene that includes ``iiwa14.xml``). The constructor resets to the ``home``
    keyframe.

    Args:
        model: a compiled scene containing the arm joints ``joint1..joint7`` (first in the
            model), their motor actuators, the gripper actuators and the ``tcp`` site.
        sensing: the sensor model of ``tau_ext`` and ``wrench_tcp`` (:mod:`.sensing`);
            ``None`` or ``ideal = true``: the exact values (the cell's driver default is
            the noisy model: ``SensingConfig()``).

    Raises:
        DriverError: the model lacks something the simulator needs.
    """

    def __init__(self, model: mujoco.MjModel, *, sensing: SensingConfig | None = None) -> None:
        self._model = model
        self._data = mujoco.MjData(model)
        m, d = model, self._data
        check_arm_model(m)

        self._tcp_id = m.site(iiwa14.TCP_SITE).id
        self._tcp_xpos = self._data.site_xpos[self._tcp_id]  # a view: where the TCP is now
        self._flange_id = m.site(iiwa14.FLANGE_SITE).id
        # Diagonal of the joint-space inertia in MjData.M (CSR rows, diagonal last in each row).
        self._mdiag_index = np.array((m.M_rowadr + m.M_rownnz - 1)[:_N])

        # Views into MjData (fixed memory for the life of the MjData).
        self._q = d.qpos[:_N]
        self._qd = d.qvel[:_N]
        self._ctrl = d.ctrl[:_N]
        self._g = d.qfrc_gravcomp[:_N]
        self._bias = d.qfrc_bias[:_N]
        self._passive = d.qfrc_passive[:_N]
        self._actuator = d.qfrc_actuator[:_N]
        self._mass = d.M  # the joint-space inertia (CSR): a view taken once (a fresh one per
        # step made the diagonal's gather 4 us instead of 1.3)

        # Preallocated work buffers.
        self._law = JointImpedanceLaw(np.array(iiwa14.TAU_MAX))
        self._mdiag = np.zeros(_N)
        self._tau_measured = np.zeros(_N)
        self._tau_ext_true = np.zeros(_N)
        self._sensing = None if sensing is None or sensing.ideal else TorqueSensing(
            sensing, m, d)
        # ideal: the published estimate is the exact value itself (one array, no copy)
        self._tau_ext = self._tau_ext_true if self._sensing is None else np.zeros(_N)
        self._wrench_true = np.zeros(6)
        self._mqacc = np.zeros(m.nv)
        self._mqacc_arm = self._mqacc[:_N]
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._jac = np.zeros((6, _N))
        self._jjt = np.zeros((6, 6))  # J J^T + damping, then its Cholesky factor in place
        self._damping6 = _WRENCH_DAMPING * np.eye(6)
        self._jtau = np.zeros(6)
        self._wrench = np.zeros(6)
        self._pose = np.zeros(7)
        self._tcp_fresh = False

        self._keyframes = {
            name: i for i, name in enumerate(object_names(m, mujoco.mjtObj.mjOBJ_KEY, m.nkey))
        }
        self._pushes = Pushes(m, d)
        self._obstacles = ObstacleSlots(m, d, self._refresh)
        self.contact_log = ContactLog(m, d, self._obstacles)
        """The true robot-vs-obstacle normal force of every physics step (the benchmark's)."""
        self._gripper = Gripper(m, d, self._refresh)
        self._snapshots = Snapshots(m)
        self.reset()

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None, *,
             sensing: SensingConfig | None = None) -> IiwaSim:
        """Compile a scene file and build the simulator on it.

        Args:
            path: the scene MJCF; default the packaged ``cdmp/robot/assets/scene.xml``.
            sensing: the sensor model (see :class:`IiwaSim`); ``None``: exact values.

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
        return cls(model, sensing=sensing)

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
        a wrench ``W`` applied to the TCP gives ``tau_ext = J^T W``. With a sensor model
        (:attr:`sensing`), this exact value passes it: noise, bias, drift, model error,
        friction and the low-pass; :attr:`tau_ext_true` keeps the exact value.
        """
        return self._tau_ext.copy()

    @property
    def tau_ext_true(self) -> np.ndarray:
        """The exact external joint torques of the last step [N m], shape (7,) (a copy): what
        the environment really exerts, before any sensor model (for tests and benchmarks)."""
        return self._tau_ext_true.copy()

    @property
    def wrench_tcp_true(self) -> np.ndarray:
        """The TCP wrench of :attr:`tau_ext_true` [N, N m], shape (6,), as :attr:`wrench_tcp`
        computes it (same frame and pseudo-inverse)."""
        self._update_tcp()
        if self._sensing is None:
            return self._wrench.copy()
        np.matmul(self._jac, self._tau_ext_true, out=self._jtau)
        mujoco.mju_cholSolve(self._wrench_true, self._jjt, self._jtau)  # _jjt: the factor
        return self._wrench_true.copy()

    @property
    def sensing(self) -> TorqueSensing | None:
        """The sensor model of ``tau_ext`` and ``wrench_tcp``; ``None`` when ideal."""
        return self._sensing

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
        return self._snapshots.cameras

    @property
    def wrench_targets(self) -> tuple[str, ...]:
        """Valid targets of :meth:`apply_wrench`: the sites ``tcp``/``flange`` and moving bodies."""
        return self._pushes.targets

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
        self._mdiag[:] = self._mass[self._mdiag_index]
        # the law shared with the FRI driver (drivers.impedance), g(q) inside the clip
        tau = self._law.compute(q_des, stiffness, damping_ratio, self._q, self._qd,
                                self._mdiag, tau_ff, tau_bias=self._g)
        # MuJoCo adds g(q) to the actuator torque itself (actuatorgravcomp), then bounds the
        # total by actuatorfrcrange = the same torque limits.
        np.subtract(tau, self._g, out=self._ctrl)
        if self._pushes.active:
            self._pushes.apply()

        mujoco.mj_step2(m, d)
        self.contact_log.record()  # this step's contacts and their solved forces
        # Derived quantities still belong to the state the step started from.
        self._tau_measured[:] = self._actuator
        mujoco.mj_mulM(m, d, self._mqacc, d.qacc)
        ext = self._tau_ext_true
        np.add(self._mqacc_arm, self._bias, out=ext)
        ext -= self._passive
        ext -= self._actuator
        if self._sensing is not None:
            self._sensing.update(ext, out=self._tau_ext)
        # before the next step's collision detection (a cue that fires is stamped)
        if self._obstacles.gliding:
            done = self._obstacles.advance(m.opt.timestep, self.contact_log.latest,
                                           self._tcp_xpos)
            if done:
                self._stamp_cues(done, d.time)
        mujoco.mj_step1(m, d)
        self._tcp_fresh = False

    def reset(
        self, q: np.ndarray | None = None, *, keyframe: str = "home", clear_obstacles: bool = False,
        sensing_seed: int | None = None,
    ) -> None:
        """Reset the simulation to a keyframe, optionally with other arm joint positions.

        Velocities, time, pushes and the grasp are cleared; the gripper takes the keyframe's
        command. Obstacles stay where they are unless ``clear_obstacles``.

        Args:
            q: arm joint positions [rad], shape (7,), within the joint limits; default the
                keyframe's.
            keyframe: name of the keyframe to start from.
            clear_obstacles: also remove every obstacle.
            sensing_seed: the sensor model's noise starts again from this seed (an int >= 0;
                :meth:`~drivers.mujoco.sensing.TorqueSensing.reset`); default: it carries on.

        Raises:
            SimError: unknown keyframe, ``q`` malformed or outside the joint limits, or a
                ``sensing_seed`` that is no int >= 0.
        """
        if sensing_seed is not None and (isinstance(sensing_seed, bool) or not isinstance(
                sensing_seed, int) or sensing_seed < 0):
            raise SimError(f"sensing_seed must be an int >= 0, got {sensing_seed!r}",
                           value=sensing_seed, allowed=">= 0")
        if keyframe not in self._keyframes:
            raise SimError(
                f"unknown keyframe {keyframe!r}", value=keyframe, allowed=sorted(self._keyframes)
            )
        q_start = None
        if q is not None:
            q_start = as_vector(q, _N, "q")
            if np.any(q_start < iiwa14.Q_MIN) or np.any(q_start > iiwa14.Q_MAX):
                raise SimError(
                    f"q {q_start.tolist()} is outside the joint limits",
                    value=q_start.tolist(),
                    allowed=(iiwa14.Q_MIN.tolist(), iiwa14.Q_MAX.tolist()),
                )
        m, d = self._model, self._data
        self._obstacles.stop_glides()  # (where they are now: the reset puts them back there)
        mujoco.mj_resetDataKeyframe(m, d, self._keyframes[keyframe])
        if q_start is not None:
            self._q[:] = q_start
        d.ctrl[:_N] = 0.0
        self._pushes.clear()
        self._gripper.drop()
        if clear_obstacles:
            self._obstacles.clear()
        self._obstacles.restore_poses()
        mujoco.mj_forward(m, d)
        self._tau_measured[:] = self._actuator
        self._tau_ext_true[:] = 0.0
        self._tau_ext[:] = 0.0
        if self._sensing is not None:
            self._sensing.reset(sensing_seed)
        self._tcp_fresh = False

    # ------------------------------------------------------------------ pushes

    def apply_wrench(
        self, body: str, wrench: np.ndarray, duration: float | None = None
    ) -> Push:
        """Push the robot (or a free object): a world-frame wrench held for a duration.

        The operator's hand or a pushing obstacle. The wrench acts at the site for ``"tcp"`` and
        ``"flange"``, at the body's centre of mass otherwise, and is held while the simulation
        time is less than ``now + duration``. Pushes add up.

        Args:
            body: ``"tcp"``, ``"flange"`` or a moving body (see :attr:`wrench_targets`).
            wrench: ``[fx fy fz tx ty tz]`` in the world frame [N, N*m].
            duration: how long [s] of simulation time; ``None`` until :meth:`clear_wrenches`.

        Returns:
            The push; its ``force`` and ``torque`` arrays may be updated in place (the
            scripted hand does, every cycle).

        Raises:
            SimError: unknown target, malformed wrench, non-positive duration.
        """
        return self._pushes.add(body, wrench, duration)

    def clear_wrenches(self) -> None:
        """Remove every push."""
        self._pushes.clear()

    # ------------------------------------------------------------------ obstacles

    @property
    def obstacles(self) -> dict[str, Obstacle]:
        """The obstacles now in the scene, by name."""
        return self._obstacles.placed

    @property
    def obstacle_capacity(self) -> dict[str, int]:
        """How many obstacles of each shape the scene has slots for."""
        return self._obstacles.capacity

    def add_obstacle(self, name: str, *, shape: str = "box", size: Any, pos: Any,
                     quat: Any = None, time_constant: float | None = None) -> Obstacle:
        """Place a static obstacle: see :meth:`.obstacles.ObstacleSlots.add` for the arguments.

        Raises:
            SimError: duplicate name, unknown shape, bad size/pose, or no free slot.
        """
        return self._obstacles.add(name, shape=shape, size=size, pos=pos, quat=quat,
                                   time_constant=time_constant)

    @property
    def gliding_obstacles(self) -> list[str]:
        """The obstacles still gliding (:meth:`move_obstacle` with ``speed``), by name."""
        return self._obstacles.gliding_names

    def move_obstacle(self, name: str, pos: Any, quat: Any = None, *,
                      speed: float | None = None, force_limit: float | None = None) -> Obstacle:
        """Move an obstacle at once, or gliding there at ``speed`` [m/s] in robot time (and
        pushing with at most ``force_limit`` [N]): see :meth:`.obstacles.ObstacleSlots.move`.

        Raises:
            SimError: unknown obstacle, bad pose or speed, or a glide with a new orientation.
        """
        return self._obstacles.move(name, pos, quat, speed=speed, force_limit=force_limit)

    def cue_obstacle(self, name: str, **cue: Any) -> Obstacle:
        """Add an obstacle that waits until the TCP comes near a point (or the arm presses
        another obstacle), then appears clear of the arm and glides: see
        :meth:`.obstacles.ObstacleSlots.cue` for the arguments.

        Raises:
            SimError: what that refuses.
        """
        return self._obstacles.cue(name, **cue)

    @property
    def obstacle_cues(self) -> dict[str, dict]:
        """What each cue did, by obstacle name (see :meth:`cue_obstacle`), copies."""
        return {n: dict(r) for n, r in self._obstacles.cue_report.items()}

    def _stamp_cues(self, names, t: float) -> None:
        for name in names:
            self._obstacles.cue_report[name]["time"] = float(t)

    def remove_obstacle(self, name: str) -> None:
        """Remove an obstacle and free its slot.

        Raises:
            SimError: unknown obstacle.
        """
        self._obstacles.remove(name)

    def clearance(self, name: str, distmax: float = 1.0) -> tuple[float, str]:
        """How far an obstacle is from the robot: see :meth:`.obstacles.ObstacleSlots.clearance`.

        Raises:
            SimError: unknown obstacle.
        """
        return self._obstacles.clearance(name, distmax)

    def _refresh(self) -> None:
        """Recompute derived quantities after a scene change (keeps the dynamic state)."""
        mujoco.mj_forward(self._model, self._data)
        self._tcp_fresh = False

    # ------------------------------------------------------------------ gripper

    @property
    def gripper_opening(self) -> float:
        """Distance between the finger pads [m] (0 closed, 0.08 fully open)."""
        return self._gripper.opening

    @property
    def grasped(self) -> str | None:
        """The body held by the weld-style grasp, if any."""
        return self._gripper.grasped

    @property
    def graspable(self) -> tuple[str, ...]:
        """Bodies :meth:`grasp` can hold (those with a ``grasp_<body>`` weld in the scene)."""
        return self._gripper.graspable

    def set_gripper(self, command: str | float) -> None:
        """Command the finger servos (each finger pushes with at most 40 N).

        Args:
            command: ``"open"``, ``"close"``, or a pad distance [m] in [0, 0.08].

        Raises:
            SimError: any other command.
        """
        self._gripper.command(command)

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
        self._gripper.grasp(body, max_distance=max_distance)

    def release(self, *, open_gripper: bool = True) -> None:
        """Drop whatever is grasped (deactivate the weld) and, by default, open the fingers."""
        self._gripper.release(open_gripper=open_gripper)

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

        A :class:`mujoco.Renderer` on the OpenGL backend named by ``MUJOCO_GL`` (``egl``,
        ``osmesa``, ``glfw``; EGL by default on a Linux machine without a display), the PNG
        written by matplotlib (the ``tools`` extra).

        Args:
            path: where to write the PNG; ``None`` to only return it.
            camera: a camera name (see :attr:`cameras`).
            width: image width [px], at most the model's offscreen width.
            height: image height [px], at most the model's offscreen height.

        Returns:
            The PNG file's bytes.

        Raises:
            SimError: unknown camera, bad size, no usable OpenGL backend, or no matplotlib.
        """
        return self._snapshots.render_png(self._data, path, camera=camera, width=width,
                                          height=height)

    def close(self) -> None:
        """Free the offscreen renderers (the simulation itself needs no closing)."""
        self._snapshots.close()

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
        jjt = self._jjt
        np.matmul(jac, jac.T, out=jjt)
        jjt += self._damping6
        # J J^T + 1e-6 I is symmetric positive definite: MuJoCo's Cholesky in place, then
        # two triangular solves (numpy's general solve cost ~7 us of wrapper per cycle)
        mujoco.mju_cholFactor(jjt, _CHOL_MINDIAG)
        np.matmul(jac, self._tau_ext, out=self._jtau)
        mujoco.mju_cholSolve(self._wrench, jjt, self._jtau)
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
