"""The episode log: one row per control step (50 ms), the contract between the envs, the KPIs and the studies.

An :class:`EpisodeLog` holds float64 columns (``LOG_COLUMNS``, units below) plus a ``meta`` dict (scenario name,
seed, sampled event parameters, arbitration name, env version). The env appends one row after every step; the
KPI module reads logs only, so KPIs can be computed for simulated, replayed and recorded human sessions alike.

Frames: ``s`` is the arc length of the ego's centre along the right (ego-direction) lane [m]; ``e_y`` is the
lateral offset of the ego's centre from the right-lane centre, positive to the left (towards the oncoming
lane) [m]. Distances to other vehicles are body-to-body (rectangles) unless named ``gap``.
Missing quantities (no such vehicle, no lateral overlap) are ``inf`` (distances, TTC) — never NaN.

Saved as a compressed ``.npz`` (columns + ``meta`` as JSON) by :meth:`EpisodeLog.save`, the same bytes for the same
log; :meth:`EpisodeLog.load` validates the file and names what is wrong in a corrupt one. A pickled log is those
bytes (what a study's pool worker sends back), decoded when its columns are read.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import io
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.files import load_npz, npz_bytes, write_atomic

__all__ = ["LOG_COLUMNS", "MODE_CODES", "EpisodeLog", "LogFormatError"]

LOG_COLUMNS: dict[str, str] = {
    "t": "time at the end of the step [s]",
    "s": "ego arc length along the right lane [m]",
    "e_y": "ego lateral offset from the right-lane centre, + left [m]",
    "e_psi": "ego heading error to the lane direction, + left [rad]",
    "v_x": "ego longitudinal speed [m/s]",
    "v_y": "ego lateral speed (body frame) [m/s]",
    "yaw_rate": "ego yaw rate ψ̇ [rad/s]",
    "steering_angle": "steering-wheel angle θ [rad]",
    "steering_rate": "steering-wheel rate ω [rad/s]",
    "authority": "haptic authority λ set by the arbitration [N·m]",
    "torque_mpc": "NMPC torque reference T_mpc at the end of the step [N·m]",
    "torque_mpc_rate": "NMPC torque rate Ṫ_mpc over the step [N·m/s]",
    "torque_motor": "EPS motor torque at the column, mean over the step [N·m]",
    "torque_driver": "driver torque on the wheel, mean over the step [N·m]",
    "mode": "arbitration mode code (MODE_CODES)",
    "ey_upper_min": "smallest upper e_y bound over the NMPC horizon this step [m]",
    "nmpc_status": "NMPC status code: 0 ok, 1 fallback (shifted plan), 2 fallback (ramp to 0), -1 not run",
    "nmpc_ms": "NMPC wall time this step [ms] (not reproducible; excluded from hashes)",
    "lead_gap": "bumper-to-bumper gap to the vehicle ahead in the ego lane (truck) [m], inf if none",
    "lead_speed": "speed of that vehicle [m/s], 0 if none",
    "oncoming_gap": "longitudinal gap (bumper to bumper) to the nearest oncoming vehicle ahead [m], inf if none",
    "oncoming_closing_speed": "closing speed to that vehicle [m/s], 0 if none",
    "oncoming_visible": "1 if that vehicle is within the driver's visibility distance",
    "ttc": "time to collision to the nearest vehicle on a collision course with lateral overlap [s], inf if none",
    "ttc_oncoming": "TTC to the nearest oncoming vehicle while laterally overlapping [s], inf otherwise",
    "dtc": "distance between bodies to the nearest other vehicle [m] (0 on contact)",
    "dtc_oncoming": "body distance to the nearest oncoming car [m], inf if none",
    "dtc_moto": "body distance to the motorcycle [m], inf if none",
    "dtc_lead": "body distance to the vehicle ahead in the ego lane [m], inf if none",
    "moto_e_y": "motorcycle lateral offset from the right-lane centre [m], inf if none",
    "crashed": "1 if the ego body touches another vehicle",
    "off_road": "1 if part of the ego body is outside the paved lanes (on the shoulder or beyond)",
    "road_departure": "1 if the ego has left the road completely (body beyond the road edge)",
    "action": "the driver's normalised steering action a ∈ [-1, 1]",
    "pedal": "the driver's longitudinal pedal p ∈ [-1, 1] of the \"+pedal\" action modes (0 in the 1-D modes)",
    "reward": "the step reward",
}

MODE_CODES: dict[str, int] = {"assist": 0, "intervene": 1, "manual": 2, "evade": 3}

_N_COLUMNS = len(LOG_COLUMNS)

_NONREPRODUCIBLE = ("nmpc_ms",)

_MAY_BE_INF = frozenset(k for k, doc in LOG_COLUMNS.items() if "inf" in doc) | {"dtc", "ey_upper_min"}
"""Columns where ±inf is a legal value ("none" distances and TTCs, no bound); the others must be finite."""


class LogFormatError(ValueError):
    """A recorded episode log is corrupt or has the wrong format; the message names the file and the problem."""


class EpisodeLog:
    """Columns of one episode (float64 arrays of equal length) + ``meta``."""

    def __init__(self, meta: Mapping[str, Any] | None = None) -> None:
        self.meta: dict[str, Any] = dict(meta or {})
        self._rows: list[tuple[float, ...]] | None = []
        self._arrays: dict[str, np.ndarray] | None = None
        self._packed: _Packed | None = None     # a log that came back from a pool worker: decoded when read

    # ---------------------------------------------------------------- writing
    def append(self, row: Mapping[str, float]) -> None:
        """Append one step; ``row`` must hold every key of LOG_COLUMNS (extra keys are an error)."""
        if len(row) != len(LOG_COLUMNS):
            missing = sorted(set(LOG_COLUMNS) - set(row))
            extra = sorted(set(row) - set(LOG_COLUMNS))
            raise KeyError(f"EpisodeLog.append: missing {missing}, unknown {extra}")
        rows = self._rows if self._rows is not None else self._unpacked_rows()
        rows.append(tuple(float(row[k]) for k in LOG_COLUMNS))
        self._arrays = None

    def append_values(self, values: tuple[float, ...]) -> None:
        """Append one step given as floats in LOG_COLUMNS order (the env's fast path; only the length is checked)."""
        if len(values) != _N_COLUMNS:
            raise ValueError(f"EpisodeLog.append_values: {len(values)} values, expected {_N_COLUMNS}")
        rows = self._rows if self._rows is not None else self._unpacked_rows()
        rows.append(values)
        self._arrays = None

    # ---------------------------------------------------------------- reading
    def __len__(self) -> int:
        if self._arrays is not None:
            return len(next(iter(self._arrays.values())))
        return len(self._rows) if self._rows is not None else self._packed.rows  # type: ignore[union-attr]

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """All columns as float64 arrays (built once, cached until the next append)."""
        if self._arrays is None:
            if self._rows is None:
                self._arrays = _columns_of(self._packed.npz)  # type: ignore[union-attr]
            else:
                data = np.array(self._rows, dtype=np.float64).reshape(len(self._rows), len(LOG_COLUMNS))
                self._arrays = {k: data[:, i].copy() for i, k in enumerate(LOG_COLUMNS)}
        return self._arrays

    def __getitem__(self, key: str) -> np.ndarray:
        if self._arrays is None and self._rows is None:    # one column of a packed log: decode that one only
            if key not in LOG_COLUMNS:
                raise KeyError(key)
            with np.load(io.BytesIO(self._packed.npz), allow_pickle=False) as data:  # type: ignore[union-attr]
                return np.asarray(data[key], dtype=np.float64)
        return self.columns[key]

    def _unpacked_rows(self) -> list[tuple[float, ...]]:
        """The rows of a packed log, to append to (the packed form no longer describes the log afterwards)."""
        cols = self.columns
        self._rows = [tuple(r) for r in np.column_stack([cols[k] for k in LOG_COLUMNS]).tolist()]
        self._packed = None
        return self._rows

    @classmethod
    def from_columns(cls, columns: Mapping[str, Any], meta: Mapping[str, Any] | None = None,
                     where: str = "EpisodeLog") -> EpisodeLog:
        """Build a log from arrays (e.g. a synthetic log in a test), validating names, lengths and values."""
        missing = sorted(set(LOG_COLUMNS) - set(columns))
        extra = sorted(set(columns) - set(LOG_COLUMNS))
        if missing or extra:
            raise LogFormatError(f"{where}: missing columns {missing}, unknown columns {extra}")
        arrays = {}
        n = None
        for k in LOG_COLUMNS:
            raw = np.asarray(columns[k])
            if raw.dtype.kind not in "biuf":
                raise LogFormatError(f"{where}: column {k!r} must be numeric, got dtype {raw.dtype}")
            a = raw.astype(np.float64)
            if a.ndim != 1:
                raise LogFormatError(f"{where}: column {k!r} must be 1-D, got shape {a.shape}")
            if n is None:
                n = len(a)
            elif len(a) != n:
                raise LogFormatError(f"{where}: column {k!r} has {len(a)} rows, expected {n}")
            if np.isnan(a).any():
                raise LogFormatError(f"{where}: column {k!r} holds NaN at row {int(np.argmax(np.isnan(a)))}")
            if k not in _MAY_BE_INF and np.isinf(a).any():
                raise LogFormatError(f"{where}: column {k!r} holds inf at row {int(np.argmax(np.isinf(a)))}")
            arrays[k] = a.copy()
        log = cls(meta)
        log._arrays = arrays
        log._rows = [tuple(arrays[k][i] for k in LOG_COLUMNS) for i in range(n or 0)]
        return log

    # ---------------------------------------------------------------- pickling (pool workers -> main process)
    def __getstate__(self) -> dict[str, Any]:
        """Meta, the length, the digest and the compressed .npz bytes that :meth:`save` writes: what a pool worker
        sends back. The worker pays the compression and the digest, so the main process only writes the bytes
        (:meth:`save`) and decodes the columns when they are read (the same values bit for bit)."""
        packed = self._packed_now()
        return {"meta": self.meta, "rows": packed.rows, "digest": packed.digest, "npz": packed.npz}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.meta = state["meta"]
        self._arrays = None
        self._packed = None
        if "data" in state:        # pickled by an earlier version: the steps as one float64 block
            self._rows = [tuple(row) for row in np.asarray(state["data"], dtype=np.float64).tolist()]
            return
        self._rows = None
        self._packed = _Packed(_meta_key(self.meta), int(state["rows"]), str(state["digest"]), bytes(state["npz"]))

    def __copy__(self) -> EpisodeLog:
        """An independent log (appending to one leaves the other unchanged) without packing: the rows are
        immutable tuples, so copying the list is enough."""
        return self.__deepcopy__({})

    def __deepcopy__(self, memo: dict[int, Any]) -> EpisodeLog:
        new = EpisodeLog.__new__(EpisodeLog)
        new.meta = copy.deepcopy(self.meta, memo)
        new._rows = None if self._rows is None else list(self._rows)
        new._arrays = None if self._arrays is None else {k: v.copy() for k, v in self._arrays.items()}
        new._packed = self._packed      # frozen
        return new

    def _valid_packed(self) -> _Packed | None:
        """The packed form the log was unpickled from, if it still describes the log (``meta`` unchanged since;
        an append drops it)."""
        packed = self._packed
        return packed if packed is not None and packed.meta_key == _meta_key(self.meta) else None

    def _packed_now(self) -> _Packed:
        """The packed form of the log as it is now (a log is packed anew for every pickling: it may still grow)."""
        packed = self._valid_packed()
        if packed is not None:
            return packed
        return _Packed(_meta_key(self.meta), len(self), self._digest(), npz_bytes(self._npz_arrays()))

    def _npz_arrays(self) -> dict[str, Any]:
        return {"meta": np.array(json.dumps(self.meta, sort_keys=True)), **self.columns}

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | Path) -> Path:
        """Write the compressed .npz atomically (temp file + rename); the same log gives the same bytes."""
        packed = self._valid_packed()
        return write_atomic(path, packed.npz if packed is not None else npz_bytes(self._npz_arrays()))

    @classmethod
    def load(cls, path: str | Path) -> EpisodeLog:
        """Read a log written by :meth:`save`; raise :class:`LogFormatError` naming the file and the problem."""
        cols, meta = load_npz(path, LogFormatError, "episode log")
        return cls.from_columns(cols, meta, where=str(path))

    def digest(self) -> str:
        """SHA-256 over the reproducible columns (bit patterns) and meta: equal logs <=> equal digests."""
        packed = self._valid_packed()
        return packed.digest if packed is not None else self._digest()

    def _digest(self) -> str:
        h = hashlib.sha256()
        for k in LOG_COLUMNS:
            if k in _NONREPRODUCIBLE:
                continue
            h.update(k.encode())
            h.update(np.ascontiguousarray(self.columns[k]).tobytes())
        h.update(_meta_key(self.meta).encode())
        return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class _Packed:
    """A log in the form a pool worker sends it: meta (as :func:`_meta_key`) when packed, length, digest, .npz."""

    meta_key: str
    rows: int
    digest: str
    npz: bytes


def _meta_key(meta: Mapping[str, Any]) -> str:
    """``meta`` as the text the digest hashes (also what tells whether a packed form still holds)."""
    return json.dumps(meta, sort_keys=True, default=str)


def _columns_of(npz: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(npz), allow_pickle=False) as data:
        return {k: np.asarray(data[k], dtype=np.float64) for k in LOG_COLUMNS}
