"""The result of a simulation: one type for every controller, immutable arrays at the control rate.

Every run has the common fields (time, true and measured state, desired path, commanded and applied
torque, and the velocity estimate where the controller has one); each controller adds its named
signals (``e1_hat``, ``sigma_hat``, ``u``, ... or a user controller's own), each with a description
and a unit. Metrics, reports, sweeps and recordings read signals by name (``traj.signals["u"]``,
or ``traj.u`` for short) and draw the panels whose signals exist (python-control's
``TimeResponseData`` is the model).
"""

from __future__ import annotations

import functools
import json
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from vsc_robot.checksum import CrcWriter, crc32, crc32_combine

#: Version of the ``.npz`` layout written by :meth:`Trajectory.save` (files without one are version 1).
FORMAT = 2

#: The common fields: name -> (description, unit).
COMMON_INFO: dict[str, tuple[str, str]] = {
    "t": ("time", "s"),
    "q": ("joint angle theta (true)", "rad"),
    "qd": ("joint velocity (true; never given to a controller)", "rad/s"),
    "q_meas": ("measured angle given to the controller", "rad"),
    "theta_d": ("desired angle theta_d", "rad"),
    "theta_d_dot": ("desired velocity", "rad/s"),
    "theta_d_ddot": ("desired acceleration", "rad/s^2"),
    "tau_cmd": ("torque commanded by the controller", "N m"),
    "tau": ("torque applied to the joints", "N m"),
    "qd_hat": ("velocity estimate", "rad/s"),
}
_ARRAYS = ("t", "q", "qd", "q_meas", "theta_d", "theta_d_dot", "theta_d_ddot", "tau_cmd", "tau")


class TrajectoryFormatError(ValueError):
    """A trajectory file cannot be read (names the file and what is wrong)."""


