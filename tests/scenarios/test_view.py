"""``cdmp view`` and the recordings' 3D channels, judged by real clients on a lockstep cell
(driver sim --lockstep and generator, real processes on a real bus).

A WebSocket client of Foxglove's protocol (tests/_lib/foxglove_client.py, on ``websockets``)
connects to a ``cdmp view`` process, subscribes to ``/tf`` and the other channels and checks
every link pose against Pinocchio FK of the ``q`` of the DriverState the transforms are stamped
with. Pairing: the view stamps each transform with its DriverState's ``stamp``; the test keeps
every state it received itself on the bus and looks the stamp up, to the nanosecond. The arm
is put at several random configurations (the sim's ``reset``) so the check is not of one pose
(distinct configurations are counted).
A recording by ``cdmp telemetry --record`` is read back with the ``mcap`` package and checked
the same way (its states are in the file), then served by ``cdmp view --replay``.
"""

from __future__ import annotations

import collections
import os
import re
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from foxglove_client import SUBPROTOCOLS, FoxgloveClient
from mcap.reader import make_reader
from support import wait_for

from cdmp.apps import view
from cdmp.apps.cell import Cell
from cdmp.apps.view import URDF_URI
from cdmp.protocol import (
    DriverState,
    Event,
    GeneratorOp,
    GeneratorPlan,
    GeneratorState,
    Keys,
    Severity,
    decode,
    encode,
)
from cdmp.record import Recorder, read_mcap
from cdmp.record.scene import TOPICS, stamp_ns
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from cdmp.robot.urdf import mjcf_to_urdf
from generator import fit

pytestmark = pytest.mark.scenario

RIGID = ("base", *(f"link{i}" for i in range(1, 8)), "gripper", "flange", "tcp")
TOL_M = 1e-6  # [m]
TOL_RAD = 1e-6  # [rad]
N_POSES = 3
PER_POSE = 8  # /tf messages judged per configuration


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_mjcf()


@pytest.fixture
def cell(procs, client):
    op = Cell.attach(bus=client, ready_timeout=None)
    newest = client.latest(Keys().driver_state)
    procs.start("driver", "driver", "sim", "--lockstep")
    procs.start("generator", "generator")
    wait_for(lambda: {"driver", "generator"} <= client.alive_processes(timeout=0.5), 90,
             "the driver and the generator to be alive")
    wait_for(lambda: newest.peek() is not None, 90, "a driver state")
    op.wait_robot(0.1)  # the lockstep pair is stepping
    yield op
    op.close()


class States:
    """Every DriverState payload the test's own session receives (decoded when looked up)."""

    def __init__(self, bus) -> None:
        self._payloads: collections.deque[bytes] = collections.deque(maxlen=200_000)
        bus.subscribe(Keys().driver_state, lambda s: self._payloads.append(
            s.payload.to_bytes()))
        self._by_stamp: dict[int, DriverState] = {}

    def lookup(self, ns: int) -> DriverState | None:
        if ns not in self._by_stamp:
            while self._payloads:
                s = decode(self._payloads.popleft(), DriverState)
                self._by_stamp[stamp_ns(s.stamp)] = s
        return self._by_stamp.get(ns)


def random_poses(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)  # moderate offsets from home: above the table
    return [iiwa14.Q_HOME + rng.uniform(-0.5, 0.5, 7) for _ in range(n)]


def start_view(procs, *args: str) -> int:
    proc = procs.start("view", "view", "--host", "127.0.0.1", "--port", "0", *args)

    def port():
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", procs.log("view"))
        return int(m.group(1)) if m else None

    port = wait_for(port, 60, "cdmp view to serve", show=lambda: procs.log("view"))
    # serving: its Zenoh and Foxglove server threads run, each at the view's niceness (a
    # Linux thread takes it from the thread that made it), below the control loop's
    nices = thread_nices(proc.pid)
    assert len(nices) >= 3 and set(nices.values()) == {max(view.NICE, os.nice(0))}, nices
    return port


