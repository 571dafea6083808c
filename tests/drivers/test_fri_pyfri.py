"""The real transport's glue to ``pyfri``, against a stand-in module (the KUKA SDK cannot exist
here): the stand-in has the bindings' surface (``LBRClient`` with the four callbacks,
``robotState()`` getters returning float32 arrays, ``robotCommand()``, ``ClientApplication``
``connect/step/disconnect``, pybind-style enums with names) and runs the fake robot's core
behind it, as the SDK would run the UDP link.
"""

from __future__ import annotations

import enum
import sys
import types

import numpy as np
import pytest

from cdmp.errors import DriverError
from drivers.contract import HOLD_DAMPING, HOLD_STIFFNESS, Setpoint
from drivers.fri.driver import FriBackend, FriConfig
from drivers.fri.fake_controller import FakeRobot
from drivers.fri.session import ClientCommandMode, Command, CommandSource, SessionState
from drivers.fri.transport import import_pyfri


def _names(name: str, members: list[str]) -> type[enum.Enum]:
    return enum.Enum(name, [(m, i) for i, m in enumerate(members)])


def make_pyfri(robot: FakeRobot, *, fri2: bool = False) -> types.ModuleType:
    m = types.ModuleType("pyfri")
    m.ESessionState = _names("ESessionState", [s.name for s in SessionState])
    m.EConnectionQuality = _names("EConnectionQuality", ["POOR", "FAIR", "GOOD", "EXCELLENT"])
    m.ESafetyState = _names("ESafetyState", ["NORMAL_OPERATION", "SAFETY_STOP_LEVEL_0",
                                             "SAFETY_STOP_LEVEL_1", "SAFETY_STOP_LEVEL_2"])
    m.EOperationMode = _names("EOperationMode", ["TEST_MODE_1", "TEST_MODE_2",
                                                 "AUTOMATIC_MODE"])
    m.EDriveState = _names("EDriveState", ["OFF", "TRANSITIONING", "ACTIVE"])
    m.EControlMode = _names("EControlMode", ["POSITION_CONTROL_MODE", "CART_IMP_CONTROL_MODE",
                                             "JOINT_IMP_CONTROL_MODE", "NO_CONTROL"])
    # FRI 2.x numbers and spells the command modes differently: converted by name
    m.EClientCommandMode = _names("EClientCommandMode", (
        ["NO_COMMAND_MODE", "JOINT_POSITION", "CARTESIAN_POSE", "WRENCH", "TORQUE"] if fri2
        else ["NO_COMMAND_MODE", "POSITION", "WRENCH", "TORQUE"]))

    class LBRState:
        def __init__(self, msg):
            self.msg = msg

        def _e(self, kind, value):
            name = value.name
            if kind is m.EClientCommandMode and fri2 and name == "POSITION":
                name = "JOINT_POSITION"
            return kind[name]

        def getSessionState(self):  # noqa: N802 - the SDK's names
            return self._e(m.ESessionState, self.msg.session)

        def getConnectionQuality(self):  # noqa: N802
            return self._e(m.EConnectionQuality, self.msg.quality)

        def getSafetyState(self):  # noqa: N802
            return self._e(m.ESafetyState, self.msg.safety)

        def getOperationMode(self):  # noqa: N802
            return self._e(m.EOperationMode, self.msg.operation_mode)

        def getDriveState(self):  # noqa: N802
            return self._e(m.EDriveState, self.msg.drive)

        def getControlMode(self):  # noqa: N802
            return self._e(m.EControlMode, self.msg.control_mode)

        def getClientCommandMode(self):  # noqa: N802
            return self._e(m.EClientCommandMode, self.msg.command_mode)

        def getSampleTime(self):  # noqa: N802
            return self.msg.sample_time

        def getTimestampSec(self):  # noqa: N802
            return int(self.msg.time)

        def getTimestampNanoSec(self):  # noqa: N802
            return round((self.msg.time - int(self.msg.time)) * 1e9)

        def getTrackingPerformance(self):  # noqa: N802
            return self.msg.tracking

        def getMeasuredJointPosition(self):  # noqa: N802
            return self.msg.q.astype(np.float32)

        def getIpoJointPosition(self):  # noqa: N802
            return self.msg.q_ipo.astype(np.float32)

        def getMeasuredTorque(self):  # noqa: N802
            return self.msg.tau_measured.astype(np.float32)

        def getCommandedTorque(self):  # noqa: N802
            return self.msg.tau_commanded.astype(np.float32)

        def getExternalTorque(self):  # noqa: N802
            return self.msg.tau_ext.astype(np.float32)

    class LBRCommand:
        def __init__(self):
            self.q = None
            self.tau = None

        def setJointPosition(self, values):  # noqa: N802
            assert np.asarray(values).shape == (7,)
            self.q = np.asarray(values)

        def setTorque(self, values):  # noqa: N802
            self.tau = np.asarray(values)

    class LBRClient:
        def __init__(self):
            self._state = None
            self._command = LBRCommand()

        def robotState(self):  # noqa: N802
            return self._state

        def robotCommand(self):  # noqa: N802
            return self._command

    class ClientApplication:
        def __init__(self, client):
            self.client = client
            self.connected = None
            self.pending = []
            self.sent: list[np.ndarray] = []
            self.seq = 0

        def connect(self, port, host=None):
            self.connected = (port, host)
            return True

        def step(self):
            msg = robot.cycle(self.pending)
            self.pending = []
            if msg is None:
                return False
            c = self.client
            old = c._state.msg.session if c._state is not None else SessionState.IDLE
            c._state = LBRState(msg)
            c._command = LBRCommand()
            if msg.session is not old:
                c.onStateChange(old, msg.session)
            if msg.session is SessionState.COMMANDING_ACTIVE:
                c.command()
            elif msg.session is SessionState.COMMANDING_WAIT:
                c.waitForCommand()
            else:
                c.monitor()
            self.seq += 1
            q = c._command.q
            source = CommandSource.NONE if q is None else CommandSource.SETPOINT
            if q is not None:
                self.sent.append(q)
            self.pending.append((Command(self.seq, msg.seq, source,
                                         None if q is None else q.astype(float),
                                         None if c._command.tau is None
                                         else c._command.tau.astype(float)), 0.0))
            return True

        def disconnect(self):
            self.connected = None

    m.LBRClient = LBRClient
    m.ClientApplication = ClientApplication
    return m