def _frozen(a) -> np.ndarray:
    arr = np.ascontiguousarray(a)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run, one row per control step (arrays are read-only).

    Attributes:
        t: Time, shape (T,), s.
        q: True joint angles, shape (T, n), rad.
        qd: True joint velocities, shape (T, n), rad/s (metrics and logging only).
        q_meas: Measured positions given to the controller, shape (T, n), rad.
        theta_d: Desired angles, shape (T, n), rad.
        theta_d_dot: Desired velocities, shape (T, n), rad/s.
        theta_d_ddot: Desired accelerations, shape (T, n), rad/s^2.
        tau_cmd: Torque the controller commanded at t_k, shape (T, n), N m.
        tau: Torque applied to the joints at t_k (after the actuator), shape (T, n), N m.
        qd_hat: Velocity estimate, shape (T, n), rad/s, or None if the controller has none.
        signals: The controller's named signals, name -> shape (T, n).
        signal_info: name -> (description, unit) for every signal.
        info: What produced the run: ``controller`` (label), ``estimator``, ``law``,
            ``reads_true_state`` (True if the controller read the plant's velocity: not realizable).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_meas: np.ndarray
    theta_d: np.ndarray
    theta_d_dot: np.ndarray
    theta_d_ddot: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    qd_hat: np.ndarray | None = None
    signals: Mapping[str, np.ndarray] = field(default_factory=dict)
    signal_info: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for name in _ARRAYS:
            object.__setattr__(self, name, _frozen(np.asarray(getattr(self, name), dtype=float)))
        if self.qd_hat is not None:
            object.__setattr__(self, "qd_hat", _frozen(np.asarray(self.qd_hat, dtype=float)))
        shape = self.q.shape
        sig = {}
        for name, arr in self.signals.items():
            if name in COMMON_INFO or not name.isidentifier():
                raise ValueError(f"Trajectory: signal name {name!r} is reserved or not an identifier")
            a = _frozen(np.asarray(arr, dtype=float))
            if a.shape != shape:
                raise ValueError(f"Trajectory: signal {name!r} has shape {a.shape}, expected {shape}")
            sig[name] = a
        object.__setattr__(self, "signals", MappingProxyType(sig))
        object.__setattr__(self, "signal_info", MappingProxyType(dict(self.signal_info)))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    def __getattr__(self, name: str) -> np.ndarray:
        # Only called when normal lookup fails: a named signal, e.g. traj.sigma_hat.
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            signals = object.__getattribute__(self, "signals")
        except AttributeError:
            raise AttributeError(name) from None
        if name in signals:
            return signals[name]
        raise AttributeError(f"this trajectory has no field or signal {name!r} (signals: {', '.join(signals) or 'none'})")

    def has(self, name: str) -> bool:
        """True if ``name`` is a common field with data or a signal of this run."""
        return name in self.signals or (name in COMMON_INFO and getattr(self, name, None) is not None)

    def describe(self, name: str) -> tuple[str, str]:
        """(description, unit) of a field or signal."""
        return self.signal_info.get(name) or COMMON_INFO.get(name) or (name, "")

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return self.q.shape[1]

    @property
    def e1(self) -> np.ndarray:
        """True position error theta - theta_d, shape (T, n), rad."""
        return self.q - self.theta_d

    @property
    def e2(self) -> np.ndarray:
        """True velocity error, shape (T, n), rad/s."""
        return self.qd - self.theta_d_dot

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array of the run by name: the common fields (``qd_hat`` if present), then the signals."""
        out = {name: getattr(self, name) for name in _ARRAYS}
        if self.qd_hat is not None:
            out["qd_hat"] = self.qd_hat
        out.update(self.signals)
        return out

    def truncated(self, n_steps: int) -> "Trajectory":
        """The first ``n_steps`` rows (e.g. what a run had computed when it stopped)."""
        cut = slice(0, n_steps)
        return Trajectory(**{name: getattr(self, name)[cut] for name in _ARRAYS},
                          qd_hat=None if self.qd_hat is None else self.qd_hat[cut],
                          signals={k: v[cut] for k, v in self.signals.items()}, signal_info=self.signal_info,
                          info=self.info)

    def csv_columns(self) -> list[str]:
        """Header of :meth:`write_csv`: ``t (s)``, then ``<name>_<joint> (<unit>)`` for every array, joints from 1."""
        cols = [f"t ({self.describe('t')[1]})"]
        for name, a in self.arrays().items():
            if name == "t":
                continue
            unit = self.describe(name)[1]
            cols += [f"{name}_{j + 1}" + (f" ({unit})" if unit else "") for j in range(a.shape[1])]
        return cols

    def write_csv(self, path: str | Path) -> None:
        """Writes every array as CSV: one row per control step, the columns of :meth:`csv_columns`.

        For tools that do not read ``.npz`` (MATLAB, spreadsheets); values in full precision (``repr``).
        """
        arrays = [a for name, a in self.arrays().items() if name != "t"]
        table = np.column_stack([self.t, *arrays])
        with open(path, "w", newline="") as f:
            f.write(",".join(f'"{c}"' for c in self.csv_columns()) + "\n")
            np.savetxt(f, table, delimiter=",", fmt="%.17g")

    def save(self, path: str | Path) -> dict:
        """Writes the run to an ``.npz`` file (what ``np.load`` reads), each array stored as it is in memory.

        Stored, not compressed: compression saves ~20 % of the bytes for ~20x the write time (a 5 s thesis run:
        12.4 MB in ~6 ms, a CRC-32 pass and a copy into the page cache). The archive is written here
        (:func:`write_npz`), not by ``np.savez``: the arrays go to the file without a copy, the file's own CRC-32
        comes out of the members' CRCs the zip format needs anyway (:mod:`vsc_robot.checksum`), and the same
        run gives the same bytes (fixed member timestamps).

        Returns:
            ``{"bytes": size, "crc32": "<8 hex digits>"}`` of the file written: its manifest entry
            (:func:`vsc_robot.outputs.write_manifest`), so the manifest does not read the file again.
        """
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        if self.qd_hat is not None:
            arrays["qd_hat"] = self.qd_hat
        arrays.update({f"signal.{k}": v for k, v in self.signals.items()})
        meta = {"format": FORMAT, "signals": list(self.signals), "signal_info": dict(self.signal_info),
                "info": dict(self.info)}
        return write_npz(path, {"meta": np.array(json.dumps(meta)), **arrays})

    @classmethod
    def load(cls, path: str | Path) -> "Trajectory":
        """Reads a file written by :meth:`save`, or by vsc-robot before format 2 (the thesis' controller's fields).

        Raises:
            TrajectoryFormatError: the file is not a trajectory (or is damaged); the message says why.
        """
        import zipfile

        try:
            with np.load(path, allow_pickle=False) as z:
                files = set(z.files)
                if "meta" in files:
                    meta = json.loads(str(z["meta"]))
                    if meta.get("format") != FORMAT:
                        raise TrajectoryFormatError(f"{path}: trajectory format {meta.get('format')!r}; this "
                                                    f"vsc-robot reads formats 1 and {FORMAT}")
                    return cls(**{n: z[n] for n in _ARRAYS}, qd_hat=z["qd_hat"] if "qd_hat" in files else None,
                               signals={k: z[f"signal.{k}"] for k in meta["signals"]},
                               signal_info={k: tuple(v) for k, v in meta["signal_info"].items()}, info=meta["info"])
                return cls._load_format1(path, z, files)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, TrajectoryFormatError):
                raise
            raise TrajectoryFormatError(f"{path}: not a readable trajectory file ({type(exc).__name__}: {exc})") \
                from None

    @classmethod
    def _load_format1(cls, path, z, files) -> "Trajectory":
        """Format 1 (before the testbed's parts): the Chapter 4 controller's fixed fields."""
        old = ("t", "q", "qd", "q_meas", "theta_d", "theta_d_dot", "e1_hat", "e2_hat", "sigma_hat", "u", "tau",
               "sat_a", "sat_b")
        missing = [f for f in old if f not in files]
        if missing:
            raise TrajectoryFormatError(f"{path}: not a trajectory file (no meta, and format-1 field "
                                        f"{missing[0]!r} is missing)")
        from vsc_robot.controller import ESTIMATE_INFO
        from vsc_robot.laws.oh1994 import SIGNAL_INFO

        t, thd = z["t"], z["theta_d_dot"]
        # Format 1 did not store theta_d''; its finite difference is the best one can recover.
        thdd = np.gradient(thd, t, axis=0) if len(t) > 1 else np.zeros_like(thd)
        names = ("e1_hat", "e2_hat", "sigma_hat", "u", "sat_a", "sat_b")
        return cls(t=t, q=z["q"], qd=z["qd"], q_meas=z["q_meas"], theta_d=z["theta_d"], theta_d_dot=thd,
                   theta_d_ddot=thdd, tau_cmd=z["tau"], tau=z["tau"], qd_hat=thd + z["e2_hat"],
                   signals={k: z[k] for k in names}, signal_info={**ESTIMATE_INFO, **SIGNAL_INFO},
                   info={"controller": "high_gain + oh1994", "estimator": "high_gain", "law": "oh1994",
                         "reads_true_state": False,
                         "note": "read from a format-1 file: theta_d_ddot is a finite difference of theta_d_dot"})


# ---------------------------------------------------------------------------------------------------------------
# The .npz archive: a zip of ``<name>.npy`` members, stored (method 0), the layout ``np.savez`` writes and
# ``np.load`` (Python's zipfile) reads; zip64 records where a size or an offset needs them (APPNOTE 4.5.3).

#: Sizes and offsets from this many bytes on are written as zip64 fields (the classic fields hold 0xFFFFFFFF).
ZIP64_LIMIT = 0xFFFFFFFF
_DOS_TIME, _DOS_DATE = 0, (1 << 5) | 1  # 1980-01-01 00:00: fixed, so a run's file depends on its data only


def _npy_header(a: np.ndarray) -> bytes:
    """The ``.npy`` header of ``a`` (format 1.0, or 2.0 if it does not fit), as ``np.save`` writes it."""
    d = np.lib.format.header_data_from_array_1_0(a)
    if isinstance(d["descr"], str):  # (a structured dtype's descr is a list: not cached)
        return _npy_header_of(d["descr"], d["fortran_order"], d["shape"])
    return _npy_header_uncached(d)


@functools.lru_cache(maxsize=256)
def _npy_header_of(descr: str, fortran_order: bool, shape: tuple) -> bytes:
    # cached: a run's arrays share a few (dtype, shape) and numpy's header writer costs ~50 us a call
    return _npy_header_uncached({"descr": descr, "fortran_order": fortran_order, "shape": shape})


def _npy_header_uncached(d: dict) -> bytes:
    import io

    buf = io.BytesIO()
    try:
        np.lib.format.write_array_header_1_0(buf, d)
    except ValueError:
        buf = io.BytesIO()
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue()


def _field32(value: int) -> int:
    """A classic 32-bit size or offset field: the value, or 0xFFFFFFFF (see the zip64 record) from the limit on."""
    return 0xFFFFFFFF if value >= ZIP64_LIMIT else value


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> dict:
    """Writes ``arrays`` as an uncompressed ``.npz`` (``np.load(path)[name]`` gives each back).

    Each array's bytes go to the file as they are (no copy) after one CRC-32 pass (the zip member's); the
    file's CRC-32 joins the members' (:class:`~vsc_robot.checksum.CrcWriter`), so no byte is read twice.

    Returns:
        ``{"bytes": file size, "crc32": the file's CRC-32 as 8 hex digits}``.
    """
    central = []
    with open(path, "wb") as f:
        out = CrcWriter(f)
        for name, arr in arrays.items():
            a = np.asarray(arr)
            a = a if a.flags.c_contiguous else np.ascontiguousarray(a)  # (not for 0-d: it would make them 1-d)
            header = _npy_header(a)
            data = memoryview(a.reshape(-1)).cast("B") if a.ndim and a.dtype.kind in "fiub" else a.tobytes()
            crc_data = crc32(data)  # zlib.crc32's value, by carry-less multiplication where the CPU has it
            size = len(header) + len(data)
            crc = crc32_combine(zlib.crc32(header), crc_data, len(data))
            fname = f"{name}.npy".encode()
            offset = out.size
            big = size >= ZIP64_LIMIT
            extra = struct.pack("<HHQQ", 1, 16, size, size) if big else b""
            small = 0xFFFFFFFF if big else size
            out.write(struct.pack("<IHHHHHIIIHH", 0x04034B50, 45 if big else 20, 0, 0, _DOS_TIME, _DOS_DATE, crc,
                                  small, small, len(fname), len(extra)) + fname + extra)
            out.write(header)
            out.write(data, crc_data)
            central.append((fname, crc, size, offset))
        cd_offset = out.size
        for fname, crc, size, offset in central:
            fields = ([size, size] if size >= ZIP64_LIMIT else []) + ([offset] if offset >= ZIP64_LIMIT else [])
            extra = struct.pack(f"<HH{len(fields)}Q", 1, 8 * len(fields), *fields) if fields else b""
            out.write(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 45, 45 if fields else 20, 0, 0, _DOS_TIME,
                                  _DOS_DATE, crc, _field32(size), _field32(size), len(fname), len(extra), 0, 0, 0, 0,
                                  _field32(offset)) + fname + extra)
        cd_size = out.size - cd_offset
        n = len(central)
        if cd_offset >= ZIP64_LIMIT or cd_size >= ZIP64_LIMIT or n >= 0xFFFF:
            eocd64 = out.size
            out.write(struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, 45, 45, 0, 0, n, n, cd_size, cd_offset))
            out.write(struct.pack("<IIQI", 0x07064B50, 0, eocd64, 1))
        out.write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, min(n, 0xFFFF), min(n, 0xFFFF),
                              _field32(cd_size), _field32(cd_offset), 0))
    return {"bytes": out.size, "crc32": f"{out.crc:08x}"}
