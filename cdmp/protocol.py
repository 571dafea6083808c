"""The bus protocol: every key expression and every message type of compliant-dmp.

Every process imports this module; nothing else spells a key expression or a wire field.

Wire format: a msgpack map ``{"_t": <type tag>, "_v": <schema version>, <field>: <value>...}``.
Numpy arrays travel as ``[shape, raw little-endian float64 bytes]``; enums by name; nested
free-form data (a primitive's dict, a task) as plain msgpack maps. Decoding is strict: a wrong
type, shape, dtype, a NaN or inf, a value out of its range, an unknown field, an unknown or newer
schema version, truncated or garbage bytes all raise :class:`~cdmp.errors.ProtocolError` with a
message that says which field of which message was wrong. Never pickle.

Example::

    keys = Keys("iiwa")
    payload = encode(JointCommand(seq=1, stamp=time.time(), q_des=q, stiffness=k,
                                  damping_ratio=d))
    cmd = decode(payload, JointCommand)
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from cdmp.errors import ProtocolError

__all__ = [
    "SCHEMA_VERSION",
    "MIN_SCHEMA_VERSION",
    "N_JOINTS",
    "MAX_PAYLOAD_BYTES",
    "Keys",
    "DriverStatus",
    "ClockMode",
    "GeneratorOp",
    "GeneratorState",
    "Mode",
    "Severity",
    "DriverState",
    "JointCommand",
    "GeneratorControl",
    "GeneratorStatus",
    "GeneratorTelemetry",
    "SupervisorRequest",
    "SupervisorStatus",
    "LibraryRequest",
    "SimRequest",
    "Reply",
    "Event",
    "ProcessStats",
    "MESSAGE_TYPES",
    "encode",
    "decode",
    "decode_any",
]

SCHEMA_VERSION = 1
"""Schema version written into every message."""
MIN_SCHEMA_VERSION = 1
"""Oldest schema version this code still decodes."""
N_JOINTS = 7
MAX_PAYLOAD_BYTES = 32 * 1024 * 1024
"""Payloads larger than this are refused before msgpack sees them [bytes]."""
_MAX_ARRAY_ELEMENTS = 4_000_000
_MAX_TEXT = 4096
_MAX_MAP_ITEMS = 256
_MAX_NEST_DEPTH = 16


# --------------------------------------------------------------------------------------------
# Key expressions


_NAMESPACE_RE = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
_SEGMENT_RE = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Keys:
    """Every key expression of the system under one robot namespace.

    Args:
        ns: robot namespace (default ``"iiwa"``); letters, digits, ``_``, ``-`` and ``/``
            separators; no wildcards, so two robots on one bus never see each other.

    Raises:
        ProtocolError: the namespace is not a valid plain key expression.
    """

    ns: str = "iiwa"

    def __post_init__(self) -> None:
        if not isinstance(self.ns, str) or not _NAMESPACE_RE.match(self.ns):
            raise ProtocolError(
                f"invalid robot namespace {self.ns!r}: use letters, digits, '_', '-' and '/'",
                value=self.ns,
            )

    # driver
    @property
    def driver_state(self) -> str:
        """DriverState, published every robot cycle."""
        return f"{self.ns}/driver/state"

    @property
    def driver_command(self) -> str:
        """JointCommand, published every generator tick."""
        return f"{self.ns}/driver/command"

    def driver(self, op: str) -> str:
        """Driver queryable (``gripper``: open / close / grasp; ``clear_fault``)."""
        if op in ("state", "command"):
            raise ProtocolError(f"{op!r} is a topic, not a driver operation", value=op)
        return f"{self.ns}/driver/{_segment(op)}"

    # generator
    @property
    def generator_status(self) -> str:
        return f"{self.ns}/generator/status"

    @property
    def generator_control(self) -> str:
        """Queryable: GeneratorControl requests."""
        return f"{self.ns}/generator/control"

    # supervisor
    @property
    def supervisor_status(self) -> str:
        return f"{self.ns}/supervisor/status"

    @property
    def supervisor_events(self) -> str:
        """The supervisor's events (every process publishes under ``<ns>/events/``)."""
        return self.events_of("supervisor")

    def supervisor(self, op: str) -> str:
        """Queryable for one supervisor operation (``mode``, ``teach``, ``run``...)."""
        return f"{self.ns}/supervisor/{_segment(op)}"

    # library
    def library(self, op: str) -> str:
        """Queryable for one library operation (``list``, ``get``, ``put``, ``delete``)."""
        return f"{self.ns}/library/{_segment(op)}"

    # sim-only control surface
    def sim(self, op: str) -> str:
        """Sim-only queryable (``wrench``, ``obstacle``, ``reset``, ``snapshot``)."""
        return f"{self.ns}/sim/{_segment(op)}"

    @property
    def sim_all(self) -> str:
        return f"{self.ns}/sim/**"

    # telemetry and liveliness
    def telemetry(self, process: str) -> str:
        """Lower-rate telemetry of one process (may drop under congestion)."""
        return f"{self.ns}/telemetry/{_segment(process)}"

    @property
    def telemetry_all(self) -> str:
        return f"{self.ns}/telemetry/*"

    @property
    def events(self) -> str:
        """Events from every process (``<ns>/events/<process>``)."""
        return f"{self.ns}/events/*"

    def events_of(self, process: str) -> str:
        return f"{self.ns}/events/{_segment(process)}"

    def alive(self, process: str) -> str:
        """Liveliness token of one process."""
        return f"{self.ns}/alive/{_segment(process)}"

    @property
    def alive_all(self) -> str:
        return f"{self.ns}/alive/*"

    @property
    def everything(self) -> str:
        return f"{self.ns}/**"

    def process_of_alive_key(self, key: str) -> str:
        """The process name in a liveliness key of this namespace."""
        prefix = f"{self.ns}/alive/"
        if not key.startswith(prefix):
            raise ProtocolError(f"{key!r} is not a liveliness key of {self.ns!r}", value=key)
        return key[len(prefix) :]