def thread_nices(pid: int) -> dict[str, int]:
    """Each thread's niceness (``/proc/<pid>/task/<tid>/stat`` field 19), by ``name/tid``."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            head, rest = (task / "stat").read_text().rsplit(")", 1)
        except FileNotFoundError:  # a thread that just ended
            continue
        out[f"{head.split('(', 1)[1]}/{task.name}"] = int(rest.split()[16])
    return out


def ns_of(time_dict: dict) -> int:
    """A Foxglove time [ns]: ``{sec, nsec}`` (JSON) or ``{seconds, nanos}`` (protobuf)."""
    if "seconds" in time_dict:
        return time_dict["seconds"] * 1_000_000_000 + time_dict["nanos"]
    return time_dict["sec"] * 1_000_000_000 + time_dict["nsec"]


def compose(transforms: list[dict]) -> dict[str, pin.SE3]:
    """Each link's pose in the root from a FrameTransforms message (parent -> child)."""
    poses = {"base": pin.SE3.Identity()}
    pending = list(transforms)
    while pending:
        left = [t for t in pending if t["parent_frame_id"] not in poses]
        for t in pending:
            if t["parent_frame_id"] in poses:
                r, p = t["rotation"], t["translation"]
                rel = pin.SE3(pin.Quaternion(r["w"], r["x"], r["y"], r["z"]).toRotationMatrix(),
                              np.array([p["x"], p["y"], p["z"]]))
                poses[t["child_frame_id"]] = poses[t["parent_frame_id"]] * rel
        assert len(left) < len(pending), f"frames not reachable from base: {left}"
        pending = left
    return poses


def check_links(kin: Kinematics, transforms: list[dict], q: np.ndarray) -> float:
    """Every rigid link's pose from the transforms against FK of ``q``; the worst [m]."""
    poses = compose(transforms)
    worst = 0.0
    for link in RIGID:
        pos, quat = kin.fk(q, link)
        err = float(np.abs(poses[link].translation - pos).max())
        angle = float(np.linalg.norm(pin.log3(
            poses[link].rotation.T @ pin.Quaternion(*quat).toRotationMatrix())))
        assert err <= TOL_M and angle <= TOL_RAD, f"{link}: {err:.3g} m, {angle:.3g} rad"
        worst = max(worst, err)
    return worst


def check_pose(kin: Kinematics, pose: dict, q: np.ndarray) -> None:
    pos, quat = kin.fk(q)
    p, o = pose["position"], pose["orientation"]
    assert np.abs(np.array([p["x"], p["y"], p["z"]]) - pos).max() <= TOL_M
    assert abs(abs(np.dot([o["w"], o["x"], o["y"], o["z"]], quat)) - 1.0) <= 1e-12


