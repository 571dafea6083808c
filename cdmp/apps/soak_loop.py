"""The operator's side of the soak: one task cycle at a time over a :class:`Cell`, every hold
on the way answered as an operator would, every failure counted and recovered from."""

from __future__ import annotations

import contextlib
import math
import time
from typing import Any

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.apps.soak_scenario import WALL, soak_task
from cdmp.errors import CdmpError, SupervisorError
from cdmp.protocol import Mode

__all__ = ["SoakLoop", "NOTABLE"]

NOTABLE = ("collision", "step_timeout", "watchdog", "fault")
"""Event kinds kept in a cycle's record (besides every warning and error)."""


class SoakLoop:
    """The operator's side of the soak: one task cycle at a time, recovering from failures."""

    def __init__(self, cell: Cell, home: np.ndarray, wall: dict, *, cycle_timeout: float,
                 max_resumes: int = 5) -> None:
        self.cell = cell
        self.max_resumes = max_resumes
        self.home = home
        self.wall = wall
        self.task = soak_task()
        self.cycle_timeout = cycle_timeout
        self.wall_up = False
        self.log: list[dict] = []

    def _collisions(self) -> int:
        return int(self.cell.status().counters.get("collisions", 0))

    def _remove_wall(self) -> None:
        if self.wall_up:
            self.cell.sim.obstacle_remove(WALL)
            self.wall_up = False

    def recover(self, timeout: float = 60.0) -> None:
        """Back to IDLE (ack a fault, stop a task), at home, without the wall.

        Raises:
            CdmpError: the supervisor did not come back to IDLE within ``timeout`` s.
        """
        cell = self.cell
        try:
            self._remove_wall()
        except CdmpError:  # gone already, or the driver is busy: try once more later
            self.wall_up = False
            with contextlib.suppress(CdmpError):
                cell.sim.obstacle_remove(WALL)
        deadline = time.monotonic() + timeout
        asked = 0.0
        while True:
            st = cell.status()
            if st.stamp > asked and st.mode is Mode.IDLE:
                break
            if time.monotonic() > deadline:
                raise SupervisorError("the system did not come back to IDLE within "
                                      f"{timeout} s (mode {st.mode.value})")
            try:
                if st.mode is Mode.FAULT:
                    cell.ack()
                elif st.mode is not Mode.IDLE:
                    cell.stop()
                asked = time.time()
            except CdmpError:
                pass  # e.g. the fault cannot be cleared yet: the driver state is stale
            time.sleep(0.3)
        cell.sim.reset()
        # the reset zeroes the robot clock, and a state from before it may still be the
        # latest: wait on the state seq (never reset) instead
        seq = cell.state().seq
        cell.wait(lambda: cell.state().seq > seq + 300, timeout=30,
                  what="300 driver cycles after the reset")

    def _at_home(self) -> bool:
        try:
            pos = np.array(self.cell.state().tcp_pose[:3])
        except CdmpError:
            return False
        return self.cell.status().mode is Mode.IDLE and bool(
            np.linalg.norm(pos - self.home) < 0.01)

    def _events(self, rec: dict) -> set[str]:
        """The kinds of the events of this cycle; the notable ones go into ``rec``."""
        events = self.cell.events()
        notable = [f"{e.source}/{e.kind}: {e.message[:120]}" for e in events
                   if e.kind in NOTABLE or e.severity.value != "INFO"]
        kept = rec.setdefault("events", [])
        kept.extend(notable[:max(0, 12 - len(kept))])
        return {e.kind for e in events}

    def cycle(self, index: int, with_wall: bool, until: float = math.inf) -> dict:
        """One task run; never raises CdmpError (a failure is counted and recovered).

        Every HOLD on the way is answered as an operator would: after a collision with the
        wall, the wall is removed and the task resumed; after a driver hold (a watchdog trip
        when a stalled VM starved the 1 kHz loop), a collision without a wall or a step
        timeout, the task is resumed, up to ``max_resumes`` times a cycle. Each such
        interruption is recorded with its cause. At ``until`` (monotonic) a cycle still
        running is left unfinished.
        """
        cell = self.cell
        t_start = time.monotonic()
        rec: dict[str, Any] = {"i": index, "wall": with_wall, "outcome": "", "collided": False,
                               "interruptions": []}
        try:
            if not self._at_home():
                self.recover()
            if with_wall:
                cell.sim.obstacle_add(**self.wall)
                self.wall_up = True
            cell.events()
            cell.event_log.clear()
            collisions = self._collisions()
            try:
                cell.run(self.task)
            except SupervisorError:  # the status we judged by was old (a fault since)
                rec["interruptions"].append("run_refused")
                self.recover()
                if with_wall:
                    cell.sim.obstacle_add(**self.wall)
                    self.wall_up = True
                cell.run(self.task)
            t_run = time.time()
            outcome = ""
            deadline = min(time.monotonic() + self.cycle_timeout, until)
            while not outcome:
                if time.monotonic() > deadline:
                    outcome = "unfinished" if deadline == until else "failed:cycle_timeout"
                    break
                time.sleep(0.05)
                st = cell.status()
                if st.stamp < t_run:
                    continue  # a status from before the last run / resume request
                if st.mode is Mode.HOLD:
                    kinds = self._events(rec)
                    now_collisions = self._collisions()
                    # the counter misses a collision seen only as a stopped runner: the
                    # event says it too
                    collided = now_collisions > collisions or "collision" in kinds
                    collisions = now_collisions
                    cause = ("wall" if collided and self.wall_up else
                             "collision_without_wall" if collided else
                             "driver_hold" if "driver_hold" in kinds or "driver held" in
                             st.message else
                             "step_timeout" if "step_timeout" in kinds else "hold")
                    rec["interruptions"].append(cause)
                    rec["collided"] = rec["collided"] or cause == "wall"
                    if len(rec["interruptions"]) > self.max_resumes:
                        outcome = f"failed:{cause}"
                        rec["reason"] = st.message[:200]
                        break
                    if cause == "wall":
                        self._remove_wall()
                    cell.wait_robot(0.2, timeout=30)
                    try:
                        cell.resume()
                    except SupervisorError:  # it left HOLD meanwhile (a fault): look again
                        rec["interruptions"].append("resume_refused")
                    t_run = time.time()
                elif st.mode is Mode.FAULT:
                    outcome = "failed:fault"
                    self._events(rec)
                    rec["reason"] = st.fault[:200]
                elif st.mode is Mode.IDLE:
                    time.sleep(0.3)  # let the last events arrive
                    kinds = self._events(rec)
                    outcome = "ok" if "task_done" in kinds else "failed:idle_without_task_done"
            if outcome == "ok" and with_wall and not rec["collided"]:
                outcome = "ok_wall_not_hit"
            rec["outcome"] = outcome
        except CdmpError as e:
            rec["outcome"] = f"failed:{type(e).__name__}"
            rec["error"] = str(e)[:200]
        if not rec["outcome"].startswith("ok") or self.wall_up:
            try:
                self.recover()
            except CdmpError as e:
                rec["recover_error"] = str(e)[:200]
        rec["wall_s"] = round(time.monotonic() - t_start, 2)
        cell.event_log.clear()
        self.log.append(rec)
        return rec