def _segment(name: str) -> str:
    if not isinstance(name, str) or not _SEGMENT_RE.match(name):
        raise ProtocolError(f"invalid key segment {name!r}", value=name)
    return name


# --------------------------------------------------------------------------------------------
# Enums


class DriverStatus(enum.Enum):
    IDLE = "IDLE"  # no command received yet: holding the start pose
    COMMANDING = "COMMANDING"  # following fresh commands
    HOLD = "HOLD"  # watchdog or guard: holding the measured pose
    FAULT = "FAULT"  # cannot command (FRI session lost, model error)


class ClockMode(enum.Enum):
    REALTIME = "REALTIME"
    LOCKSTEP = "LOCKSTEP"


class GeneratorOp(enum.Enum):
    LOAD = "LOAD"
    RUN = "RUN"
    PAUSE = "PAUSE"
    RESUME = "RESUME"
    GOAL = "GOAL"
    RETREAT = "RETREAT"
    STOP = "STOP"
    HOLD = "HOLD"  # follow a fixed hold setpoint with given impedance (no primitive)
    FOLLOW = "FOLLOW"  # hand guidance: setpoint follows the measured pose
    STATUS = "STATUS"


class GeneratorState(enum.Enum):
    IDLE = "IDLE"  # holding at the measured pose
    FOLLOW = "FOLLOW"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    COLLIDED = "COLLIDED"
    RETREATING = "RETREATING"
    STOPPED = "STOPPED"
    DONE = "DONE"
    NO_DRIVER = "NO_DRIVER"


class Mode(enum.Enum):
    IDLE = "IDLE"
    HAND_GUIDANCE = "HAND_GUIDANCE"
    ROBOT_GUIDANCE = "ROBOT_GUIDANCE"
    AUTONOMOUS = "AUTONOMOUS"
    HOLD = "HOLD"
    RETREAT = "RETREAT"
    FAULT = "FAULT"


class Severity(enum.Enum):
    INFO = "INFO"
    WARNING = "WARNING"
    ERROR = "ERROR"


# --------------------------------------------------------------------------------------------
# Field specifications


@dataclass(frozen=True)
class _Spec:
    kind: str  # float, int, bool, str, array, enum, map, list_str
    optional: bool = False
    lo: float | None = None
    hi: float | None = None
    shape: tuple[int | None, ...] | None = None  # None entries: any size along that axis
    enum_type: type[enum.Enum] | None = None
    max_len: int = _MAX_TEXT


def _f(spec: _Spec, default: Any = dataclasses.MISSING) -> Any:
    if default is dataclasses.MISSING:
        return field(metadata={"spec": spec})
    return field(default=default, metadata={"spec": spec})


def num(*, lo: float | None = None, hi: float | None = None, default: Any = dataclasses.MISSING):
    return _f(_Spec("float", lo=lo, hi=hi), default)