def test_view_serves_link_transforms_that_match_fk_of_the_driver_state_they_are_stamped_with(
        procs, client, cell, kin):
    states = States(client)
    events: collections.deque[bytes] = collections.deque()
    client.subscribe(Keys().events, lambda s: events.append(s.payload.to_bytes()))
    port = start_view(procs)
    with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
        fox.subscribe(TOPICS.tf, TOPICS.tcp_commanded, TOPICS.description, TOPICS.joints,
                      TOPICS.log, TOPICS.obstacles)
        assert fox.subprotocol in SUBPROTOCOLS
        assert "assets" in fox.server_info["capabilities"]
        advertised = fox.topics()
        assert advertised[TOPICS.tf]["schemaName"] == "foxglove.FrameTransforms"
        assert advertised[TOPICS.tf]["encoding"] == "protobuf"  # the SDK's own schema
        assert advertised[TOPICS.log]["schemaName"] == "foxglove.Log"

        # the URDF: on its topic to the subscriber, and as the asset the layout names
        fox.collect(lambda r: any(m.topic == TOPICS.description for m in r), 60)
        urdf = mjcf_to_urdf(gripper=True)
        desc = next(m for m in fox.received if m.topic == TOPICS.description)
        assert desc.json()["data"] == urdf
        status, error, data = fox.fetch_asset(URDF_URI)
        assert (status, error, data.decode()) == (0, "", urdf)
        assert fox.fetch_asset("package://cdmp/none.urdf")[0] == 1

        for q_target in random_poses(N_POSES, seed=5):
            cell.sim.reset(q_target)  # the arm starts there (then goes where the generator
            start = len(fox.received)  # holds it: more configurations, all judged)

            def enough(received, start=start):
                return sum(m.topic == TOPICS.tf and states.lookup(
                    ns_of(fox.decode(m)["transforms"][0]["timestamp"])) is not None
                    for m in received[start:]) >= PER_POSE

            fox.collect(enough, 120)

        tf = [m for m in fox.received if m.topic == TOPICS.tf]
        paired = 0
        distinct: list[np.ndarray] = []
        for m in tf:
            transforms = fox.decode(m)["transforms"]
            stamps = {ns_of(t["timestamp"]) for t in transforms}
            assert len(stamps) == 1 and m.log_time_ns in stamps  # one state per message
            state = states.lookup(stamps.pop())
            if state is None:  # a state from before the test's own subscription
                continue
            assert len(transforms) == 12  # every joint of the URDF with the gripper
            check_links(kin, transforms, state.q)
            paired += 1
            if not any(np.abs(state.q - d).max() < 0.1 for d in distinct):
                distinct.append(state.q)
        assert paired >= N_POSES * PER_POSE and len(distinct) >= N_POSES
        for m in fox.received:
            if m.topic == TOPICS.tcp_commanded:
                pose = fox.decode(m)
                state = states.lookup(ns_of(pose["timestamp"]))
                if state is not None:
                    check_pose(kin, pose["pose"], state.q_cmd)
            elif m.topic == TOPICS.joints:
                j = m.json()
                state = states.lookup(ns_of(j["timestamp"]))
                if state is not None:
                    assert j["seq"] == state.seq and j["q"] == state.q.tolist()

        # the sim's obstacles and the bus's events reach the 3D scene and the log
        cell.sim.obstacle_add("viewbox", size=[0.05, 0.1, 0.15], pos=[1.5, 1.5, 0.15])
        fox.collect(lambda r: any(m.topic == TOPICS.obstacles and any(
            e["id"] == "obstacle/viewbox" for e in m.json()["entities"]) for m in r), 60)
        box = next(e for m in fox.received if m.topic == TOPICS.obstacles
                   for e in m.json()["entities"] if e["id"] == "obstacle/viewbox")
        assert box["cubes"][0]["size"] == {"x": 0.1, "y": 0.2, "z": 0.3}
        # the cell's own events (the resets') are in the log as the bus carried them
        fox.collect(lambda r: any(m.topic == TOPICS.log for m in r), 60)
        seen = {(e.source, f"{e.kind}: {e.message}" if e.message else e.kind, e.severity)
                for e in (decode(p, Event) for p in list(events))}
        level = {Severity.INFO: 2, Severity.WARNING: 3, Severity.ERROR: 4}
        logged = [m.json() for m in fox.received if m.topic == TOPICS.log]
        assert logged and all(any((e["name"], e["message"]) == (src, msg) and e["level"] ==
                                  level[sev] for src, msg, sev in seen) for e in logged), \
            (logged, seen)
        assert all(ns_of(e["timestamp"]) > 0 for e in logged)


