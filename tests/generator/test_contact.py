"""The contact reaction (generator.contact): its parts, then the real MuJoCo iiwa and the real
generator machine in lockstep (tests/_lib/contact_cell.py) on seeded random contacts, judged on
the simulator's true force on the obstacle.

The cases are drawn here with their own seed (scripts/measure/contact.py draws others). What is
asserted is what any sound reaction must give, for both spaces and both retreat policies: the
contact above the threshold ends within 0.3 s, nothing is left pressing on the obstacle, the arm
ends clear of it, the setpoint never steps faster than the drivers accept; and against the
thesis's mechanism alone on the same case, the contact is shorter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from contact_cell import THRESHOLD, ContactCell, box_on_path, reach

from cdmp.errors import GeneratorError
from cdmp.protocol import GeneratorControl, GeneratorOp
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from drivers.mujoco.sim import IiwaSim
from generator.contact import ContactMonitor, ContactParams, Release

STEP_LIMIT = 1.5 * np.asarray(iiwa14.QD_MAX) * 1e-3  # what the driver guard accepts per 1 ms


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def q0():
    return IiwaSim.load().q.copy()


# ------------------------------------------------------------------ the parts
def _hand_beside(cell, tcp: np.ndarray, side) -> tuple[np.ndarray, np.ndarray]:
    """A 6 cm cube "hand" beside the TCP at ``tcp``: towards ``side`` (a unit vector) or, a
    ``np.random.Generator``, a random side from above or level (drawn again where the arm is
    in the way), at the nearest place 5-10 mm clear of the arm (the gripper); returns its
    centre [m] and the side."""
    cell.sim.add_obstacle("hand", shape="box", size=[0.03, 0.03, 0.03], pos=tcp)
    for _ in range(20):
        if isinstance(side, np.random.Generator):
            way = side.normal(size=3)
            way[2] = abs(way[2])
            way /= np.linalg.norm(way)
        else:
            way = side
        for gap in np.arange(0.06, 0.3, 0.005):
            start = tcp + way * gap
            cell.sim.move_obstacle("hand", start)
            if cell.sim.clearance("hand")[0] > 0.005:
                return start, way
        if not isinstance(side, np.random.Generator):
            break
    raise AssertionError("no place for the hand clear of the arm")


def _hold_yield():
    from generator.hold import HoldYield
    counts: dict = {}
    hold = HoldYield(5.0, ContactParams(), 7, 1000.0,
                     bump=lambda k: counts.__setitem__(k, counts.get(k, 0) + 1), events=[])
    return hold, counts


def _hold_ticks(hold, q_cmd, forces, away):
    for f in forces:
        hold.step(1e-3, q_cmd, q_cmd.copy(), float(f), away)  # (the arm follows exactly)


def test_a_hold_gives_way_under_the_threshold_only_after_a_push_and_only_so_far():
    """The level with nothing pushing (a 2 N bias and 0.3 N of noise) is learned; a 12 N push
    is given way to; a push that stops 1.5 N above the level is given way to further, but
    at most RELEASED_MAX; noise around the level alone moves nothing; a new hold (take_over)
    learns its level afresh, so a steady 3.5 N it starts with is no push (an earlier hold's
    yield had left it ready to give way to anything over its old level + 1 N)."""
    from generator.hold import RELEASED_MAX
    rng = np.random.default_rng(8)
    step = np.full(7, 0.01)  # [rad] each yield's move
    hold, counts = _hold_yield()
    q_cmd = np.zeros(7)
    hold.take_over(q_cmd, None)
    _hold_ticks(hold, q_cmd, 2.0 + rng.normal(0, 0.3, 600), lambda: step)
    assert hold.settled and abs(hold.base - 2.0) < 0.1 and not counts
    np.testing.assert_array_equal(q_cmd, 0.0)
    _hold_ticks(hold, q_cmd, [12.0] * 5, lambda: step)
    assert counts.get("hold_yields") == 1
    _hold_ticks(hold, q_cmd, [3.5] * 400, lambda: step)  # the push stopped, still pressing
    under = counts["hold_yields"] - 1
    moved = float(np.linalg.norm(q_cmd))
    assert 1 <= under <= math.ceil(RELEASED_MAX / np.linalg.norm(step)) + 1
    assert moved <= RELEASED_MAX + 2 * np.linalg.norm(step) + 1e-9
    _hold_ticks(hold, q_cmd, 2.0 + rng.normal(0, 0.3, 2000), lambda: step)  # quiet again
    assert counts["hold_yields"] == under + 1  # noise around the level: nothing
    _hold_ticks(hold, q_cmd, [12.0] * 5, lambda: step)  # a push, given way to...
    assert counts["hold_yields"] == under + 2
    hold.take_over(q_cmd, None)  # ...then at once a motion and a new hold, at 3.5 N
    before = q_cmd.copy()
    _hold_ticks(hold, q_cmd, [3.5] * 1000, lambda: step)
    assert counts["hold_yields"] == under + 2
    np.testing.assert_array_equal(q_cmd, before)


def test_the_monitor_fires_on_the_limit_on_the_impulse_and_on_nan():
    m = ContactMonitor(5.0, ContactParams(impulse_limit=0.01))
    assert m.limit == 7.5
    assert not any(m.step(0.001, 4.9) for _ in range(1000))  # under the threshold: never
    assert m.step(0.001, 7.6) and "over the limit" in m.why
    m = ContactMonitor(5.0, ContactParams(impulse_limit=0.01))
    fired = [m.step(0.001, 7.0) for _ in range(10)]  # 2 N over: 0.01 N s after 5 ms
    assert fired.index(True) == 4 and "impulse" in m.why
    m = ContactMonitor(5.0, ContactParams())
    m.step(0.001, 6.0)
    m.step(0.001, 4.0)  # the force fell under the threshold: the impulse starts again
    assert m.impulse == 0.0
    assert m.step(0.001, math.nan)


def test_a_disarmed_monitor_waits_for_the_contact_to_go():
    m = ContactMonitor(5.0, ContactParams())
    m.disarm()
    assert not any(m.step(0.001, 50.0) for _ in range(90))  # the same contact fading
    for _ in range(19):
        m.step(0.001, 1.0)
    assert not m.armed
    m.step(0.001, 1.0)  # 20 ms quiet
    assert m.armed and m.step(0.001, 8.0)


def test_a_second_contacts_release_is_scaled_as_a_whole_within_its_tcp_bounds(kin, q0):
    """A contact near the base (torque on joints 1-3 only, stiff joints): twice its deflection
    hardly moves the TCP, so the release is scaled up to SECOND_AWAY_TCP's minimum, as a
    whole (clipping each joint after scaling turned it, and moved the TCP 54 mm); a torque
    that moves the TCP under AWAY_FLOOR (noise) is not scaled up."""
    from generator.contact import AWAY_FLOOR, SECOND_AWAY_TCP, away_from_contact
    rng = np.random.default_rng(4)
    jac = kin.jacobian(q0)[:3]
    lo, hi = SECOND_AWAY_TCP
    for _ in range(50):
        tau = np.zeros(7)
        tau[:3] = rng.normal(0, 3.0, 3)
        k = np.full(7, rng.uniform(150.0, 3000.0))
        raw = 2.0 * tau / k
        out = away_from_contact(tau, k, 0.1, jac, np.zeros(7), tcp_min=lo, tcp_max=hi)
        tcp = float(np.linalg.norm(jac @ out))
        cos = float(out @ raw) / (np.linalg.norm(out) * np.linalg.norm(raw))
        assert cos > 1.0 - 1e-12 and np.abs(out).max() <= 0.1 + 1e-12
        assert tcp <= hi + 1e-12 and (tcp >= lo - 1e-12 or np.abs(out).max() >= 0.1 - 1e-12)
    tiny = np.zeros(7)
    tiny[0] = 1e-4
    out = away_from_contact(tiny, np.full(7, 3000.0), 0.1, jac, np.zeros(7), tcp_min=lo,
                            tcp_max=hi)
    assert np.linalg.norm(jac @ out) < AWAY_FLOOR


def test_a_contact_that_stays_after_the_reaction_is_a_collision_again():
    """Disarmed, a force that stays over the threshold for PERSIST_TIME (a hand following
    the retreating arm pressed 70 N on it for 2.3 s in bench contact) fires, a tick under
    the threshold taking a tick off; a falling force (a soft obstacle the retreat is
    leaving) does not, unless it stays over the threshold PERSIST_MAX in all, nor does any
    force while the runner settles (persist False)."""
    n = round(ContactMonitor.PERSIST_TIME / 0.001)
    m = ContactMonitor(5.0, ContactParams())
    m.disarm()
    first = next(k for k in range(300) if m.step(0.001, 6.0 if k != 50 else 4.0))
    assert n + 1 <= first <= n + 3, first
    assert "still over" in m.why
    m.disarm()
    assert not any(m.step(0.001, f) for f in np.linspace(30.0, 4.0, 180))
    # ...unless it falls so slowly that it stays over the threshold PERSIST_MAX in all
    m.disarm()
    first = next(i for i, f in enumerate(np.linspace(30.0, 5.5, 300)) if m.step(0.001, f))
    k = round(ContactMonitor.PERSIST_MAX / 0.001)
    assert k - 2 <= first <= k + 1 and "in all" in m.why
    m.disarm()
    assert not any(m.step(0.001, 6.0, persist=False) for _ in range(300))
    assert m.step(0.001, 6.0) is False  # (the window starts now)


@pytest.mark.parametrize("bad", [{"backoff": -1.0}, {"release_speed": 0.0},
                                 {"release_speed": 2.0}, {"impulse_limit": math.nan},
                                 {"speed": 1.0}, "yes"])
def test_bad_contact_options_are_refused_by_name(bad):
    with pytest.raises(GeneratorError):
        ContactParams.from_options(bad)


def test_contact_options_default_on_and_false_is_the_thesis_alone():
    assert ContactParams.from_options(None) == ContactParams()
    assert ContactParams.from_options(True) == ContactParams()
    assert ContactParams.from_options(False) is None
    assert ContactParams.from_options({"backoff": 0.5}).backoff == 0.5


def test_the_release_moves_onto_the_arm_at_the_joint_rate_then_guards_the_retreat():
    p = ContactParams(backoff=1.0, backoff_max=0.1)
    rel = Release(p, 7)
    q = np.zeros(7)
    q_cmd = np.array([0.06, -0.03, 0.0, 0.02, 0.0, 0.0, 0.0])  # the lead into the obstacle
    assert rel.start(q_cmd, q) == pytest.approx(np.linalg.norm(q_cmd))
    np.testing.assert_allclose(rel.target, -q_cmd)  # mirrored: as far behind the arm
    out, prev, cand = np.zeros(7), q_cmd.copy(), q_cmd.copy()
    while rel.releasing:
        rel.apply(0.001, cand, out)
        assert np.all(np.abs(out - prev) <= p.release_speed * iiwa14.QD_MAX * 1e-3 + 1e-12)
        prev = out.copy()
    np.testing.assert_allclose(out, -q_cmd)
    # the retreat's candidate moving further forward (towards the obstacle) is held back...
    rel.apply(0.001, cand + 0.01 * q_cmd, out)
    assert np.dot(out - rel.target, q_cmd) <= 1e-12
    # ...one moving back is followed, offset by what the release moved, each joint within its
    # top speed (the candidate jumped 30 mrad: the setpoint catches up at the joint rates)
    for _ in range(100):
        prev = out.copy()
        rel.apply(0.001, cand - 0.5 * q_cmd, out)
        assert np.all(np.abs(out - prev) <= iiwa14.QD_MAX * 1e-3 + 1e-12)
    np.testing.assert_allclose(out, -q_cmd - 0.5 * q_cmd, atol=1e-12)


def test_a_stopping_release_holds_the_released_setpoint():
    rel = Release(ContactParams(), 7)
    q_cmd = np.full(7, 0.01)
    rel.start(q_cmd, np.zeros(7), away=np.full(7, 0.02), stop=True)
    out = np.zeros(7)
    for _ in range(200):
        rel.apply(0.001, np.full(7, 5.0), out)  # whatever the retreat says
    np.testing.assert_allclose(out, np.full(7, 0.02))


# ------------------------------------------------------------------ on the simulated arm
def _cases(kin, q0, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    combos = [(s, r) for s in ("task", "joint") for r in ("phase", "retrace")]
    while len(out) < n:
        dq = rng.uniform(-1, 1, 7) * np.array([0.7, 0.4, 0.5, 0.5, 0.5, 0.5, 0.5])
        duration = float(rng.uniform(1.8, 3.0))
        prim, pos = reach(kin, q0, dq, duration)
        if not 0.3 <= np.linalg.norm(pos[-1] - pos[0]) <= 0.45:
            continue
        space, retreat = combos[len(out) % len(combos)]
        early = len(out) % 2 == 0
        out.append({"prim": prim, "pos": pos, "duration": duration, "space": space,
                    "retreat": retreat,
                    "fraction": float(rng.uniform(0.1, 0.3) if early else rng.uniform(0.7, 0.9)),
                    "half": float(rng.uniform(0.015, 0.04)),
                    "tc": None if rng.random() < 0.5 else float(rng.uniform(0.05, 0.3))})
    return out


def _run(kin, c, contact=True):
    cell = ContactCell(kin, c["prim"], space=c["space"],
                       options={"retreat": c["retreat"], "contact": contact})
    cell.sim.add_obstacle("box", shape="box", size=[c["half"]] * 3,
                          pos=box_on_path(c["pos"], c["fraction"], c["half"]),
                          time_constant=c["tc"])
    return cell.run(c["duration"] * 1.2 + 2.5, obstacle="box")


def test_unplanned_contacts_end_fast_leave_nothing_pressing_and_end_clear(kin, q0):
    for i, c in enumerate(_cases(kin, q0, 4, seed=91)):
        out = _run(kin, c)
        label = f"case {i} {c['space']}/{c['retreat']} at {c['fraction']:.2f}"
        assert out.force.max() > THRESHOLD, f"{label}: the path never met the box"
        assert out.contact_s < 0.3, label
        assert out.left < 1.0, label
        assert out.clearance >= 0.005, label
        assert out.end == "STOPPED", label
        steps = np.abs(np.diff(out.q_des, axis=0))
        assert np.all(steps <= STEP_LIMIT + 1e-9), f"{label}: a setpoint step the driver refuses"
        kinds = [k for k, _, _ in out.events]
        assert "contact_release" in kinds, label
        thesis = _run(kin, c, contact=False)
        assert thesis.contact_s > out.contact_s, label


def test_the_retreat_backs_out_along_the_path_it_came(kin, q0):
    c = _cases(kin, q0, 2, seed=5)[1]  # late on the path: far to go back
    for retreat in ("phase", "retrace"):
        out = _run(kin, {**c, "retreat": retreat})
        k_hit = int(np.argmax(out.force > 0.0))
        forward, back = out.tcp[:k_hit], out.tcp[k_hit:]
        far = back[np.argmax(np.linalg.norm(back - back[0], axis=1))]
        assert np.linalg.norm(far - back[0]) > 0.03, retreat  # it went back some way...
        # ...and every point of the way back lies near the way it came
        d = np.linalg.norm(back[:, None, :] - forward[None, ::10, :], axis=2).min(axis=1)
        assert d.max() < 0.03, retreat


@pytest.mark.parametrize("retreat", ["retrace", "phase"])
def test_a_second_contact_during_the_retreat_releases_and_stops(kin, q0, retreat):
    """...and holds there, giving way (the stopped hold); a HOLD then goes idle at once,
    without a step (the phase runner's speed ramp, frozen by the stopped hold, kept the
    generator STOPPED 'stopping' for good)."""
    c = _cases(kin, q0, 1, seed=13)[0]
    cell = ContactCell(kin, c["prim"], space="joint", options={
        "retreat": retreat, "contact": {"retreat_speed": 0.03}})  # a glide at >= 30 mm/s
    cell.sim.add_obstacle("box", shape="box", size=[c["half"]] * 3,
                          pos=box_on_path(c["pos"], c["fraction"], c["half"]))
    placed, tcp = [], []

    def behind(cell, k):  # once the first contact has gone, a box appears in the way back
        m = cell.machine
        tcp.append(cell.sim.tcp_pose[:3].copy())
        if placed or m.state.value != "RETREATING" or not m._react.monitor.armed or len(tcp) < 20:
            return
        way = tcp[-1] - tcp[-20]  # where the retreat is heading
        if np.linalg.norm(way) < 1e-3:
            return
        way /= np.linalg.norm(way)
        cell.sim.add_obstacle("wall", shape="box", size=[0.03, 0.03, 0.03], pos=tcp[-1] + way)
        for d in np.arange(0.05, 0.25, 0.005):  # the nearest place in the way, clear of the arm
            cell.sim.move_obstacle("wall", tcp[-1] + way * d)
            if cell.sim.clearance("wall")[0] > 0.01:
                break
        placed.append(k)

    out = cell.run(c["duration"] * 1.2 + 2.5, hook=behind)
    assert placed, "the retreat never started"
    rows = cell.sim.contact_log.since(0.0)
    wall = rows.forces["wall"]
    assert wall.max() > 2.0 * THRESHOLD, "the retreat never pressed on the second box"
    assert (wall > THRESHOLD).sum() * 1e-3 < 0.3
    assert cell.machine.counters.get("second_contacts") == 1
    assert out.end == "STOPPED"
    assert wall[-200:].mean() < 1.0
    last = cell.q_cmd.copy()
    cell.machine.handle(GeneratorControl(op=GeneratorOp.HOLD), cell.time)
    cell.step()
    assert cell.machine.state.value == "IDLE"
    assert np.all(np.abs(cell.q_cmd - last) <= STEP_LIMIT)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_push_hovering_at_the_threshold_in_noise_fires_a_hold_not_a_motion(seed):
    """A hold's monitor sums the force less the threshold (floored at 0); a motion's starts
    its impulse again at every tick under it: 5.2 N with 0.4 N of noise (under the threshold
    one tick in three) adds up in the first, never in the second."""
    rng = np.random.default_rng(seed)
    forces = 5.2 + rng.normal(0.0, 0.4, 2000)
    fired = {}
    for cumulative in (True, False):
        m = ContactMonitor(5.0, ContactParams(impulse_limit=0.01), cumulative=cumulative)
        fired[cumulative] = next((i for i, f in enumerate(forces) if m.step(1e-3, float(f))),
                                 None)
    assert fired[False] is None
    assert fired[True] is not None and fired[True] < 300  # 0.2 N over: ~50 ticks of mean
    m = ContactMonitor(5.0, ContactParams(impulse_limit=0.01), cumulative=True)
    for f in [6.0] * 5 + [4.0] * 3:  # 5 mN s over, then 3 mN s under: 2 mN s left
        m.step(1e-3, f)
    assert m.impulse == pytest.approx(0.002)
    for _ in range(10):
        m.step(1e-3, 0.0)
    assert m.impulse == 0.0


def test_a_hold_after_a_contact_gives_way_to_what_still_pushes_under_the_threshold():
    """A stopped motion's hold (take_over with ``contact``) gives way to a steady 3.5 N (under
    the threshold) as to what pushed it, at most RELEASED_MAX, and learns its level only once
    the force has been back near it for half a second; a plain hold takes 3.5 N for its level
    (test above)."""
    from generator.hold import CONTACT_LEVEL, RELEASED, RELEASED_MAX
    step = np.full(7, 0.01)
    hold, counts = _hold_yield()
    q_cmd = np.zeros(7)
    hold.take_over(q_cmd, None, contact=True)
    assert hold.after_contact and CONTACT_LEVEL + RELEASED < 3.5
    _hold_ticks(hold, q_cmd, [3.5] * 300, lambda: step)
    moved = float(np.linalg.norm(q_cmd))
    assert counts.get("hold_yields", 0) >= 2 and not hold.settled
    assert RELEASED_MAX - np.linalg.norm(step) <= moved <= RELEASED_MAX + 2 * np.linalg.norm(step)
    before = q_cmd.copy()
    _hold_ticks(hold, q_cmd, [3.5] * 1500, lambda: step)  # its share used: it holds...
    np.testing.assert_array_equal(q_cmd, before)
    assert hold.after_contact and not hold.settled  # ...and 3.5 N is still that push
    _hold_ticks(hold, q_cmd, [1.0] * 700, lambda: step)  # gone for half a second: a level
    np.testing.assert_array_equal(q_cmd, before)
    assert not hold.after_contact and hold.settled and hold.base == pytest.approx(1.0)
    # a plain hold at once after: a steady force it starts with is its level, nothing given
    # way to
    hold.take_over(q_cmd, None)
    n = counts["hold_yields"]
    _hold_ticks(hold, q_cmd, [3.5] * 1000, lambda: step)
    assert counts["hold_yields"] == n and not hold.after_contact


@pytest.mark.parametrize("seed", [0, 1])
def test_a_load_that_stays_at_the_threshold_does_not_walk_a_holding_arm(seed):
    """A steady 5 N (the threshold) with low-passed noise: the hold gives way, but a push
    given way to ends only once the force is back near its level, so the load earns no new
    HOLD_YIELD_MAX every half second (it walked 0.5-0.9 rad in 20 s)."""
    from generator.hold import HOLD_YIELD_MAX
    rng = np.random.default_rng(seed)
    white = rng.normal(0.0, 1.0, 20_000)
    noise = np.zeros_like(white)
    a = math.exp(-2 * math.pi * 10.0 * 1e-3)  # a 10 Hz low-pass, as the sensor model's
    for i in range(1, white.size):
        noise[i] = a * noise[i - 1] + (1 - a) * white[i]
    noise *= 0.25 / noise[1000:].std()
    step = np.full(7, 0.003)
    for contact in (False, True):
        hold, counts = _hold_yield()
        q_cmd = np.zeros(7)
        hold.take_over(q_cmd, None, contact=contact)
        _hold_ticks(hold, q_cmd, 1.0 + noise[:1000], lambda: step)  # the level first
        _hold_ticks(hold, q_cmd, 5.0 + noise[1000:], lambda: step)  # then the load, 19 s
        moved = float(np.linalg.norm(q_cmd))
        print(f"a 5 N load for 19 s (contact {contact}): the hold gave way {moved:.3f} rad in "
              f"{counts.get('hold_yields', 0)} yields")
        assert counts.get("hold_yields", 0) >= 1
        assert moved <= HOLD_YIELD_MAX + 2 * np.linalg.norm(step)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_hold_tares_the_load_of_what_it_grasped_and_still_gives_way_to_a_push(seed):
    """A hold that holds something (the gripper's ``grasped``) judges the TCP force less the
    force at its first tick: a seeded 12-20 N load from a seeded direction with the sensor's
    noise is no push (it gave way 0.3 rad to 16 N of the plug 5.8 pulls out); a 10 N push
    on top of it still is, and the same load untared is given way to, as it was."""
    from generator.hold import HOLD_YIELD_MAX
    rng = np.random.default_rng(seed)
    way = rng.normal(size=3)
    load = way / np.linalg.norm(way) * rng.uniform(12.0, 20.0)
    push = np.cross(load, rng.normal(size=3))
    push *= 10.0 / np.linalg.norm(push)
    noise = rng.normal(0.0, 0.25, (4000, 3))
    step = np.full(7, 0.003)
    out = {}
    for grasping in (True, False):
        hold, counts = _hold_yield()
        hold.set_grasping(grasping)
        q_cmd = np.zeros(7)
        hold.take_over(q_cmd, None)
        for k in range(4000):  # 3 s of the load, then 1 s with the push on top
            w = load + noise[k] + (push if k >= 3000 else 0.0)
            hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), lambda: step,
                      wrench=w)
            if k == 2999:
                out[grasping] = (counts.get("hold_yields", 0), float(np.linalg.norm(q_cmd)))
        out[grasping] += (counts.get("hold_yields", 0),)
        assert hold.tared is grasping
    print(f"load {np.linalg.norm(load):.1f} N (yields, moved [rad], yields with the push): "
          f"tared {out[True]}, untared {out[False]}")
    assert out[True][:2] == (0, 0.0) and out[True][2] >= 1  # the load held, the push given
    assert out[False][0] >= 1 and out[False][1] <= HOLD_YIELD_MAX + 2 * np.linalg.norm(step)


def test_a_grasp_while_holding_tares_again_and_a_hold_after_a_contact_does_not():
    """The gripper taking hold of something while the arm holds tares at the next tick;
    letting go ends the tare; a hold that follows a contact is never tared (what pushed it
    may push on)."""
    hold, counts = _hold_yield()
    q_cmd = np.zeros(7)
    hold.take_over(q_cmd, None)
    w = np.array([0.3, -0.2, 0.5])
    hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), wrench=w)
    assert not hold.tared
    hold.set_grasping(True)
    w = np.array([3.0, 2.0, -15.0])
    hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), wrench=w)
    assert hold.tared and np.array_equal(hold.tare, w)
    hold.step(1e-3, q_cmd, q_cmd.copy(), math.nan, wrench=np.full(3, math.nan))
    assert hold.tared and np.array_equal(hold.tare, w)  # a NaN tick does not tare
    hold.set_grasping(False)
    hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), wrench=w)
    assert not hold.tared
    hold.set_grasping(True)
    hold.take_over(q_cmd, None, contact=True)
    hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), wrench=w)
    assert not hold.tared


def test_no_tare_is_taken_of_a_contact_being_left_or_a_push_being_given_way_to():
    """A hold taking over a release still in flight (a STOP during a collision's retreat),
    or whose gripper grasps while it gives way to a push, takes no tare: the force then is
    the contact's, and tared it would read as a push once the contact has gone (the arm
    walked 0.3 rad with nothing pushing)."""
    step = np.full(7, 0.003)
    # a release in flight handed over: untared
    hold, counts = _hold_yield()
    hold.set_grasping(True)
    running = Release(ContactParams(), 7)
    q_cmd = np.zeros(7)
    running.start(q_cmd, q_cmd + 0.05, stop=True)
    assert running.releasing
    hold.take_over(q_cmd, running)
    w = np.array([8.0, 0.0, -16.0])
    for _ in range(50):
        hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(w)), lambda: step, wrench=w)
    assert not hold.tared
    # the gripper grasps while the hold gives way to a push: untared
    hold, counts = _hold_yield()
    q_cmd = np.zeros(7)
    hold.take_over(q_cmd, None)
    quiet = np.array([0.3, 0.0, 0.2])
    for _ in range(200):
        hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(quiet)), lambda: step,
                  wrench=quiet)
    push = np.array([0.0, 12.0, 0.0])
    for _ in range(30):
        hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(push)), lambda: step,
                  wrench=push)
        if hold.release.active:
            break
    assert hold.release.active and counts.get("hold_yields", 0) >= 1
    hold.set_grasping(True)
    for _ in range(50):
        hold.step(1e-3, q_cmd, q_cmd.copy(), float(np.linalg.norm(push)), lambda: step,
                  wrench=push)
    assert not hold.tared


def test_an_idle_arm_holding_a_payload_keeps_it_up_and_gives_way_to_a_push(kin, q0):
    """The real sim and generator: a 2 kg payload (the block, welded to the gripper, 19.6 N
    more on it) held in the idle hold, then a 15 N push on the TCP. Grasped, the hold's
    setpoint stays where it was (the arm's compliance alone lets it sag) and gives way to
    the push; the same load unexplained (pushed
    onto the TCP, nothing grasped) is given way to, as before."""
    c = _cases(kin, q0, 1, seed=3)[0]
    out = {}
    for grasp in (True, False):
        cell = ContactCell(kin, c["prim"], space="joint")
        for _ in range(200):
            cell.step()
        load = [0.0, 0.0, -19.6, 0.0, 0.0, 0.0]
        if grasp:  # the block at the TCP, welded there (untared, it stays on the table)
            m, d = cell.sim.model, cell.sim.data
            adr = m.jnt_qposadr[m.joint("block").id]
            d.qpos[adr:adr + 3] = cell.sim.tcp_pose[:3]
            d.qvel[m.jnt_dofadr[m.joint("block").id]:][:6] = 0.0
            import mujoco
            mujoco.mj_forward(m, d)
            cell.sim.grasp("block")
            cell.sim.apply_wrench("block", load)
        else:
            cell.sim.apply_wrench("tcp", load)
        for _ in range(500):  # the load settles on the hold
            cell.step()
        q_cmd0 = cell.q_cmd.copy()
        yields0 = cell.machine.counters.get("hold_yields", 0)
        for _ in range(3000):
            cell.step()
        walked = float(np.linalg.norm(cell.q_cmd - q_cmd0))  # the hold's setpoint [rad]
        yields1 = cell.machine.counters.get("hold_yields", 0)
        cell.sim.apply_wrench("tcp", [0.0, 15.0, 0.0, 0.0, 0.0, 0.0], duration=0.5)
        for _ in range(800):
            cell.step()
        out[grasp] = (yields0, yields1, cell.machine.counters.get("hold_yields", 0), walked)
    print(f"payload held (yields settling, after 3 s, after the push; the setpoint moved "
          f"over the 3 s [rad]): grasped {out[True]}, unexplained {out[False]}")
    y0, y1, y2, walked = out[True]
    assert y0 == y1 == 0 and walked == 0.0 and y2 > y1
    assert out[False][1] + out[False][0] >= 1  # untared, the load itself is given way to


def test_a_holding_arm_gives_way_to_an_obstacle_moving_into_it(kin, q0):
    t, rest = [], {}
    for hold_contact in (True, False):
        c = _cases(kin, q0, 1, seed=3)[0]
        cell = ContactCell(kin, c["prim"], space="joint")
        if not hold_contact:
            from generator.machine import GeneratorMachine
            cell.machine = GeneratorMachine(kinematics=kin, hold_contact=None)
            cell.machine.on_state(cell._state(), cell.time)
            cell.machine.tick(0.0, cell.time)
        tcp = cell.sim.tcp_pose[:3].copy()
        start, side = _hand_beside(cell, tcp, np.array([0.0, 1.0, 0.0]))
        force = []
        for k in range(1500):  # the box moves 4 cm into the arm at 5 cm/s, then stays
            cell.sim.move_obstacle("hand", start - side * min(k, 800) * 0.05e-3)
            cell.step()
        force = cell.sim.contact_log.since(0.0).forces["hand"]
        t.append(float((force > THRESHOLD).sum()) * 1e-3)
        rest[hold_contact] = float(force[-200:].mean())
        if hold_contact:
            assert cell.machine.counters.get("hold_yields", 0) >= 1
            assert any(k == "contact_yield" for k, _, _ in cell.machine.events)
    assert rest[False] > THRESHOLD  # held stiffly, the arm presses back...
    print(f"moving box: above threshold {t[0]:.3f} s yielding, {t[1]:.3f} s stiff; left "
          f"{rest[True]:.2f} N yielding, {rest[False]:.2f} N stiff")
    # ...giving way, it does not, and it goes on giving way to a push that stopped under the
    # threshold until it is left (generator.contact.RELEASED: 4.2 N was left pressing)
    assert t[0] < 0.3 and rest[True] < 1.0


@pytest.mark.parametrize("space", ["joint", "task"])
@pytest.mark.parametrize("retreat", ["phase", "retrace"])
def test_a_stopped_arm_gives_way_to_an_obstacle_moving_into_it_after_its_retreat(
        kin, q0, retreat, space):
    """After a collision's retreat the generator is STOPPED, holding where the retreat
    ended, until the supervisor runs the step again: a hand that then moves into the arm
    (bench contact's ``hand`` case: it came on after the retreat) is given way to, as when
    idle; the runner's stiff hold pressed 44 N back at it for good (the thesis's mechanism
    alone still holds stiffly). The box comes from a random side, seeded."""
    c = _cases(kin, q0, 1, seed=17)[0]
    rng = np.random.default_rng([("phase", "retrace").index(retreat),
                                 ("joint", "task").index(space)])
    out = {}
    for contact in (True, False):
        cell = ContactCell(kin, c["prim"], space=space,
                           options={"retreat": retreat, "contact": contact})
        cell.sim.add_obstacle("box", shape="box", size=[c["half"]] * 3,
                              pos=box_on_path(c["pos"], 0.5, c["half"]))
        first = cell.run(c["duration"] * 1.2 + 2.5, obstacle="box")
        assert first.end == "STOPPED" and first.counters.get("releases", 0) == int(contact)
        cell.sim.remove_obstacle("box")
        for _ in range(300):  # the hold settles on
            cell.step()
        tcp = cell.sim.tcp_pose[:3].copy()
        start, side = _hand_beside(cell, tcp, rng)
        t0 = cell.time
        for k in range(1500):  # 5 cm/s for 4 cm into the arm, then it stays
            cell.sim.move_obstacle("hand", start - side * min(k, 800) * 0.05e-3)
            cell.step()
        f = cell.sim.contact_log.since(t0).forces["hand"]
        out[contact] = (float((f > THRESHOLD).sum()) * 1e-3, float(f[-200:].mean()),
                        cell.machine.state.value, cell.machine.counters.get("hold_yields", 0))
    print(f"{retreat}/{space}: after the retreat (contact time, left, end, yields) giving "
          f"way {out[True]}, thesis alone {out[False]}")
    t, left, end, yields = out[True]
    assert out[False][3] == 0 and out[False][1] > max(2.0, left + 1.0)  # stiff: presses on
    assert end == "STOPPED" and yields >= 1  # (still the stopped motion: resume re-runs)
    assert t < 0.3 and left < 1.0


@pytest.mark.parametrize("op", ["FOLLOW", "HOLD", "STOP"])
def test_an_operation_during_a_stopped_holds_yield_takes_over_without_a_step(kin, q0, op):
    """A yield of the stopped hold in flight (a hand pushing after the retreat), then hand
    guidance, a HOLD or a STOP, then a HOLD: the setpoint never steps faster than the driver
    accepts, and the generator ends idle (a yield left active resumed from where the earlier
    hold had been once hand guidance ended)."""
    c = _cases(kin, q0, 1, seed=17)[0]
    cell = ContactCell(kin, c["prim"], space="joint", options={"retreat": "retrace"})
    cell.sim.add_obstacle("box", shape="box", size=[c["half"]] * 3,
                          pos=box_on_path(c["pos"], 0.5, c["half"]))
    assert cell.run(c["duration"] * 1.2 + 2.5, obstacle="box").end == "STOPPED"
    cell.sim.remove_obstacle("box")
    tcp = cell.sim.tcp_pose[:3].copy()
    start, side = _hand_beside(cell, tcp, np.random.default_rng([1, 0]))
    hold = cell.machine._hold
    sent, done = [cell.q_cmd.copy()], None
    for k in range(3000):
        if done is None or k < done + 500:
            cell.sim.move_obstacle("hand", start - side * min(k, 800) * 0.05e-3)
        if done is None and hold.release.active and hold.release.releasing:
            cell.machine.handle(GeneratorControl(op=GeneratorOp[op]), cell.time)
            done = k
        if done is not None and k == done + 500:
            cell.sim.remove_obstacle("hand")
            cell.machine.handle(GeneratorControl(op=GeneratorOp.HOLD), cell.time)
        cell.step()
        sent.append(cell.q_cmd.copy())
    assert done is not None, "no yield of the stopped hold"
    steps = np.abs(np.diff(np.array(sent), axis=0))
    assert np.all(steps <= STEP_LIMIT), steps.max(axis=0) / STEP_LIMIT
    assert cell.machine.state.value == "IDLE"


def test_a_step_with_planned_contact_takes_its_force_limit(kin, q0):
    """A 6.5 N drag on the TCP for 0.15 s near the goal (a planned contact: pulling something
    through), too short for the thesis's law to call a collision: the default trigger (its
    impulse above 5 N) fires the reaction; a step's ``force_limit`` of 30 N lets it run as the
    thesis's law alone does."""
    c = _cases(kin, q0, 1, seed=21)[0]
    way = c["pos"][-1] - c["pos"][0]
    drag = np.concatenate([-6.5 * way / np.linalg.norm(way), np.zeros(3)])
    k_drag = int(c["duration"] * 900)  # near the goal, slow: the lag is small

    def pull(cell, k):
        if k == k_drag:
            cell.sim.apply_wrench("tcp", drag, duration=0.15)

    ends = {}
    for name, contact in (("thesis", False), ("default", True),
                          ("planned", {"force_limit": 30.0})):
        cell = ContactCell(kin, c["prim"], space="task", options={"contact": contact})
        out = cell.run(c["duration"] * 1.5 + 1.0, hook=pull)
        ends[name] = (out.end, out.counters.get("releases", 0))
    assert ends["thesis"] == ("DONE", 0)
    assert ends["default"] == ("STOPPED", 1)
    assert ends["planned"] == ("DONE", 0)