def integer(*, lo: int | None = 0, hi: int | None = None, default: Any = dataclasses.MISSING):
    return _f(_Spec("int", lo=lo, hi=hi), default)


def flag(*, default: Any = dataclasses.MISSING):
    return _f(_Spec("bool"), default)


def text(*, max_len: int = 256, default: Any = dataclasses.MISSING):
    return _f(_Spec("str", max_len=max_len), default)


def arr(
    *shape: int | None,
    lo: float | None = None,
    hi: float | None = None,
    optional: bool = False,
    default: Any = dataclasses.MISSING,
):
    if optional and default is dataclasses.MISSING:
        default = None
    return _f(_Spec("array", optional=optional, lo=lo, hi=hi, shape=tuple(shape)), default)


def choice(enum_type: type[enum.Enum], *, default: Any = dataclasses.MISSING):
    return _f(_Spec("enum", enum_type=enum_type), default)


def mapping(*, optional: bool = True):
    return _f(_Spec("map", optional=optional), None if optional else dataclasses.MISSING)


def counters():
    return field(default_factory=dict, metadata={"spec": _Spec("counters")})


# --------------------------------------------------------------------------------------------
# Messages

_JOINT_RANGE = 2.0 * math.pi  # protocol-level sanity bound on any joint angle [rad]


class _Message:
    """Base of every message type: a type tag, a schema version, ``seq`` and ``stamp``."""

    TAG: ClassVar[str]
    _SPECS: ClassVar[tuple[tuple[str, _Spec], ...]]
    _NAMES: ClassVar[frozenset[str]]
    _REQUIRED: ClassVar[frozenset[str]]


@dataclass(frozen=True, slots=True)
class DriverState(_Message):
    """Measured robot state, published by the driver every robot cycle.

    Frames: ``wrench_tcp`` is force [N] then torque [N m] at the TCP, world-aligned;
    ``tcp_pose`` is position [m] then unit quaternion (w, x, y, z) in the world frame.
    """

    TAG: ClassVar[str] = "DriverState"
    seq: int = integer()
    stamp: float = num(lo=0.0)  # wall time of the sample [s since epoch]
    robot_time: float = num(lo=0.0)  # robot clock [s]
    q: np.ndarray = arr(N_JOINTS, lo=-_JOINT_RANGE, hi=_JOINT_RANGE)  # [rad]
    qd: np.ndarray = arr(N_JOINTS, lo=-50.0, hi=50.0)  # [rad/s]
    tau_measured: np.ndarray = arr(N_JOINTS, lo=-5000.0, hi=5000.0)  # [N m]
    tau_ext: np.ndarray = arr(N_JOINTS, lo=-5000.0, hi=5000.0)  # [N m]
    wrench_tcp: np.ndarray = arr(6, lo=-1e5, hi=1e5)
    tcp_pose: np.ndarray = arr(7, lo=-100.0, hi=100.0)
    q_cmd: np.ndarray = arr(N_JOINTS, lo=-_JOINT_RANGE, hi=_JOINT_RANGE)  # setpoint applied
    last_command_seq: int = integer(lo=-1)
    status: DriverStatus = choice(DriverStatus)
    clock: ClockMode = choice(ClockMode)
    driver: str = text(max_len=32)  # "sim" or "fri"
    gripper: float = num(lo=0.0, hi=1.0, default=0.0)  # opening, 0 closed .. 1 open
    grasped: bool = flag(default=False)
    counters: dict = counters()  # rejected, watchdog_trips, overruns, ...
    reason: str = text(default="")  # why HOLD / FAULT, last rejection


@dataclass(frozen=True, slots=True)
class JointCommand(_Message):
    """Joint-impedance setpoint, published by the generator every tick."""

    TAG: ClassVar[str] = "JointCommand"
    seq: int = integer()
    stamp: float = num(lo=0.0)  # wall time of the tick [s]
    q_des: np.ndarray = arr(N_JOINTS, lo=-_JOINT_RANGE, hi=_JOINT_RANGE)  # [rad]
    stiffness: np.ndarray = arr(N_JOINTS, lo=0.0, hi=5000.0)  # [N m / rad]
    damping_ratio: np.ndarray = arr(N_JOINTS, lo=0.0, hi=1.0)  # Lehr's damping [-]
    tau_ff: np.ndarray | None = arr(N_JOINTS, lo=-500.0, hi=500.0, optional=True)  # [N m]
    state_seq: int = integer(lo=-1, default=-1)  # the DriverState seq this answers


