"""The node's wire format: fixed little-endian records, packed and parsed with :mod:`struct`.

Every record starts with the same 8-byte header: ``b"VSCN"``, the protocol version (u16) and the
record kind (u16). One record is one transport message (a ZeroMQ frame; on the plain socket
transports a u32 little-endian length prefix frames it). ``docs/node_protocol.md`` gives the layout
byte by byte; this module is its only implementation in the package, and nothing here imports
numpy-heavy parts of the testbed, so a node in another language needs only the document.

    HELLO    simulator -> node  n_joints u32, mode u32, control_dt f64, n_steps u64, scenario hash 32 B
    WELCOME  node -> simulator  n_joints u32, n_signals u32, control_dt f64, scenario hash 32 B,
                                label 64 B, estimator 24 B, law 24 B, then per signal name 32 B,
                                unit 16 B, description 80 B
    REFUSE   node -> simulator  code u32, pad u32, message 248 B
    SENSOR   simulator -> node  step u64, t f64 (s), send time u64 (ns, simulator clock), q_meas n x f64 (rad)
    COMMAND  node -> simulator  step u64 (echoed), compute time u64 (ns), tau n x f64 (N m), signals
                                n_signals x n x f64 (row-major)
    ERROR    node -> simulator  step u64, message 248 B (the node's controller raised)
    BYE      simulator -> node  steps done u64, status u32, pad u32 (0 = complete, 1 = aborted)

Text fields are UTF-8, NUL-padded (a full-length field has no NUL).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import struct

MAGIC = b"VSCN"
VERSION = 1

HELLO, WELCOME, REFUSE, SENSOR, COMMAND, ERROR, BYE = 1, 2, 3, 4, 5, 6, 7
KIND_NAMES = {HELLO: "HELLO", WELCOME: "WELCOME", REFUSE: "REFUSE", SENSOR: "SENSOR", COMMAND: "COMMAND",
              ERROR: "ERROR", BYE: "BYE"}

#: Modes a HELLO names.
LOCKSTEP, REALTIME = 0, 1
MODE_NAMES = {LOCKSTEP: "lockstep", REALTIME: "realtime"}
MODES = {v: k for k, v in MODE_NAMES.items()}

#: REFUSE codes.
REFUSE_VERSION, REFUSE_JOINTS, REFUSE_PERIOD, REFUSE_HASH, REFUSE_MODE, REFUSE_MALFORMED = 1, 2, 3, 4, 5, 6

HEADER = struct.Struct("<4sHH")
HELLO_REC = struct.Struct("<4sHHIIdQ32s")                   # 64 bytes
WELCOME_HEAD = struct.Struct("<4sHHIId32s64s24s24s")        # 168 bytes, then n_signals SIGNAL_REC
SIGNAL_REC = struct.Struct("<32s16s80s")                    # 128 bytes
REFUSE_REC = struct.Struct("<4sHHII248s")                   # 264 bytes
SENSOR_HEAD = struct.Struct("<4sHHQdQ")                     # 32 bytes, then n f64
COMMAND_HEAD = struct.Struct("<4sHHQQ")                     # 24 bytes, then n + n_signals n f64
ERROR_REC = struct.Struct("<4sHHQ248s")                     # 264 bytes
BYE_REC = struct.Struct("<4sHHQII")                         # 24 bytes

#: Largest record either side accepts (a frame longer than this is garbage).
MAX_RECORD = 1 << 20
#: Longest text of a message field, bytes.
TEXT_LEN = 248


class ProtocolError(ValueError):
    """A record is not what the protocol says (wrong magic, version, kind or length)."""


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _field(text: str, size: int) -> bytes:
    raw = text.encode("utf-8")[:size]
    while True:  # never cut a multi-byte character in half
        try:
            raw.decode("utf-8")
            return raw
        except UnicodeDecodeError:
            raw = raw[:-1]


def describe(data: bytes) -> str:
    """A short description of a record for an error message: its kind (if it has a valid header) and length."""
    if len(data) >= HEADER.size:
        magic, version, kind = HEADER.unpack_from(data)
        if magic == MAGIC:
            return f"a {len(data)}-byte {KIND_NAMES.get(kind, f'kind-{kind}')} record (version {version})"
    return f"{len(data)} bytes without the {MAGIC.decode()} header"


def kind_of(data: bytes) -> int:
    """The record kind of ``data``; raises ProtocolError for a bad magic or an unknown kind.

    A version other than :data:`VERSION` is returned too (the HELLO's handler refuses it by name).
    """
    if len(data) < HEADER.size or len(data) > MAX_RECORD:
        raise ProtocolError(f"{describe(data)}: not a record")
    magic, _version, kind = HEADER.unpack_from(data)
    if magic != MAGIC or kind not in KIND_NAMES:
        raise ProtocolError(f"{describe(data)}: not a record")
    return kind


def version_of(data: bytes) -> int:
    """The protocol version in a record's header."""
    return HEADER.unpack_from(data)[1]


def _expect(data: bytes, kind: int, size: int) -> None:
    k = kind_of(data)
    if k != kind:
        raise ProtocolError(f"expected a {KIND_NAMES[kind]} record, got {describe(data)}")
    if len(data) != size:
        raise ProtocolError(f"{KIND_NAMES[kind]} record of {len(data)} bytes, expected {size}")


# -- handshake -----------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Hello:
    """The simulator's opening record."""

    n_joints: int
    mode: int
    control_dt: float
    n_steps: int
    scenario_hash: bytes
    version: int = VERSION


def pack_hello(h: Hello) -> bytes:
    return HELLO_REC.pack(MAGIC, h.version, HELLO, h.n_joints, h.mode, h.control_dt, h.n_steps, h.scenario_hash)


def unpack_hello(data: bytes) -> Hello:
    _expect(data, HELLO, HELLO_REC.size)
    _, version, _, n, mode, dt, n_steps, digest = HELLO_REC.unpack(data)
    return Hello(n, mode, dt, n_steps, digest, version)


@dataclasses.dataclass(frozen=True)
class SignalSpec:
    """A signal the node sends with every command: name (identifier), unit, description."""

    name: str
    unit: str = ""
    description: str = ""


@dataclasses.dataclass(frozen=True)
class Welcome:
    """The node's acceptance: what it serves and the signals its commands carry."""

    n_joints: int
    control_dt: float
    scenario_hash: bytes
    label: str
    estimator: str = ""
    law: str = ""
    signals: tuple[SignalSpec, ...] = ()


def pack_welcome(w: Welcome) -> bytes:
    head = WELCOME_HEAD.pack(MAGIC, VERSION, WELCOME, w.n_joints, len(w.signals), w.control_dt, w.scenario_hash,
                             _field(w.label, 64), _field(w.estimator, 24), _field(w.law, 24))
    return head + b"".join(SIGNAL_REC.pack(_field(s.name, 32), _field(s.unit, 16), _field(s.description, 80))
                           for s in w.signals)


def unpack_welcome(data: bytes) -> Welcome:
    if kind_of(data) != WELCOME or len(data) < WELCOME_HEAD.size:
        raise ProtocolError(f"expected a WELCOME record, got {describe(data)}")
    _, _, _, n, n_sig, dt, digest, label, est, law = WELCOME_HEAD.unpack_from(data)
    if len(data) != WELCOME_HEAD.size + n_sig * SIGNAL_REC.size:
        raise ProtocolError(f"WELCOME record of {len(data)} bytes for {n_sig} signals, expected "
                            f"{WELCOME_HEAD.size + n_sig * SIGNAL_REC.size}")
    sigs = tuple(SignalSpec(*(_text(x) for x in SIGNAL_REC.unpack_from(data, WELCOME_HEAD.size + i * SIGNAL_REC.size)))
                 for i in range(n_sig))
    return Welcome(n, dt, digest, _text(label), _text(est), _text(law), sigs)


def pack_refuse(code: int, message: str) -> bytes:
    return REFUSE_REC.pack(MAGIC, VERSION, REFUSE, code, 0, _field(message, TEXT_LEN))


def unpack_refuse(data: bytes) -> tuple[int, str]:
    _expect(data, REFUSE, REFUSE_REC.size)
    _, _, _, code, _, msg = REFUSE_REC.unpack(data)
    return code, _text(msg)


# -- per step ------------------------------------------------------------------------------------------------------

def sensor_size(n: int) -> int:
    """Bytes of a SENSOR record for n joints."""
    return SENSOR_HEAD.size + 8 * n


def command_size(n: int, n_signals: int = 0) -> int:
    """Bytes of a COMMAND record for n joints and n_signals signals."""
    return COMMAND_HEAD.size + 8 * n * (1 + n_signals)


def pack_sensor_into(buf: bytearray, step: int, t: float, send_ns: int) -> None:
    """Writes a SENSOR header into ``buf`` (q_meas goes at byte 32 on: the caller's float64 view)."""
    SENSOR_HEAD.pack_into(buf, 0, MAGIC, VERSION, SENSOR, step, t, send_ns)


def unpack_sensor_head(data: bytes, n: int) -> tuple[int, float, int]:
    """(step, t, send_ns) of a SENSOR record for n joints (its q_meas: float64 at byte 32 on)."""
    _expect(data, SENSOR, sensor_size(n))
    _, _, _, step, t, send_ns = SENSOR_HEAD.unpack_from(data)
    return step, t, send_ns


def pack_command_into(buf: bytearray, step: int, compute_ns: int) -> None:
    """Writes a COMMAND header into ``buf`` (tau, then the signals, go at byte 24 on)."""
    COMMAND_HEAD.pack_into(buf, 0, MAGIC, VERSION, COMMAND, step, compute_ns)


def unpack_command_head(data: bytes) -> tuple[int, int]:
    """(step, compute_ns) of a COMMAND record (length checked by the caller, who knows n and the signals)."""
    if kind_of(data) != COMMAND or len(data) < COMMAND_HEAD.size:
        raise ProtocolError(f"expected a COMMAND record, got {describe(data)}")
    _, _, _, step, compute_ns = COMMAND_HEAD.unpack_from(data)
    return step, compute_ns


def pack_error(step: int, message: str) -> bytes:
    return ERROR_REC.pack(MAGIC, VERSION, ERROR, step, _field(message, TEXT_LEN))


def unpack_error(data: bytes) -> tuple[int, str]:
    _expect(data, ERROR, ERROR_REC.size)
    _, _, _, step, msg = ERROR_REC.unpack(data)
    return step, _text(msg)


def pack_bye(steps_done: int, status: int = 0) -> bytes:
    return BYE_REC.pack(MAGIC, VERSION, BYE, steps_done, status, 0)


def unpack_bye(data: bytes) -> tuple[int, int]:
    _expect(data, BYE, BYE_REC.size)
    _, _, _, steps, status, _ = BYE_REC.unpack(data)
    return steps, status


# -- the scenario hash ---------------------------------------------------------------------------------------------

#: Scenario fields that do not reach a controller (identification, the simulator's guard and the metrics'
#: windows); the rest of the designer's view (:func:`vsc_robot.testbed.designer_view`) is hashed.
NOT_HASHED = ("name", "description", "seed", "sim.window", "sim.ultimate_start", "sim.sigma_threshold",
              "sim.max_abs_velocity")


def controller_fields(s) -> dict:
    """The controller-relevant fields of scenario ``s``: the designer's view, without :data:`NOT_HASHED`,
    with the resolved control period (``controller.control_dt = 0`` means the physics step)."""
    from vsc_robot.testbed import designer_view

    d = designer_view(s).to_dict()
    for dotted in NOT_HASHED:
        section, _, key = dotted.partition(".")
        if key:
            d.get(section, {}).pop(key, None)
        else:
            d.pop(section, None)
    d["control_dt_resolved"] = s.control_dt
    return d


def scenario_hash(s) -> bytes:
    """SHA-256 (32 bytes) of :func:`controller_fields` as canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(controller_fields(s), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).digest()