def sp(q, tau=None) -> Setpoint:
    return Setpoint(np.array(q, float), HOLD_STIFFNESS, HOLD_DAMPING, tau)


@pytest.fixture(scope="module")
def robot_factory():
    from drivers.fri.sunrise import FakeRobotConfig

    return lambda **kw: FakeRobot(FakeRobotConfig(**kw))


@pytest.mark.parametrize("fri2", [False, True])
def test_pyfri_backend_commands_through_the_sdk_callbacks(monkeypatch, robot_factory, fri2):
    robot = robot_factory()
    fake_pyfri = make_pyfri(robot, fri2=fri2)
    monkeypatch.setitem(sys.modules, "pyfri", fake_pyfri)
    backend = FriBackend(FriConfig(transport="pyfri", port=30205, host="172.31.1.147"))
    m = backend.open()
    app = backend.transport._app
    assert app.connected == (30205, "172.31.1.147")
    assert backend.last.session is SessionState.COMMANDING_ACTIVE and backend.fault() == ""
    # COMMANDING_WAIT answers were the IPO position, as float32
    assert app.sent and all(q.dtype == np.float32 for q in app.sent)
    q0 = m.q.copy()
    goal = q0 + np.array([0, 0, 0, 0, 0, 0.05, 0])
    for i in range(400):
        m = backend.cycle(sp(q0 + (goal - q0) * min(1.0, i / 100)))
    np.testing.assert_allclose(m.q, goal, atol=2e-3)
    np.testing.assert_allclose(app.sent[-1], goal, atol=1e-6)  # float32 on the way
    robot.script("degrade", {"quality": "FAIR"})
    backend.cycle(sp(goal))
    assert "quality FAIR" in backend.fault()
    backend.close()
    assert app.connected is None


def test_pyfri_torque_mode_sends_positions_and_torques(monkeypatch, robot_factory):
    robot = robot_factory(command_mode=ClientCommandMode.TORQUE)
    monkeypatch.setitem(sys.modules, "pyfri", make_pyfri(robot))
    backend = FriBackend(FriConfig(transport="pyfri", command_mode="TORQUE"))
    m = backend.open()
    tau = np.array([0, 0, 0, 0, 0, 0, 0.5])
    for _ in range(5):
        backend.cycle(sp(m.q, tau))
    np.testing.assert_allclose(robot._tau_client, tau, atol=1e-6)
    backend.close()


def test_a_callback_error_is_reported_not_swallowed(monkeypatch, robot_factory):
    robot = robot_factory()
    monkeypatch.setitem(sys.modules, "pyfri", make_pyfri(robot))
    backend = FriBackend(FriConfig(transport="pyfri"))
    backend.open()

    def boom(msg):
        raise RuntimeError("boom")

    with pytest.raises(DriverError, match="callback failed: boom"):
        backend.transport.exchange(boom, 1.0)
    backend.close()


def test_pyfri_without_the_bindings_surface_is_refused(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyfri", types.ModuleType("pyfri"))
    with pytest.raises(DriverError, match="lacks") as e:
        import_pyfri()
    assert "LBRClient" in e.value.value and "ClientApplication" in e.value.value