@dataclass(frozen=True, slots=True)
class GeneratorControl(_Message):
    """A request to the generator's control queryable.

    ``primitive`` is a primitive's ``to_dict()`` (for LOAD); arrays are in the primitive's
    selected space (joint [rad] or task: position [m] + quaternion w x y z).
    """

    TAG: ClassVar[str] = "GeneratorControl"
    op: GeneratorOp = choice(GeneratorOp)
    seq: int = integer(default=0)
    stamp: float = num(lo=0.0, default=0.0)
    name: str = text(max_len=64, default="")
    primitive: dict | None = mapping()
    space: str = text(max_len=8, default="joint")  # "joint" | "task"
    start: np.ndarray | None = arr(None, lo=-1e3, hi=1e3, optional=True)
    goal: np.ndarray | None = arr(None, lo=-1e3, hi=1e3, optional=True)
    tau: float = num(lo=0.05, hi=20.0, default=1.0)
    stiffness: np.ndarray | None = arr(N_JOINTS, lo=0.0, hi=5000.0, optional=True)
    damping_ratio: np.ndarray | None = arr(N_JOINTS, lo=0.0, hi=1.0, optional=True)
    coupling: dict | None = mapping()  # canonical coupling parameters, see generator.Coupling
    options: dict | None = mapping()  # extras (retreat policy, blend time...)


@dataclass(frozen=True, slots=True)
class GeneratorStatus(_Message):
    TAG: ClassVar[str] = "GeneratorStatus"
    seq: int = integer()
    stamp: float = num(lo=0.0)
    state: GeneratorState = choice(GeneratorState)
    primitive: str = text(max_len=64, default="")
    space: str = text(max_len=8, default="joint")
    phase: float = num(lo=0.0, hi=1e3, default=0.0)
    alpha: float = num(lo=-1e3, hi=1e3, default=0.0)
    rate_hz: float = num(lo=0.0, hi=1e5, default=0.0)
    tick_period_us_mean: float = num(lo=0.0, default=0.0)
    jitter_us_p99: float = num(lo=0.0, default=0.0)
    overruns: int = integer(default=0)
    ticks: int = integer(default=0)
    driver_fresh: bool = flag(default=False)
    goal_distance: float = num(lo=0.0, default=0.0)  # max |y - goal| over DOFs (4.9)
    message: str = text(default="")
    counters: dict = counters()


@dataclass(frozen=True, slots=True)
class GeneratorTelemetry(_Message):
    TAG: ClassVar[str] = "GeneratorTelemetry"
    seq: int = integer()
    stamp: float = num(lo=0.0)
    robot_time: float = num(lo=0.0)
    state: GeneratorState = choice(GeneratorState)
    phase: float = num(lo=0.0, hi=1e3)
    alpha: float = num(lo=-1e3, hi=1e3)
    q_des: np.ndarray = arr(N_JOINTS, lo=-_JOINT_RANGE, hi=_JOINT_RANGE)
    q: np.ndarray = arr(N_JOINTS, lo=-_JOINT_RANGE, hi=_JOINT_RANGE)
    y: np.ndarray = arr(None, lo=-1e3, hi=1e3)  # DMP output in its own space
    force: float = num(lo=0.0, default=0.0)  # |F| at the TCP [N]
    error: float = num(lo=0.0, default=0.0)  # coupling error [m or rad]
    manipulability: float = num(lo=0.0, default=0.0)


@dataclass(frozen=True, slots=True)
class SupervisorRequest(_Message):
    """A request to a supervisor queryable. ``args`` holds the operation's arguments."""

    TAG: ClassVar[str] = "SupervisorRequest"
    op: str = text(max_len=32)
    seq: int = integer(default=0)
    stamp: float = num(lo=0.0, default=0.0)
    args: dict | None = mapping()


@dataclass(frozen=True, slots=True)
class SupervisorStatus(_Message):
    TAG: ClassVar[str] = "SupervisorStatus"
    seq: int = integer()
    stamp: float = num(lo=0.0)
    mode: Mode = choice(Mode)
    task: str = text(max_len=64, default="")
    step: int = integer(lo=-1, default=-1)
    n_steps: int = integer(default=0)
    recording: bool = flag(default=False)
    message: str = text(default="")
    fault: str = text(default="")
    counters: dict = counters()