def test_a_recording_holds_transforms_that_match_fk_and_replays_to_a_foxglove_client(
        procs, client, cell, kin, tmp_path):
    path = tmp_path / "run.mcap"
    rec = procs.start("telemetry", "telemetry", "--record", str(path), "--duration", "8")
    time.sleep(1.0)  # wall time only paces the resets; nothing is judged on it
    for q_target in random_poses(N_POSES, seed=11):
        cell.sim.reset(q_target)
        cell.wait_robot(0.5)
    assert rec.wait(120) == 0, procs.log("telemetry")

    data = read_mcap(path)
    states = {stamp_ns(body["stamp"]): body for _, body in data[Keys().driver_state]}
    tf = data[TOPICS.tf]
    distinct = []
    for _, body in tf:
        transforms = body["transforms"]
        stamp = ns_of(transforms[0]["timestamp"])
        assert all(ns_of(t["timestamp"]) == stamp for t in transforms)
        state = states[stamp]  # each one comes from a recorded state
        q = np.array(state["q"])
        check_links(kin, transforms, q)
        if not any(np.abs(q - d).max() < 0.1 for d in distinct):
            distinct.append(q)
    assert len(tf) >= N_POSES * PER_POSE and len(distinct) >= N_POSES
    # at least 30 Hz of robot time between resets (the robot clock restarts at each reset)
    times = [states[ns_of(b["transforms"][0]["timestamp"])]["robot_time"] for _, b in tf]
    runs, run = [], [times[0]]
    for t in times[1:]:
        if t < run[-1]:
            runs.append(run)
            run = []
        run.append(t)
    runs.append(run)
    for run in runs:
        if len(run) > 5:
            span = run[-1] - run[0]
            assert (len(run) - 1) / span >= 30.0 * 0.99, (len(run), span)
    assert data[TOPICS.description][0][1]["data"] == mjcf_to_urdf(gripper=True)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert schemas[TOPICS.tf].name == "foxglove.FrameTransforms"
    assert schemas[TOPICS.tf].encoding == "jsonschema"

    # served again: the client gets the recorded /tf messages, byte for byte, from the first
    # one on (the replay's clock starts at a client's first subscription, however late the
    # client connects after the server started)
    recorded = {ns_of(b["transforms"][0]["timestamp"]): b for _, b in tf}
    port = start_view(procs, "--replay", str(path), "--speed", "1")
    with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
        fox.subscribe(TOPICS.tf)
        fox.collect(lambda r: sum(m.topic == TOPICS.tf for m in r) >= 10, 60)
        bodies = [m.json() for m in fox.received if m.topic == TOPICS.tf]
        assert bodies[0] == tf[0][1]
        for body in bodies:
            assert recorded[ns_of(body["transforms"][0]["timestamp"])] == body


PLAN_TOL_M = 1e-3  # path ends vs goal, path start vs the run's start [m]
SWING = np.array([0.35, -0.25, 0.2, 0.3, -0.2, 0.25, 0.3])  # [rad]


