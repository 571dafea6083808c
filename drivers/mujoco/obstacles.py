"""Run-time obstacles: boxes and cylinders placed in the scene's reserved mocap slots.

The scene reserves mocap bodies ``obstacle_<shape>_<i>``, each with one geom of that shape,
parked out of the way and invisible. Adding an obstacle takes a free slot, resizes its geom
(and the bounds MuJoCo's broad and mid phase use), shows it and moves it into place; removing
it parks the slot again. Changing the scene this way keeps the compiled model and the robot's
dynamic state: no recompilation, no jump.

A cued obstacle (:meth:`ObstacleSlots.cue`) waits parked until the TCP comes near a point,
then appears at the first of its start positions clear of the arm and glides from there, all
inside the physics step: where and when it meets the arm follows the robot's clock and motion,
not how often a client polls (an obstacle placed by a polling client appeared tens of
milliseconds of robot time late or early, a different contact each run).

Frames and units: world frame, metres, quaternions ``w x y z``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import mujoco
import numpy as np

from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14

from .cues import CUE_STARTS_MAX, Cue, candidates, check_trigger
from .inputs import as_unit_quat, as_vector

__all__ = ["OBSTACLE_SHAPES", "Obstacle", "ObstacleSlots", "place_clear", "CUE_STARTS_MAX"]

OBSTACLE_SHAPES: tuple[str, ...] = ("box", "cylinder")
_GEOM_TYPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}
_TIME_CONSTANT_RANGE = (0.002, 0.5)  # contact time constant an obstacle may take [s]
GLIDE_SPEED_MAX = 2.0
"""The fastest an obstacle may glide [m/s] (a hand's quick push is about 1 m/s)."""
GLIDE_FORCE_MAX = 1000.0
"""The largest force limit [N] a glide may have."""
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


def _obstacle_slots(m: mujoco.MjModel) -> dict[str, list[_Slot]]:
    """Obstacle slots by shape: mocap bodies ``obstacle_<shape>_<i>`` with one geom each."""
    slots: dict[str, list[_Slot]] = {}
    for shape in OBSTACLE_SHAPES:
        pool = slots[shape] = []
        while (
            bid := mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obstacle_{shape}_{len(pool)}")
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


def _robot_collision_geoms(m: mujoco.MjModel) -> list[int]:
    """The collision geoms of the arm and the gripper (the tree the arm's first link is in)."""
    root = m.body_rootid[m.body(iiwa14.ARM_BODIES[1]).id]
    return [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == root
            and (m.geom_contype[g] or m.geom_conaffinity[g])]


class ObstacleSlots:
    """The obstacles of one simulation (see the module docstring).

    Args:
        model: the compiled scene (its obstacle geoms are resized in place).
        data: its data (the slots' mocap poses).
        on_change: called after every change, to recompute what depends on the scene.

    Raises:
        DriverError: a slot in the scene is malformed.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 on_change: Callable[[], None]) -> None:
        self._model = model
        self._data = data
        self._on_change = on_change
        self._slots = _obstacle_slots(model)
        self._free = {shape: pool[::-1] for shape, pool in self._slots.items()}
        self._placed: dict[str, tuple[Obstacle, _Slot]] = {}
        # name: (target [m], speed [m/s], force limit [N] or inf)
        self._glides: dict[str, tuple[np.ndarray, float, float]] = {}
        self._delta = np.zeros(3)  # advance()'s work array
        self._cues: dict[str, Cue] = {}  # name: a parked obstacle waiting (TCP, contact)
        self.cue_report: dict[str, dict] = {}  # name: what its cue did (see cue())
        self._solref_default = model.geom_solref.copy()  # obstacles may be made softer per add
        self._robot_geoms = _robot_collision_geoms(model)

    @property
    def placed(self) -> dict[str, Obstacle]:
        """The obstacles now in the scene, by name (a gliding one where it is now)."""
        for name in self._glides:
            self._sync(name)
        return {name: obstacle for name, (obstacle, _) in self._placed.items()}

    def _sync(self, name: str) -> Obstacle:
        """The record of ``name`` brought to where its mocap body is (a glide moves only the
        body, a physics step at a time: no record per step)."""
        obstacle, slot = self._placed[name]
        pos = tuple(self._data.mocap_pos[slot.mocap].tolist())
        if pos != obstacle.pos:
            obstacle = obstacle._replace(pos=pos)
            self._placed[name] = (obstacle, slot)
        return obstacle

    def stop_glides(self) -> None:
        """End every glide where its obstacle is now (before ``MjData`` is reset); a cue
        still waiting is dropped (its obstacle stays parked)."""
        for name in self._glides:
            self._sync(name)
        self._glides.clear()
        for name in self._cues:
            self.cue_report[name] = {"state": "dropped", "why": "the simulation was reset"}
        self._cues.clear()

    @property
    def any_placed(self) -> bool:
        """Whether any obstacle is in the scene (cheap: for a per-step check)."""
        return bool(self._placed)

    @property
    def slot_geoms(self) -> tuple[int, ...]:
        """The geom ids of every obstacle slot, placed or parked."""
        return tuple(slot.geom for pool in self._slots.values() for slot in pool)

    @property
    def robot_geoms(self) -> tuple[int, ...]:
        """The collision geom ids of the arm and the gripper."""
        return tuple(self._robot_geoms)

    @property
    def capacity(self) -> dict[str, int]:
        """How many obstacles of each shape the scene has slots for."""
        return {shape: len(pool) for shape, pool in self._slots.items()}

    def geom(self, name: str) -> int:
        """The MuJoCo geom id an obstacle occupies.

        Raises:
            SimError: unknown obstacle.
        """
        return self._lookup(name)[1].geom

    def add(self, name: str, *, shape: str = "box", size: Any, pos: Any, quat: Any = None,
            time_constant: float | None = None) -> Obstacle:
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
        if name in self._placed:
            raise SimError(f"obstacle {name!r} already exists", value=name, allowed="a new name")
        if shape not in OBSTACLE_SHAPES:
            raise SimError(
                f"unknown obstacle shape {shape!r}", value=shape, allowed=OBSTACLE_SHAPES
            )
        half = as_vector(size, 3 if shape == "box" else 2, f"{shape} size")
        if np.any(half <= 0.0) or np.any(half > 2.0):
            raise SimError(
                f"{shape} half-sizes must be in (0, 2] m, got {half.tolist()}",
                value=half.tolist(),
                allowed="(0, 2]",
            )
        position = as_vector(pos, 3, "pos")
        orientation = as_unit_quat(quat)
        if time_constant is not None:
            try:
                tc = float(time_constant)
            except (TypeError, ValueError):
                tc = math.nan
            low, high = _TIME_CONSTANT_RANGE
            if not low <= tc <= high:  # NaN fails too
                raise SimError(f"obstacle time_constant must be in [{low}, {high}] s, got "
                               f"{time_constant!r}", value=time_constant,
                               allowed=_TIME_CONSTANT_RANGE)
        free = self._free[shape]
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
        self._placed[name] = (obstacle, slot)
        self._on_change()
        return obstacle

    def move(self, name: str, pos: Any, quat: Any = None, *,
             speed: float | None = None, force_limit: float | None = None) -> Obstacle:
        """Move an obstacle: at once (a teleport: it is static, contacts resolve on the next
        step), or gliding there in a straight line at ``speed``, a physics step at a time
        (:meth:`advance`: the robot's clock paces it, not the caller's), e.g. an operator's
        hand pushing into the arm. With ``force_limit`` the glide pushes with at most that
        force: it does not go on while the arm presses on the obstacle with that much or more
        (the contact log's newest step), as a hand that meets that resistance stops (it does
        not give way: it holds where it is until the arm does). A new move replaces a glide in
        flight; a refused one leaves it going.

        Args:
            name: an existing obstacle.
            pos: new centre in the world frame [m].
            quat: new orientation ``w x y z``; default keep the current one (at once only).
            speed: glide there at this speed [m/s], (0, :data:`GLIDE_SPEED_MAX`];
                default move at once.
            force_limit: a glide's push at most [N], (0, :data:`GLIDE_FORCE_MAX`]; default
                none (it goes on whatever it meets).

        Returns:
            The obstacle as it is now (a glide's start).

        Raises:
            SimError: unknown obstacle, bad pose or speed, or a glide with a new orientation.
        """
        obstacle, slot = self._lookup(name)
        if name in self._cues:
            what = "a contact" if self._cues[name].after_geom >= 0 else "the TCP"
            raise SimError(f"obstacle {name!r} waits for {what} (a cue): remove it to move it",
                           value=name)
        ended = self.cue_report.get(name, {}).get("state")
        if ended in ("refused", "dropped"):  # parked: invisible, at the default softness
            raise SimError(f"obstacle {name!r} is a cue that was {ended} and stays parked out "
                           "of the scene: remove it, then add or cue it again", value=name)
        if name in self._glides:
            obstacle = self._sync(name)
        position = np.array(as_vector(pos, 3, "pos"))  # (a copy: a glide keeps it)
        if speed is not None:
            if isinstance(speed, bool) or not isinstance(speed, int | float) or not (
                0.0 < speed <= GLIDE_SPEED_MAX
            ):
                raise SimError(f"obstacle speed must be a number of m/s in (0, "
                               f"{GLIDE_SPEED_MAX:g}], got {speed!r}", value=speed,
                               allowed=(0.0, GLIDE_SPEED_MAX))
            if quat is not None:
                raise SimError("a gliding obstacle keeps its orientation: move it without "
                               "'speed' to turn it", value=quat)
            limit = math.inf
            if force_limit is not None:
                if isinstance(force_limit, bool) or not isinstance(force_limit, int | float) or (
                    not 0.0 < force_limit <= GLIDE_FORCE_MAX
                ):
                    raise SimError(f"obstacle force_limit must be a number of N in (0, "
                                   f"{GLIDE_FORCE_MAX:g}], got {force_limit!r}",
                                   value=force_limit, allowed=(0.0, GLIDE_FORCE_MAX))
                limit = float(force_limit)
            self._glides[name] = (position, float(speed), limit)  # (replaces one in flight)
            return obstacle
        if force_limit is not None:
            raise SimError("force_limit is a glide's: give 'speed' too", value=force_limit)
        orientation = np.array(obstacle.quat) if quat is None else as_unit_quat(quat)
        self._glides.pop(name, None)
        self._data.mocap_pos[slot.mocap] = position
        self._data.mocap_quat[slot.mocap] = orientation
        moved = obstacle._replace(pos=tuple(position.tolist()), quat=tuple(orientation.tolist()))
        self._placed[name] = (moved, slot)
        self._on_change()
        return moved

    @property
    def gliding(self) -> bool:
        """Whether an obstacle is on its way somewhere or waits (a cue) (cheap: for a
        per-step check)."""
        return bool(self._glides) or bool(self._cues)

    def cue(self, name: str, *, shape: str = "box", size: Any, time_constant: float | None = None,
            near: Any = None, radius: float | None = None, starts: Any, ends: Any, speed: float,
            force_limit: float | None = None, clearance: float = 0.0,
            across: Any = None, after: str | None = None,
            after_force: float | None = None) -> Obstacle:
        """Add an obstacle that waits, parked out of the scene, for the TCP. Its candidates
        (``starts`` [m] and ``ends`` [m], one ``near`` point [m] for all or one each) are
        tried in order: once the TCP is within ``radius`` [m] of a candidate's point (the
        first such from the last one tried on: a point it went by farther off is passed over),
        in that physics step, the obstacle appears at its start if that is at least
        ``clearance`` [m] from the arm, and glides to its end at ``speed`` [m/s] (pushing with
        at most ``force_limit`` [N], as :meth:`move`; a start equal to its end: it just
        appears); otherwise the next candidate is tried (at once if its point is as near). With
        ``across`` (a direction, or one per candidate: the path's there), a point is reached
        only once the TCP, within ``radius``, is also past the plane through it normal to that
        direction: a TCP that tracks its path a few centimetres off still reaches it, at the
        step it crosses. If none is clear it stays parked. :attr:`cue_report` says what
        happened, by name: ``{"state": "waiting"}``, then ``"placed"`` (gliding from there)
        with the ``start`` index, the ``clearance`` [m] and the ``tcp`` [m] it fired at, or
        ``"refused"`` with ``why`` (the simulator adds the robot ``time`` [s] of either), or
        ``"dropped"`` by a reset while it waited. A refused or dropped cue's obstacle stays
        parked and cannot be moved (it would enter the scene invisible, at the default
        softness): remove it.

        With ``after`` (another obstacle's name) instead of ``near``, ``radius`` and
        ``across``, it waits for the arm to press that obstacle: in the first physics step
        whose true force on it is above ``after_force`` [N] (default 0: any contact), its
        candidates are tried in order. Removing that obstacle first refuses the cue.

        Raises:
            SimError: what :meth:`add`, :meth:`move` and :func:`.cues.candidates` refuse, both
                or neither of ``near`` and ``after``, an ``after`` that is not another
                obstacle in the scene (or is a cue not placed), a bad ``after_force`` (or one
                without ``after``).
        """
        trigger = self._cue_trigger(name, near, radius, across, after, after_force)
        a, b, c, normals = candidates(starts, ends, near, across, radius, clearance,
                                      contact=trigger is not None)
        if speed is None:  # (move() would teleport)
            raise SimError("a cue needs a glide speed [m/s]", value=speed,
                           allowed=(0.0, GLIDE_SPEED_MAX))
        self.add(name, shape=shape, size=size, pos=a[0], time_constant=time_constant)
        try:
            self.move(name, b[0], speed=speed, force_limit=force_limit)  # checks speed, limit
            _, limit = self._glides.pop(name)[1:]
        except Exception:  # nothing of it stays in the scene
            self.remove(name)
            raise
        obstacle, slot = self._placed[name]
        solref = self._model.geom_solref[slot.geom].copy()
        self._park(slot)
        self._placed[name] = (obstacle._replace(pos=tuple(slot.park)), slot)
        self._cues[name] = Cue(c, 1.0 if trigger is not None else float(radius), a, b,
                               float(speed), limit, float(clearance), solref, normals,
                               after=trigger, after_force=float(after_force or 0.0))
        self.cue_report[name] = {"state": "waiting"}
        self._on_change()
        return self._placed[name][0]

    def _cue_trigger(self, name: str, near: Any, radius: Any, across: Any, after: Any,
                     after_force: Any) -> tuple[str, int] | None:
        """A cue's trigger checked (before anything of it enters the scene): ``None`` for the
        TCP's point (``near``), else the pressed obstacle's ``(name, geom)``."""
        if not check_trigger(near, radius, across, after, after_force, GLIDE_FORCE_MAX):
            return None
        if not isinstance(after, str) or after == name or after not in self._placed:
            raise SimError(f"cue after must name another obstacle in the scene, got {after!r}",
                           value=after, allowed=sorted(n for n in self._placed if n != name))
        state = self.cue_report.get(after, {}).get("state", "placed")
        if state != "placed":  # parked: never pressed (and a chain of waits is not kept)
            raise SimError(f"cue after names obstacle {after!r}, a cue that is {state} and out "
                           "of the scene", value=after)
        return after, self._placed[after][1].geom

    def _try(self, name: str, cue: Cue, tcp: np.ndarray) -> bool:
        """The TCP has reached ``cue``'s candidate :attr:`Cue.next`'s point: try it, and the
        ones after it whose points it has reached too; True once the cue is done (placed, or
        every candidate tried: refused)."""
        obstacle, slot = self._placed[name]
        m, d = self._model, self._data
        k = cue.next  # reached (advance found it)
        while k >= 0:
            d.mocap_pos[slot.mocap] = cue.starts[k]
            mujoco.mj_kinematics(m, d)  # the slot's geom where it now is (qpos unchanged)
            dist, geom = self.clearance(name)
            if dist >= cue.clearance:
                m.geom_rgba[slot.geom, 3] = 1.0
                m.geom_solref[slot.geom] = cue.solref
                self._glides[name] = (cue.ends[k].copy(), cue.speed, cue.limit)
                self._placed[name] = (obstacle._replace(pos=tuple(cue.starts[k].tolist())),
                                      slot)
                self.cue_report[name] = {"state": "placed", "start": k, "clearance": dist,
                                         "tcp": tcp.tolist()}
                return True
            cue.best = cue.best or f"start {k} {dist:.4f} m from {geom}"
            cue.next = k + 1
            k = cue.first_reached(tcp)  # the next one the TCP has reached too, if any
        k = cue.next
        self._park(slot)
        mujoco.mj_kinematics(m, d)
        if k < cue.starts.shape[0]:
            return False
        self.cue_report[name] = {"state": "refused", "why": f"no start {cue.clearance} m clear "
                                 f"of the arm when it fired ({cue.best}, ...)",
                                 "tcp": tcp.tolist()}
        return True

    @property
    def gliding_names(self) -> list[str]:
        """The obstacles on their way somewhere (a force-limited one held at its limit too)."""
        return sorted(self._glides)

    def advance(self, dt: float, force_of: Callable[[int], float] | None = None,
                tcp: np.ndarray | None = None) -> tuple[str, ...] | list[str]:
        """Move every gliding obstacle on by ``dt`` [s] of its glide (the simulator calls this
        once per physics step, before the step's collision detection); ``force_of(geom)``:
        the true force [N] on an obstacle's geom in the step just made (a glide with a force
        limit holds while it is at the limit); ``tcp`` [m]: where the TCP is, for the cues
        (:meth:`cue`). Returns the cues done in this step, placed or refused (mostly
        none: an empty tuple)."""
        fired: tuple[str, ...] | list[str] = ()
        if self._cues and tcp is not None:
            near = None
            for name, cue in self._cues.items():
                if cue.after_geom >= 0:  # waits for the arm to press another obstacle
                    cue.pressed = force_of is not None and force_of(
                        cue.after_geom) > cue.after_force
                k = cue.first_reached(tcp)
                if k >= 0:
                    cue.next = k  # the ones before it were passed over, not reached
                    near = [name] if near is None else [*near, name]
            if near is not None:
                fired = [name for name in near if self._try(name, self._cues[name], tcp)]
                for name in fired:
                    del self._cues[name]
        if not self._glides:
            return fired
        arrived = None
        delta = self._delta
        for name, (target, speed, limit) in self._glides.items():
            slot = self._placed[name][1]
            if limit < math.inf and force_of is not None and force_of(slot.geom) >= limit:
                continue  # pushing as hard as it may: it holds
            p = self._data.mocap_pos[slot.mocap]  # (a view: moved in place)
            np.subtract(target, p, out=delta)
            dist = math.sqrt(float(delta @ delta))
            step = speed * dt
            if dist <= step:
                p[:] = target
                arrived = [name] if arrived is None else [*arrived, name]
            else:
                delta *= step / dist
                p += delta
        if arrived is not None:
            for name in arrived:
                del self._glides[name]
                self._sync(name)
        return fired

    def remove(self, name: str) -> None:
        """Remove an obstacle and free its slot.

        Raises:
            SimError: unknown obstacle.
        """
        _, slot = self._lookup(name)
        self._park(slot)
        del self._placed[name]
        self._glides.pop(name, None)
        self._cues.pop(name, None)
        self.cue_report.pop(name, None)
        for other in [n for n, cue in self._cues.items() if cue.after == name]:
            del self._cues[other]  # it would wait for ever (or on the slot's next obstacle)
            self.cue_report[other] = {"state": "refused",
                                      "why": f"obstacle {name!r} it waited on was removed",
                                      "time": float(self._data.time)}
        self._free[slot.shape].append(slot)
        self._on_change()

    def clear(self) -> None:
        """Remove every obstacle (without calling ``on_change``: the caller recomputes)."""
        self._glides.clear()
        self._cues.clear()
        self.cue_report.clear()
        for name in list(self._placed):
            _, slot = self._placed.pop(name)
            self._park(slot)
            self._free[slot.shape].append(slot)

    def restore_poses(self) -> None:
        """Put every obstacle back where it is (after ``MjData`` was reset); a glide in
        flight ends there (a reset starts the scene again, at rest: the simulator calls
        :meth:`stop_glides` before it resets ``MjData``)."""
        self._glides.clear()
        self._cues.clear()
        d = self._data
        for obstacle, slot in self._placed.values():
            d.mocap_pos[slot.mocap] = obstacle.pos
            d.mocap_quat[slot.mocap] = obstacle.quat

    def clearance(self, name: str, distmax: float = 1.0) -> tuple[float, str]:
        """How far an obstacle is from the robot now: the smallest signed distance [m] between
        its geom and any collision geom of the arm and gripper (negative: they overlap), and
        that geom's name. Distances above ``distmax`` are reported as ``distmax``.

        Raises:
            SimError: unknown obstacle.
        """
        _, slot = self._lookup(name)
        m, d = self._model, self._data
        best, which = float(distmax), ""
        for g in self._robot_geoms:
            dist = mujoco.mj_geomDistance(m, d, slot.geom, g, float(distmax), None)
            if dist < best:
                best, which = float(dist), m.geom(g).name or f"geom{g}"
        return best, which

    def _park(self, slot: _Slot) -> None:
        self._model.geom_rgba[slot.geom, 3] = 0.0
        self._model.geom_solref[slot.geom] = self._solref_default[slot.geom]
        self._data.mocap_pos[slot.mocap] = slot.park
        self._data.mocap_quat[slot.mocap] = (1.0, 0.0, 0.0, 0.0)

    def _lookup(self, name: str) -> tuple[Obstacle, _Slot]:
        try:
            return self._placed[name]
        except (KeyError, TypeError):
            raise SimError(
                f"unknown obstacle {name!r}", value=name, allowed=sorted(self._placed)
            ) from None


def place_clear(sim, name: str, clearance: Any, **spec: Any) -> dict[str, Any]:
    """Add obstacle ``name`` to ``sim`` (an :class:`~drivers.mujoco.sim.IiwaSim`; ``spec``:
    :meth:`ObstacleSlots.add`'s arguments), with ``clearance`` [m] only where it is at least
    that far from the arm as it stands (``None``: anywhere). Returns ``{"obstacle": ...}``,
    with ``clearance`` and ``geom`` (the nearest) when one was asked.

    Raises:
        SimError: a clearance that is not a distance in [0, 1] m, the obstacle too close
            (then not placed), or what :meth:`ObstacleSlots.add` refuses.
    """
    if clearance is not None and (isinstance(clearance, bool) or not isinstance(
            clearance, int | float) or not 0.0 <= clearance <= 1.0):  # NaN fails too
        raise SimError(f"obstacle clearance must be a distance in [0, 1] m, got "
                       f"{clearance!r}", value=clearance, allowed=(0.0, 1.0))
    o = sim.add_obstacle(name, **spec)
    out: dict[str, Any] = {"obstacle": o._asdict()}
    if clearance is not None:
        dist, geom = sim.clearance(name)
        if dist < clearance:
            sim.remove_obstacle(name)
            raise SimError(f"obstacle {name!r} would be {dist:.4f} m from {geom} "
                           f"(clearance {clearance!r} m asked): not placed", value=dist,
                           allowed=clearance)
        out.update(clearance=dist, geom=geom)
    return out