@dataclass(frozen=True, slots=True)
class LibraryRequest(_Message):
    TAG: ClassVar[str] = "LibraryRequest"
    op: str = text(max_len=16)  # list | get | put | delete
    seq: int = integer(default=0)
    stamp: float = num(lo=0.0, default=0.0)
    kind: str = text(max_len=16, default="")
    name: str = text(max_len=128, default="")
    body: dict | None = mapping()
    label: str = text(default="")


@dataclass(frozen=True, slots=True)
class SimRequest(_Message):
    """A request to the sim-only control surface (``<ns>/sim/<op>``)."""

    TAG: ClassVar[str] = "SimRequest"
    op: str = text(max_len=32)
    seq: int = integer(default=0)
    stamp: float = num(lo=0.0, default=0.0)
    args: dict | None = mapping()


@dataclass(frozen=True, slots=True)
class Reply(_Message):
    """The answer of every queryable: success with data, or a clear error."""

    TAG: ClassVar[str] = "Reply"
    ok: bool = flag()
    seq: int = integer(default=0)
    stamp: float = num(lo=0.0, default=0.0)
    error: str = text(max_len=_MAX_TEXT, default="")
    data: dict | None = mapping()


@dataclass(frozen=True, slots=True)
class Event(_Message):
    """Something that happened: a mode change, a collision, a fault, a rejected message."""

    TAG: ClassVar[str] = "Event"
    seq: int = integer()
    stamp: float = num(lo=0.0)
    source: str = text(max_len=32)
    kind: str = text(max_len=64)
    severity: Severity = choice(Severity, default=Severity.INFO)
    message: str = text(max_len=_MAX_TEXT, default="")
    data: dict | None = mapping()


@dataclass(frozen=True, slots=True)
class ProcessStats(_Message):
    """Per-process counters (bad messages per topic, rejected requests...)."""

    TAG: ClassVar[str] = "ProcessStats"
    seq: int = integer()
    stamp: float = num(lo=0.0)
    process: str = text(max_len=32)
    counters: dict = counters()
    rss_mb: float = num(lo=0.0, default=0.0)


MESSAGE_TYPES: dict[str, type] = {
    cls.TAG: cls
    for cls in (
        DriverState,
        JointCommand,
        GeneratorControl,
        GeneratorStatus,
        GeneratorTelemetry,
        SupervisorRequest,
        SupervisorStatus,
        LibraryRequest,
        SimRequest,
        Reply,
        Event,
        ProcessStats,
    )
}