def test_view_draws_the_planned_path_from_the_run_start_to_the_goal_and_follows_a_goal_change(
        procs, client, cell, kin, tmp_path):
    """A RUN's plan on /plan starts at the TCP of the run's start (FK of the setpoint it ran
    from) and ends at its goal; after a GOAL, a new plan ends at the new goal; the plan is
    deleted when the motion ends. The bus's GeneratorPlan says the same, and a recording
    (``cdmp telemetry --record``'s recorder) holds the same /plan messages; the driver's slow
    state copy carries a state every 20 ms of robot time, the same bytes."""
    keys = Keys()
    recorder = Recorder(tmp_path / "plan.mcap", scene=True)
    recorder.start(client)
    plans: collections.deque[bytes] = collections.deque()
    client.subscribe(keys.generator_plan, lambda s: plans.append(s.payload.to_bytes()))
    slow: collections.deque[bytes] = collections.deque()
    client.subscribe(keys.driver_state_slow, lambda s: slow.append(s.payload.to_bytes()))
    states = States(client)
    port = start_view(procs)
    with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
        fox.subscribe(TOPICS.plan, TOPICS.tf)
        fox.collect(lambda r: any(m.topic == TOPICS.tf for m in r), 60)
        q0 = np.array(cell.state().q_cmd)  # idle: the generator holds this setpoint
        t = np.linspace(0.0, 2.0, 1001)
        s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
        prim = fit(t, q0 + s[:, None] * SWING, n_kernels=30, groups={"joints": 7})
        cell.generator_control(GeneratorOp.LOAD, name="swing", primitive=prim.to_dict())
        cell.generator_control(GeneratorOp.RUN, name="swing", seq=41, tau=1.5)
        first = fox.collect(lambda r: any(m.topic == TOPICS.plan for m in r), 60)
        drawn = next(m.json() for m in first if m.topic == TOPICS.plan)
        entity = drawn["entities"][0]
        path = np.array([[p["x"], p["y"], p["z"]] for p in entity["lines"][0]["points"]])
        goal = entity["spheres"][0]["pose"]["position"]
        goal_tcp = kin.fk(q0 + SWING)[0]
        assert entity["id"] == "plan" and 2 <= len(path) <= 300
        assert np.linalg.norm(path[0] - kin.fk(q0)[0]) <= PLAN_TOL_M, (path[0], kin.fk(q0)[0])
        assert np.linalg.norm(path[-1] - goal_tcp) <= PLAN_TOL_M, (path[-1], goal_tcp)
        assert np.abs([goal["x"] - goal_tcp[0], goal["y"] - goal_tcp[1],
                       goal["z"] - goal_tcp[2]]).max() <= 1e-9
        # the path is the swing's: its farthest point from the chord is well off it
        assert np.linalg.norm(path - path[0], axis=1).max() >= 0.05

        cell.wait_robot(0.8)
        new_goal = q0 + 0.4 * SWING
        cell.generator_control(GeneratorOp.GOAL, goal=new_goal)
        start = len(fox.received)
        fox.collect(lambda r: sum(m.topic == TOPICS.plan for m in r[start:]) >= 1, 60)
        moved = next(m.json() for m in fox.received[start:] if m.topic == TOPICS.plan)
        line = moved["entities"][0]["lines"][0]["points"]
        end = np.array([line[-1][k] for k in "xyz"])
        new_tcp = kin.fk(new_goal)[0]
        assert np.linalg.norm(end - new_tcp) <= PLAN_TOL_M, (end, new_tcp)
        assert np.linalg.norm(end - goal_tcp) >= 0.05  # it did move
        assert np.linalg.norm(np.array([line[0][k] for k in "xyz"]) - path[0]) <= 1e-9

        cell.wait_generator(GeneratorState.DONE)
        start = len(fox.received)
        fox.collect(lambda r: any(m.topic == TOPICS.plan and m.json()["deletions"]
                                  for m in r[start:]), 60)

    recorder.close()
    recorded = [body for _, body in read_mcap(tmp_path / "plan.mcap")[TOPICS.plan]]
    shown = [m.json() for m in fox.received if m.topic == TOPICS.plan]
    assert [b["entities"] for b in recorded] == [b["entities"] for b in shown]
    assert recorded[-1]["deletions"][0]["id"] == "plan"
    got = [decode(p, GeneratorPlan) for p in list(plans)]
    assert [(p.reason, p.run_seq, p.primitive, p.space) for p in got] == [
        ("run", 41, "swing", "joint"), ("goal", 41, "swing", "joint")]
    assert got[0].tau == got[1].tau == 1.5 and np.allclose(got[1].goal, new_goal)
    assert np.linalg.norm(got[1].path_tcp.reshape(-1, 3)[-1] - new_tcp) <= PLAN_TOL_M

    seqs = []
    for payload in list(slow):
        state = decode(payload, DriverState)
        full = states.lookup(stamp_ns(state.stamp))
        if full is not None:
            assert encode(full) == payload
        seqs.append(state.seq)
    steps = np.diff(seqs)  # every 20 ms of the driver's clock (a state per 1 ms cycle), and
    # the driver's extra copies (lockstep heartbeats, the last holding state): 93cffd8
    assert len(seqs) > 20 and np.median(steps) == 20 and np.all(steps >= 0), steps
