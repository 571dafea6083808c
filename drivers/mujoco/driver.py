"""The MuJoCo driver backend: :class:`~drivers.mujoco.sim.IiwaSim` behind the driver contract.

Physics always steps at the model's time step (1 ms). The driver cycle (one command taken,
one DriverState published) is ``cycle_ms`` long, a whole number of physics steps: 1 ms by
default; a longer cycle holds each command over its steps (sample-and-hold, as the FRI's
1-5 ms sample times do on the real robot), so a lockstep pair pays one bus round trip per
cycle instead of per physics step.

Control surface (``<ns>/sim/<op>``, each a SimRequest with ``args``):

- ``wrench``: ``{body, wrench: [fx fy fz tx ty tz], duration}`` push (world frame, N / N m);
  ``clear_wrench``: remove every push (and the hand);
- ``hand``: ``{action: start, waypoints: [[t, x, y, z(, qw, qx, qy, qz)]...], kp, kd, ...}`` a
  scripted operator's hand guiding the TCP (see :mod:`drivers.mujoco.hand`);
  ``{action: report}``: the force it needed; ``{action: stop}``;
- ``obstacle``: ``{action: add|move|remove|list, name, shape: box|cylinder, size, pos, quat}``
  (``list``: the obstacles, and the names of those ``gliding``);
  a move with ``speed`` [m/s] glides there in robot time, with ``force_limit`` [N] pushing
  with at most that force (:meth:`.obstacles.ObstacleSlots.move`); ``cue`` (add's shape, size,
  time_constant, and ``near`` [x y z], ``radius``, ``starts`` and ``ends`` as flat lists of
  [x y z] triples, ``speed``, ``force_limit``, ``clearance``, ``across``) waits parked until
  the TCP is near, then appears at the first start clear of the arm and glides to its end, in
  the physics step (:meth:`.obstacles.ObstacleSlots.cue`; ``list`` then says what each cue
  did, ``cues``);
- ``reset``: ``{q: [7] | keyframe: name, clear_obstacles, sensing_seed}`` — the driver then
  holds the new pose (HOLD), so the generator re-adopts it without a jump;
- ``snapshot``: ``{camera, width, height, path}`` offscreen PNG (``MUJOCO_GL=egl``; ``path``
  a ``.png`` in an existing folder, no ``..``);
  returns the PNG bytes when no ``path`` is given;
- ``info``: cameras, keyframes, wrench targets, obstacles, graspable bodies, time;
- ``contacts``: the active contacts (body/geom pairs and normal force [N]);
- ``contact_log``: ``{since}`` the true robot-vs-obstacle normal force [N] of every physics
  step stamped after robot time ``since`` [s] (:mod:`drivers.mujoco.contact_log`):
  ``{time, forces: {obstacle: [...]}, total, oldest, dt}``;
- ``burndy``: in the burndy-connector scene, the connector's state (angle, extension,
  unlocked, disconnected, grasped) and the task's nominal TCP poses (approach, grasp, pulled).

``<ns>/driver/gripper``: ``{action: open|close|grasp|release, body}``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from cdmp.config import SensingConfig
from cdmp.errors import ConfigError, SimError
from cdmp.protocol import GripperAction
from drivers.capabilities import Capabilities, Capability
from drivers.contract import Measured, Setpoint
from drivers.mujoco.burndy import BurndyTask
from drivers.mujoco.hand import ScriptedHand
from drivers.mujoco.obstacles import place_clear
from drivers.mujoco.render import preload_png_encoder
from drivers.mujoco.sim import IiwaSim

__all__ = ["SimBackend", "SIM_OPS"]

_RELEASE = "release"  # the sim's gripper also lets go of a weld (not a task file's action)

SIM_OPS = ("wrench", "clear_wrench", "hand", "obstacle", "reset", "snapshot", "info", "burndy",
           "contacts", "contact_log")


_NOISY = SensingConfig()  # the cell's default sensor model


class SimBackend:
    """The simulated iiwa as a driver backend (see :class:`drivers.runtime.Backend`).

    ``sensing`` is the sensor model of the published ``tau_ext`` and ``wrench_tcp``
    (:mod:`drivers.mujoco.sensing`): by default the cell's default, noisy model;
    ``SensingConfig(ideal=True)`` (``--ideal-sensing``) or ``None`` for the exact values.
    """

    name = "sim"
    paced_by_robot = False

    def __init__(self, scene: str | None = None, *, q0=None, viewer: bool = False,
                 burndy: dict | None = None, cycle_ms: float = 1.0,
                 sensing: SensingConfig | None = _NOISY) -> None:
        if not 1.0 <= cycle_ms <= 10.0:
            raise ConfigError(f"cycle {cycle_ms!r} ms outside [1, 10] ms", value=cycle_ms,
                              allowed=(1.0, 10.0))
        self._scene = scene
        self._burndy = burndy
        self._sensing = sensing
        self.task = None
        self._q0 = q0
        self._viewer_wanted = viewer
        self._viewer = None
        self.sim: IiwaSim | None = None
        self._cycle = cycle_ms * 1e-3
        self.dt = self._cycle  # the driver cycle [s]; physics steps within it
        self.substeps = 1
        self.reset_pending = False

    @property
    def capabilities(self) -> Capabilities:
        """Everything (:mod:`drivers.capabilities`): the simulated arm computes the joint
        impedance law with each setpoint's stiffness, damping and feed-forward torque."""
        return Capabilities(
            driver=self.name, have=frozenset(Capability),
            detail=f"MuJoCo iiwa 14, {self._cycle * 1e3:g} ms cycle"
                   + (", burndy scene" if self._burndy is not None else ""))

    def open(self) -> Measured:
        preload_png_encoder()  # the first snapshot must not stall the loop that serves it
        if self._burndy is not None:
            self.task = BurndyTask()
            self.sim = self.task.make_sim(self._burndy.get("pos"), self._burndy.get("yaw"),
                                          sensing=self._sensing)
        else:
            self.sim = IiwaSim.load(self._scene, sensing=self._sensing)
        self.hand = ScriptedHand(self.sim)
        step = self.sim.timestep
        n = round(self._cycle / step)
        if n < 1 or abs(n * step - self._cycle) > 1e-9:
            raise ConfigError(f"cycle {self._cycle * 1e3:g} ms is not a whole number of "
                              f"{step * 1e3:g} ms physics steps", value=self._cycle * 1e3)
        self.substeps = n
        self.dt = n * step
        if self._q0 is not None:
            self.sim.reset(np.asarray(self._q0, float))
        if self._viewer_wanted:
            import mujoco.viewer  # the GLFW window: only when a viewer is asked for

            self._viewer = mujoco.viewer.launch_passive(self.sim.model, self.sim.data)
        return self.measure()

    def measure(self) -> Measured:
        s = self.sim.state()
        return Measured(
            robot_time=s.time, q=s.q, qd=s.qd, tau_measured=s.tau_measured, tau_ext=s.tau_ext,
            wrench_tcp=s.wrench_tcp, tcp_pose=s.tcp_pose,
            gripper=min(max(self.sim.gripper_opening / 0.08, 0.0), 1.0),
            grasped=self.sim.grasped is not None,
        )

    def cycle(self, setpoint: Setpoint) -> Measured:
        for _ in range(self.substeps):  # sample-and-hold over the cycle's physics steps
            self.hand.update()
            self.sim.step(setpoint.q_des, setpoint.stiffness, setpoint.damping_ratio,
                          setpoint.tau_ff)
        if self._viewer is not None and int(self.sim.time * 1000) % 16 == 0:
            self._viewer.sync()
        return self.measure()

    def fault(self) -> str:
        return ""

    def handle(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        sim = self.sim
        if op == "wrench":
            sim.apply_wrench(_req(args, "body", str), _req(args, "wrench", list),
                             args.get("duration"))
            return {"time": sim.time}
        if op == "clear_wrench":
            self.hand.stop()
            sim.clear_wrenches()
            return {}
        if op == "hand":
            action = args.get("action", "start")
            if action == "start":
                params = {k: args[k] for k in ("kp", "kd", "kr", "dr", "max_force",
                                               "max_torque", "hold", "release")
                          if k in args}  # start() checks each is a finite number in range
                return self.hand.start(args.get("waypoints"), **params)
            if action == "stop":
                self.hand.stop()
            elif action != "report":
                raise SimError(f"unknown hand action {action!r}", value=action,
                               allowed=["start", "stop", "report"])
            return self.hand.report()
        if op == "obstacle":
            return self._obstacle(args)
        if op == "reset":
            keyframe = args.get("keyframe", "home")
            if not isinstance(keyframe, str):
                raise SimError(f"keyframe must be a name, got {keyframe!r}", value=keyframe)
            q = None if args.get("q") is None else _req(args, "q", list)  # flat numbers only
            sim.reset(q, keyframe=keyframe,  # reset checks there are 7, within the limits
                      clear_obstacles=bool(args.get("clear_obstacles", False)),
                      sensing_seed=args.get("sensing_seed"))  # (checked there too)
            self.reset_pending = True
            return {"q": sim.q.tolist()}
        if op == "snapshot":
            path = _png_path(args.get("path"))
            camera = args.get("camera", "front")
            if not isinstance(camera, str):
                raise SimError(f"camera must be a name, got {camera!r}", value=camera)
            png = sim.render_png(path, camera=camera, width=_whole(args, "width", 640),
                                 height=_whole(args, "height", 480))
            return {"path": path} if path is not None else {"png": png}
        if op == "info":
            return {
                "time": sim.time, "cameras": list(sim.cameras), "keyframes": list(sim.keyframes),
                "wrench_targets": list(sim.wrench_targets), "graspable": list(sim.graspable),
                "obstacles": {n: o._asdict() for n, o in sim.obstacles.items()},
                "obstacle_capacity": sim.obstacle_capacity,
            }
        if op == "contacts":
            return {"contacts": self._contacts()}
        if op == "contact_log":
            rows = sim.contact_log.since(_req(args, "since", object))  # it checks the value
            return {"time": rows.time.tolist(), "total": rows.total.tolist(),
                    "forces": {n: f.tolist() for n, f in rows.forces.items()},
                    "oldest": None if math.isnan(rows.oldest) else rows.oldest,
                    "dt": sim.timestep}
        if op == "burndy":
            if self.task is None:
                raise SimError("no burndy connector in this scene (start the driver with "
                               "--burndy)", value=op)
            poses = {k: [*p.tolist(), *q.tolist()] for k, (p, q) in (
                ("approach", self.task.approach_pose()), ("grasp", self.task.grasp_pose()),
                ("pulled", self.task.pulled_pose()))}
            return {**_plain(self.task.state(sim)), **poses}
        if op == "gripper":
            action = _req(args, "action", str)
            if action in (GripperAction.OPEN, GripperAction.CLOSE):
                sim.set_gripper(action)
            elif action == GripperAction.GRASP:
                sim.grasp(args.get("body") or self._nearest_graspable())
            elif action == _RELEASE:
                sim.release()
            else:
                raise SimError(f"unknown gripper action {action!r}", value=action,
                               allowed=[*GripperAction, _RELEASE])
            return {"opening": sim.gripper_opening, "grasped": sim.grasped or ""}
        raise SimError(f"unknown sim operation {op!r}", value=op, allowed=list(SIM_OPS))

    def _contacts(self) -> list[dict[str, Any]]:
        """Active contacts: the two geoms (and their bodies) and the normal force [N]."""
        m, d = self.sim.model, self.sim.data
        out, force = [], np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            mujoco.mj_contactForce(m, d, i, force)
            names = []
            for g in (c.geom1, c.geom2):
                gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
                bname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
                names.append(f"{bname}/{gname}")
            out.append({"a": names[0], "b": names[1], "force": float(abs(force[0]))})
        return out

    def _nearest_graspable(self) -> str:
        """The graspable body closest to the TCP (what closing the gripper would hold)."""
        sim = self.sim
        tcp = sim.tcp_pose[:3]
        names = list(sim.graspable)
        if not names:
            raise SimError("nothing graspable in this scene")
        dist = [float(np.linalg.norm(sim.data.body(n).xpos - tcp)) for n in names]
        return names[int(np.argmin(dist))]

    def _obstacle(self, args: dict[str, Any]) -> dict[str, Any]:
        sim = self.sim
        action = args.get("action", "add")
        if action == "list":
            return {"obstacles": {n: o._asdict() for n, o in sim.obstacles.items()},
                    "gliding": sim.gliding_obstacles, "cues": sim.obstacle_cues}
        name = _req(args, "name", str)
        if action == "add":  # placed only where it does not touch the arm, if asked
            return place_clear(sim, name, args.get("clearance"),
                               shape=args.get("shape", "box"), size=_req(args, "size", list),
                               pos=_req(args, "pos", list), quat=args.get("quat"),
                               time_constant=args.get("time_constant"))
        if action == "move":
            o = sim.move_obstacle(name, _req(args, "pos", list), args.get("quat"),
                                  speed=args.get("speed"), force_limit=args.get("force_limit"))
            return {"obstacle": o._asdict()}
        if action == "cue":  # waits parked for the TCP (or a contact), appears clear, glides
            o = sim.cue_obstacle(name, shape=args.get("shape", "box"),
                                 size=_req(args, "size", list),
                                 time_constant=args.get("time_constant"),
                                 near=args.get("near"), radius=args.get("radius"),
                                 after=args.get("after"),
                                 after_force=args.get("after_force"),
                                 starts=_req(args, "starts", list), ends=_req(args, "ends", list),
                                 speed=args.get("speed"),
                                 force_limit=args.get("force_limit"),
                                 clearance=args.get("clearance", 0.0),
                                 across=args.get("across"))
            return {"obstacle": o._asdict()}
        if action == "remove":
            sim.remove_obstacle(name)
            return {}
        if action == "clearance":
            dist, geom = sim.clearance(name)
            return {"clearance": dist, "geom": geom}
        raise SimError(f"unknown obstacle action {action!r}", value=action,
                       allowed=["add", "move", "cue", "remove", "list", "clearance"])

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
        if self.sim is not None:
            self.sim.close()


def _plain(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else
                bool(v) if isinstance(v, np.bool_) else
                float(v) if isinstance(v, np.floating) else v) for k, v in d.items()}


def _png_path(path: Any) -> str | None:
    """A snapshot's file: a ``.png`` path in an existing folder, without ``..`` (the driver may
    run as a privileged user: a bus request must not name any other file to write)."""
    if path is None:
        return None
    if not isinstance(path, str) or "\x00" in path or not path.endswith(".png") or (
        ".." in Path(path).parts
    ) or not os.path.isdir(os.path.dirname(path) or ".") or os.path.islink(path):
        raise SimError(f"snapshot path must be a .png file in an existing folder (no '..'), "
                       f"got {path!r}", value=path)
    return path


def _whole(args: dict, key: str, default: int) -> int:
    v = args.get(key, default)
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise SimError(f"{key!r} must be a whole number, got {v!r}", value=v)
    return v


def _req(args: dict, key: str, kind: type) -> Any:
    if key not in args:
        raise SimError(f"missing argument {key!r}", value=sorted(args))
    v = args[key]
    if kind is list:
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, list | tuple) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
            for x in v
        ):
            raise SimError(f"{key!r} must be a list of finite numbers, got {v!r}", value=v)
        return list(v)
    if not isinstance(v, kind):
        raise SimError(f"{key!r} must be {kind.__name__}, got {type(v).__name__}", value=v)
    return v