_HEADER = frozenset({"_t", "_v"})
_ABSENT = object()
for _cls in MESSAGE_TYPES.values():
    _cls._SPECS = tuple((f.name, f.metadata["spec"]) for f in dataclasses.fields(_cls))
    _cls._NAMES = frozenset(n for n, _ in _cls._SPECS)
    _cls._REQUIRED = frozenset(
        f.name
        for f in dataclasses.fields(_cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )


# --------------------------------------------------------------------------------------------
# Encoding

_LE_F64 = np.dtype("<f8")
_F64_STRUCTS = {n: struct.Struct(f"<{n}d") for n in range(1, 65)}
"""Unpackers of small little-endian float64 vectors (the hot-loop decode path)."""


def _encode_value(cls_name: str, name: str, spec: _Spec, value: Any) -> Any:
    kind = spec.kind
    if value is None:
        if spec.optional:
            return None
        raise ProtocolError(f"{cls_name}.{name}: missing value (None)", value=None)
    if kind == "array":
        a = np.asarray(value, dtype=_LE_F64)
        _check_array(cls_name, name, spec, a)
        return [list(a.shape), a.tobytes()]
    if kind == "enum":
        if not isinstance(value, spec.enum_type):
            try:
                value = spec.enum_type(value)
            except ValueError:
                raise ProtocolError(
                    f"{cls_name}.{name}: {value!r} is not one of "
                    f"{[m.value for m in spec.enum_type]}",
                    value=value,
                    allowed=[m.value for m in spec.enum_type],
                ) from None
        return value.value
    if kind == "float":
        v = float(value)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ProtocolError(f"{cls_name}.{name}: expected int, got {value!r}", value=value)
        v = int(value)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "bool":
        return bool(value)
    if kind == "str":
        _check_text(cls_name, name, spec, value)
        return value
    if kind == "counters":
        _check_counters(cls_name, name, value)
        return {str(k): int(v) for k, v in value.items()}
    if kind == "map":
        return _plain(cls_name, name, value, 0)
    raise AssertionError(kind)  # pragma: no cover - spec kinds are closed


def _plain(cls_name: str, name: str, value: Any, depth: int) -> Any:
    """Validate and convert free-form data to plain msgpack types (numpy arrays become
    ``{"__nd__": [shape, bytes]}`` so they keep shape and dtype)."""
    if depth > _MAX_NEST_DEPTH:
        raise ProtocolError(f"{cls_name}.{name}: nested deeper than {_MAX_NEST_DEPTH}")
    if isinstance(value, int) and not isinstance(value, bool) and not (
        -(2**63) <= value < 2**64
    ):
        raise ProtocolError(f"{cls_name}.{name}: integer {value} does not fit 64 bits")
    if value is None or isinstance(value, bool | int | str | bytes):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ProtocolError(f"{cls_name}.{name}: non-finite number {value!r}", value=value)
        return value
    if isinstance(value, np.floating | np.integer):
        return _plain(cls_name, name, value.item(), depth)
    if isinstance(value, np.ndarray):
        a = np.asarray(value, dtype=_LE_F64)
        if not np.all(np.isfinite(a)):
            raise ProtocolError(f"{cls_name}.{name}: array contains NaN or inf")
        return {"__nd__": [list(a.shape), a.tobytes()]}
    if isinstance(value, Mapping):
        if len(value) > 100_000:
            raise ProtocolError(f"{cls_name}.{name}: map too large ({len(value)} items)")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ProtocolError(f"{cls_name}.{name}: map key {k!r} is not a string", value=k)
            out[k] = _plain(cls_name, f"{name}.{k}", v, depth + 1)
        return out
    if isinstance(value, list | tuple):
        return [_plain(cls_name, name, v, depth + 1) for v in value]
    raise ProtocolError(
        f"{cls_name}.{name}: {type(value).__name__} cannot go on the bus", value=value
    )


def encode(msg: Any) -> bytes:
    """Encode a message dataclass to msgpack bytes, validating every field.

    Raises:
        ProtocolError: a field is missing, of the wrong type or shape, non-finite or out of
            range, or ``msg`` is not a protocol message.
    """
    cls = type(msg)
    if MESSAGE_TYPES.get(getattr(cls, "TAG", None)) is not cls:
        raise ProtocolError(f"not a protocol message: {cls.__name__}", value=msg)
    out: dict[str, Any] = {"_t": cls.TAG, "_v": SCHEMA_VERSION}
    for name, spec in cls._SPECS:
        out[name] = _encode_value(cls.TAG, name, spec, getattr(msg, name))
    try:
        return msgpack.packb(out, use_bin_type=True)
    except (OverflowError, ValueError, TypeError) as e:
        raise ProtocolError(f"{cls.TAG}: cannot encode ({e})") from None


# --------------------------------------------------------------------------------------------
# Decoding

T = TypeVar("T")


def _check_scalar(cls_name: str, name: str, spec: _Spec, v: float) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise ProtocolError(f"{cls_name}.{name}: non-finite value {v!r}", value=v)
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: {v!r} out of range [{spec.lo}, {spec.hi}]",
            value=v,
            allowed=(spec.lo, spec.hi),
        )


def _check_text(cls_name: str, name: str, spec: _Spec, v: Any) -> None:
    if not isinstance(v, str):
        raise ProtocolError(f"{cls_name}.{name}: expected str, got {type(v).__name__}", value=v)
    if len(v) > spec.max_len:
        raise ProtocolError(
            f"{cls_name}.{name}: text of {len(v)} chars exceeds {spec.max_len}", value=len(v)
        )


def _check_counters(cls_name: str, name: str, v: Any) -> None:
    if not isinstance(v, Mapping) or len(v) > _MAX_MAP_ITEMS:
        raise ProtocolError(f"{cls_name}.{name}: expected a small map of counters", value=v)
    for k, c in v.items():
        if not isinstance(k, str) or isinstance(c, bool) or not isinstance(c, int | np.integer):
            raise ProtocolError(
                f"{cls_name}.{name}: counter {k!r} must map a string to an int", value=(k, c)
            )


def _check_values(cls_name: str, name: str, spec: _Spec, values, a: Any) -> None:
    """Finite and in range, for the values of a small array as Python floats."""
    if not math.isfinite(sum(values)):
        raise ProtocolError(f"{cls_name}.{name}: contains NaN or inf", value=a)
    lo_v, hi_v = min(values), max(values)
    if (spec.lo is not None and lo_v < spec.lo) or (spec.hi is not None and hi_v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: values [{lo_v:.6g}, {hi_v:.6g}] out of range "
            f"[{spec.lo}, {spec.hi}]",
            value=a,
            allowed=(spec.lo, spec.hi),
        )


def _check_array(cls_name: str, name: str, spec: _Spec, a: np.ndarray) -> None:
    if spec.shape is not None and a.shape != spec.shape and (a.ndim != len(spec.shape) or any(
        s is not None and s != n for s, n in zip(spec.shape, a.shape, strict=True)
    )):
        want = tuple("N" if s is None else s for s in spec.shape)
        raise ProtocolError(
            f"{cls_name}.{name}: shape {a.shape} != expected {want}",
            value=a.shape,
            allowed=want,
        )
    if not a.size:
        return
    if a.size <= 64:  # fast path for the hot-loop messages: Python floats beat numpy here
        values = a.ravel().tolist()
        finite = math.isfinite(sum(values))
        lo_v, hi_v = min(values), max(values)
    else:
        finite = bool(np.isfinite(a).all())
        lo_v, hi_v = (float(a.min()), float(a.max())) if finite else (0.0, 0.0)
    if not finite:
        raise ProtocolError(f"{cls_name}.{name}: contains NaN or inf", value=a)
    if (spec.lo is not None and lo_v < spec.lo) or (spec.hi is not None and hi_v > spec.hi):
        a_min, a_max = lo_v, hi_v
        raise ProtocolError(
            f"{cls_name}.{name}: values [{a_min:.6g}, {a_max:.6g}] out of range "
            f"[{spec.lo}, {spec.hi}]",
            value=a,
            allowed=(spec.lo, spec.hi),
        )


def _decode_array(cls_name: str, name: str, spec: _Spec, raw: Any) -> np.ndarray:
    # fast path for the hot-loop messages: a well-formed vector of a fixed small size, checked
    # from its unpacked floats (same checks as below, without building lists and arrays twice)
    if type(raw) is list and len(raw) == 2:
        shape, buf = raw
        want = spec.shape
        if (type(shape) is list and len(shape) == 1 and type(buf) is bytes
                and want is not None and len(want) == 1):
            n = shape[0]
            unpack = _F64_STRUCTS.get(n) if type(n) is int and n == want[0] else None
            if unpack is not None and len(buf) == 8 * n:
                values = unpack.unpack(buf)
                a = np.frombuffer(buf, dtype=_LE_F64)
                _check_values(cls_name, name, spec, values, a)
                return a
    if not (isinstance(raw, list) and len(raw) == 2):
        raise ProtocolError(f"{cls_name}.{name}: expected [shape, bytes] for an array", value=raw)
    shape, buf = raw
    if not (isinstance(shape, list) and all(type(n) is int and n >= 0 for n in shape)):
        raise ProtocolError(f"{cls_name}.{name}: bad array shape {shape!r}", value=shape)
    if not isinstance(buf, bytes):
        raise ProtocolError(
            f"{cls_name}.{name}: array data must be bytes, got {type(buf).__name__}"
        )
    n = math.prod(shape)
    if n > _MAX_ARRAY_ELEMENTS:
        raise ProtocolError(f"{cls_name}.{name}: array of {n} elements is too large", value=n)
    if len(buf) != 8 * n:
        raise ProtocolError(
            f"{cls_name}.{name}: {len(buf)} bytes do not hold float64 shape {tuple(shape)}",
            value=len(buf),
        )
    a = np.frombuffer(buf, dtype=_LE_F64).reshape(shape)
    _check_array(cls_name, name, spec, a)
    return a


def _decode_plain(value: Any, depth: int = 0) -> Any:
    if depth > _MAX_NEST_DEPTH:
        raise ProtocolError(f"free-form data nested deeper than {_MAX_NEST_DEPTH}")
    if isinstance(value, dict):
        nd = value.get("__nd__")
        if nd is not None and len(value) == 1:
            return _decode_array("map", "__nd__", _Spec("array"), nd)
        return {k: _decode_plain(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode_plain(v, depth + 1) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ProtocolError(f"free-form data holds a non-finite number {value!r}", value=value)
    return value


def _decode_value(cls_name: str, name: str, spec: _Spec, raw: Any) -> Any:
    kind = spec.kind
    if raw is None:
        if spec.optional:
            return None
        raise ProtocolError(f"{cls_name}.{name}: missing value (nil)")
    if kind == "array":
        return _decode_array(cls_name, name, spec, raw)
    if kind == "float":
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a number, got {type(raw).__name__}", value=raw
            )
        v = float(raw)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ProtocolError(
                f"{cls_name}.{name}: expected an int, got {type(raw).__name__}", value=raw
            )
        _check_scalar(cls_name, name, spec, raw)
        return raw
    if kind == "bool":
        if not isinstance(raw, bool):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a bool, got {type(raw).__name__}", value=raw
            )
        return raw
    if kind == "str":
        _check_text(cls_name, name, spec, raw)
        return raw
    if kind == "enum":
        try:
            return spec.enum_type(raw)
        except (ValueError, TypeError):
            allowed = [m.value for m in spec.enum_type]
            raise ProtocolError(
                f"{cls_name}.{name}: {raw!r} is not one of {allowed}", value=raw, allowed=allowed
            ) from None
    if kind == "counters":
        _check_counters(cls_name, name, raw)
        return dict(raw)
    if kind == "map":
        if not isinstance(raw, dict):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a map, got {type(raw).__name__}", value=raw
            )
        return _decode_plain(raw)
    raise AssertionError(kind)  # pragma: no cover


def _unpack(payload: Any) -> dict:
    if isinstance(payload, memoryview | bytearray):
        payload = bytes(payload)
    elif not isinstance(payload, bytes):
        to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
        if to_bytes is None:
            raise ProtocolError(f"payload must be bytes, got {type(payload).__name__}")
        payload = to_bytes()
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(
            f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}", value=len(payload)
        )
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_array_len=_MAX_ARRAY_ELEMENTS,
            max_map_len=100_000,
        )
    except Exception as e:  # msgpack raises several unrelated types for bad bytes
        raise ProtocolError(f"undecodable payload ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"payload is a msgpack {type(obj).__name__}, not a message map")
    return obj


def _header(obj: dict) -> tuple[type, int]:
    tag = obj.get("_t")
    version = obj.get("_v")
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise ProtocolError(
            f"unknown message type {tag!r}", value=tag, allowed=sorted(MESSAGE_TYPES)
        )
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"{tag}: schema version missing or not an int: {version!r}")
    if version > SCHEMA_VERSION:
        raise ProtocolError(
            f"{tag}: schema version {version} is newer than supported {SCHEMA_VERSION}",
            value=version,
            allowed=(MIN_SCHEMA_VERSION, SCHEMA_VERSION),
        )
    if version < MIN_SCHEMA_VERSION:
        raise ProtocolError(
            f"{tag}: schema version {version} is unknown (oldest supported "
            f"{MIN_SCHEMA_VERSION})",
            value=version,
            allowed=(MIN_SCHEMA_VERSION, SCHEMA_VERSION),
        )
    return cls, version


def _build(cls: type, obj: dict) -> Any:
    tag = cls.TAG
    if len(obj) - 2 > len(cls._SPECS) or not obj.keys() - _HEADER <= cls._NAMES:
        extra = sorted(set(obj) - _HEADER - cls._NAMES)
        raise ProtocolError(f"{tag}: unknown field(s) {extra}", value=extra)
    kwargs = {}
    for name, spec in cls._SPECS:
        raw = obj.get(name, _ABSENT)
        if raw is not _ABSENT:
            kwargs[name] = _decode_value(tag, name, spec, raw)
        elif name in cls._REQUIRED:
            raise ProtocolError(f"{tag}: missing field {name!r}", value=name)
    return cls(**kwargs)


def decode(payload: Any, expected: type[T]) -> T:
    """Decode bytes (or a ``zenoh.ZBytes``) into a message of type ``expected``.

    Raises:
        ProtocolError: garbage or truncated bytes, a message of another type, an unknown or
            newer schema version, or any invalid field.
    """
    obj = _unpack(payload)
    cls, _ = _header(obj)
    if cls is not expected:
        raise ProtocolError(
            f"expected a {expected.TAG} message, got {cls.TAG}", value=cls.TAG,
            allowed=expected.TAG,
        )
    return _build(cls, obj)


def decode_any(payload: Any) -> Any:
    """Decode a message of any protocol type (for telemetry recorders and tools)."""
    obj = _unpack(payload)
    cls, _ = _header(obj)
    return _build(cls, obj)


def to_jsonable(msg: Any) -> dict:
    """A JSON-friendly dict of a decoded message (arrays as lists, enums as names)."""
    out: dict[str, Any] = {"_t": msg.TAG}
    for f in dataclasses.fields(msg):
        out[f.name] = _jsonable(getattr(msg, f.name))
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, bytes):
        return f"<{len(v)} bytes>"
    return v
