"""Generic IMU recordings: the :class:`ImuRecording` type and a CSV reader.

:class:`ImuRecording` is the general in-memory form of one IMU's samples, with
the same attribute names as :class:`~wsnmocap.io.broad.BroadTrial` (``name``,
``gyr``, ``acc``, ``mag``, ``quat_ref``, ``pos``, ``movement``, ``rate``,
``dt``, ``time``, ``len()``), so code written for BROAD trials runs on any
recording. Differences: ``mag``, ``quat_ref``, ``pos`` and ``movement`` may be
``None`` (not recorded), and ``t`` holds real timestamps (s) that need not be
evenly spaced or start at 0; ``rate`` is then the nominal rate.

:func:`load_csv` reads a delimited text file with a column mapping and unit
declarations and converts everything to SI (rad/s, m/s², µT, s).

This module depends only on numpy and the standard library.
"""

from __future__ import annotations

import csv as _csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..arrays import as_rows

__all__ = [
    "ImuRecording",
    "load_csv",
    "STANDARD_GRAVITY",
    "GYR_UNITS",
    "ACC_UNITS",
    "MAG_UNITS",
    "TIME_UNITS",
]

#: Standard gravity (m/s²) used to convert accelerometer readings in g.
STANDARD_GRAVITY = 9.80665

#: Accepted unit names and their factor to SI, per quantity.
GYR_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0, "dps": np.pi / 180.0, "°/s": np.pi / 180.0}
ACC_UNITS = {"m/s²": 1.0, "m/s^2": 1.0, "m/s2": 1.0, "g": STANDARD_GRAVITY, "mg": STANDARD_GRAVITY / 1000.0}
MAG_UNITS = {
    "µT": 1.0,  # micro sign U+00B5
    "μT": 1.0,  # Greek mu U+03BC, which keyboards often produce instead
    "uT": 1.0,
    "nT": 1e-3,
    "mT": 1e3,
    "T": 1e6,
    "gauss": 100.0,
    "G": 100.0,
    "mG": 0.1,
    "mgauss": 0.1,
}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "ns": 1e-9}

_UNIT_TABLES = {"gyr": GYR_UNITS, "acc": ACC_UNITS, "mag": MAG_UNITS, "time": TIME_UNITS}
_SI_UNIT = {"gyr": "rad/s", "acc": "m/s²", "mag": "µT", "time": "s"}
# Quantity -> number of columns it takes.
_WIDTH = {"gyr": 3, "acc": 3, "mag": 3, "quat_ref": 4, "pos": 3, "movement": 1}
_TRUE = {"1", "true", "t", "yes", "y"}
_FALSE = {"0", "false", "f", "no", "n"}


@dataclass(frozen=True, eq=False)
class ImuRecording:
    """One IMU's samples in SI units, optionally with ground truth.

    Attributes
    ----------
    name : str
        A label (e.g. the file name without suffix).
    t : ndarray (N,) float64
        Sample times, s, strictly increasing (not necessarily from 0 or evenly spaced).
    gyr, acc : ndarray (N, 3) float64
        Angular rate (rad/s) and specific force (m/s²), sensor frame.
    mag : ndarray (N, 3) float64 or None
        Magnetic field (µT), sensor frame; None when not recorded.
    quat_ref : ndarray (N, 4) float64 or None
        Ground-truth orientation, Hamilton, scalar first ``[w, x, y, z]``,
        rotating sensor-frame vectors into ENU; NaN rows where missing.
    pos : ndarray (N, 3) float64 or None
        Reference position, m.
    movement : ndarray (N,) bool or None
        Samples that count for error metrics (None: all of them).
    rate : float
        Nominal sampling rate, Hz (``1 / median(diff(t))`` unless given).
    info : str
        Free text.
    path : Path or None
        The file read, if any.

    Same attribute names as :class:`~wsnmocap.io.broad.BroadTrial`, plus
    ``t``; ``time`` is an alias of ``t`` and ``dt`` is ``1 / rate``.
    Arrays are validated and converted (float64, C-contiguous) on creation;
    ``ValueError`` names the field that does not fit.
    """

    name: str
    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray | None = None
    quat_ref: np.ndarray | None = None
    movement: np.ndarray | None = None
    rate: float | None = None
    pos: np.ndarray | None = None
    info: str = ""
    path: Path | None = None

    def __post_init__(self):
        gyr = as_rows(self.gyr, "gyr", 3)
        n = gyr.shape[0]
        fix = {"gyr": gyr, "acc": as_rows(self.acc, "acc", 3, n)}
        for key, width in (("mag", 3), ("quat_ref", 4), ("pos", 3)):
            v = getattr(self, key)
            if v is not None:
                fix[key] = as_rows(v, key, width, n)
        t = np.ascontiguousarray(self.t, dtype=np.float64)
        if t.shape != (n,):
            raise ValueError(f"t must have shape ({n},) like gyr, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t must be finite")
        if n > 1 and np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0)) + 1
            raise ValueError(f"t must be strictly increasing; sample {k} ({t[k]} s) is not after sample {k - 1} ({t[k - 1]} s)")
        fix["t"] = t
        if self.movement is not None:
            mv = np.asarray(self.movement)
            if mv.shape != (n,):
                raise ValueError(f"movement must have shape ({n},), got {mv.shape}")
            if mv.dtype != bool:
                if mv.dtype.kind not in "biuf" or np.any((mv != 0) & (mv != 1)):
                    raise ValueError("movement must be boolean (or 0/1)")
            fix["movement"] = np.ascontiguousarray(mv, dtype=bool)
        if self.rate is None:
            if n < 2:
                raise ValueError("rate is needed for a recording of fewer than two samples")
            rate = 1.0 / float(np.median(np.diff(t)))
        else:
            try:
                rate = float(self.rate)
            except (TypeError, ValueError):
                raise ValueError(f"rate must be a positive number of Hz, got {self.rate!r}") from None
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number of Hz, got {self.rate!r}")
        fix["rate"] = rate
        if self.path is not None:
            fix["path"] = Path(self.path)
        for key, value in fix.items():
            object.__setattr__(self, key, value)

    def __len__(self) -> int:
        return len(self.gyr)

    @property
    def dt(self) -> float:
        """Nominal sample period ``1 / rate``, s."""
        return 1.0 / self.rate

    @property
    def time(self) -> np.ndarray:
        """Sample times ``(N,)``, s (the same array as ``t``)."""
        return self.t

    @classmethod
    def from_trial(cls, trial) -> "ImuRecording":
        """An :class:`ImuRecording` of any trial-like object (e.g. a ``BroadTrial``).

        Takes ``name``, ``gyr``, ``acc``, ``rate`` and, where present, ``mag``,
        ``quat_ref`` (scalar first, sensor to ENU), ``pos``, ``movement``,
        ``info``, ``path``; times from ``t`` or else ``time``.
        """
        t = getattr(trial, "t", None)
        if t is None:
            t = trial.time
        return cls(
            name=str(getattr(trial, "name", "")),
            t=t,
            gyr=trial.gyr,
            acc=trial.acc,
            mag=getattr(trial, "mag", None),
            quat_ref=getattr(trial, "quat_ref", None),
            movement=getattr(trial, "movement", None),
            rate=trial.rate,
            pos=getattr(trial, "pos", None),
            info=str(getattr(trial, "info", "") or ""),
            path=getattr(trial, "path", None),
        )


# ------------------------------------------------------------------ CSV reader
def _unit_factor(key: str, units: dict) -> float:
    unit = units.get(key, _SI_UNIT[key])
    table = _UNIT_TABLES[key]
    if not isinstance(unit, str) or unit.strip() not in table:
        raise ValueError(f"unknown unit {unit!r} for {key!r}; choose one of {', '.join(table)}")
    return float(table[unit.strip()])


def _check_units(units) -> dict:
    if units is None:
        return {}
    if not isinstance(units, dict):
        raise ValueError(f"units must be a dict such as {{'gyr': 'deg/s'}}, got {type(units).__name__}")
    for key in units:
        if key not in _UNIT_TABLES:
            raise ValueError(f"units has unknown key {key!r}; keys are {', '.join(_UNIT_TABLES)}")
    return units


def _check_columns(columns) -> dict[str, list]:
    if not isinstance(columns, dict):
        raise ValueError("columns must be a dict such as {'gyr': ['gx', 'gy', 'gz'], 'acc': [...]}")
    out = {}
    for key, spec in columns.items():
        if key not in _WIDTH:
            raise ValueError(f"columns has unknown key {key!r}; keys are {', '.join(_WIDTH)} (time: time_column=)")
        names = [spec] if isinstance(spec, (str, int)) else list(spec)
        if len(names) != _WIDTH[key]:
            raise ValueError(f"columns[{key!r}] must name {_WIDTH[key]} column(s), got {names!r}")
        for c in names:
            if not isinstance(c, (str, int)) or isinstance(c, bool):
                raise ValueError(f"columns[{key!r}]: column {c!r} must be a header name or a 0-based index")
        out[key] = names
    for key in ("gyr", "acc"):
        if key not in out:
            raise ValueError(f"columns must map {key!r} to its three columns")
    return out


def _read_rows(path: Path, delimiter: str, comment: str | None, skip_rows: int, header: bool):
    """(header fields or None, list of (line number, fields)); blank and comment lines dropped."""
    rows = []
    head = None
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = _csv.reader(fh, delimiter=delimiter)
            line_before = 0
            for fields in reader:
                line = line_before + 1  # first physical line of this record
                line_before = reader.line_num
                if line <= skip_rows:
                    continue
                if not fields or all(not f.strip() for f in fields):
                    continue
                if comment and fields[0].lstrip().startswith(comment):
                    continue
                fields = [f.strip() for f in fields]
                if header and head is None:
                    head = fields
                    continue
                rows.append((line, fields))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc})") from exc
    except _csv.Error as exc:
        raise ValueError(f"{path}: malformed CSV ({exc})") from exc
    if header and head is None:
        raise ValueError(f"{path}: no header line found")
    return head, rows


def _resolve_column(col, head: list[str] | None, path: Path, key: str) -> tuple[int, str]:
    if isinstance(col, int):
        if col < 0:
            raise ValueError(f"columns[{key!r}]: index {col} must be >= 0")
        label = head[col] if head is not None and col < len(head) else f"#{col}"
        return col, label
    if head is None:
        raise ValueError(f"columns[{key!r}]: column {col!r} given by name but the file has no header (header=False)")
    hits = [i for i, h in enumerate(head) if h == col]
    if not hits:
        raise ValueError(f"{path}: column {col!r} (for {key!r}) not in the header; columns are {head}")
    if len(hits) > 1:
        raise ValueError(f"{path}: column {col!r} (for {key!r}) appears {len(hits)} times in the header")
    return hits[0], col


def _column_values(rows, idx: int, label: str, path: Path, allow_empty: bool) -> np.ndarray:
    cells = []
    for line, fields in rows:
        if idx >= len(fields):
            raise ValueError(f"{path}: line {line} has {len(fields)} fields, too few for column {label!r}")
        cells.append(fields[idx])
    if allow_empty:
        cells = ["nan" if c == "" else c for c in cells]
    try:
        return np.array(cells, dtype=np.float64)
    except ValueError:
        pass
    for (line, _), cell in zip(rows, cells):  # find the culprit for the message
        try:
            float(cell)
        except ValueError:
            what = "empty cell" if cell == "" else f"non-numeric value {cell!r}"
            raise ValueError(f"{path}: line {line}, column {label!r}: {what}") from None
    raise ValueError(f"{path}: column {label!r}: cannot convert to numbers")  # pragma: no cover


def _bool_values(rows, idx: int, label: str, path: Path) -> np.ndarray:
    out = np.empty(len(rows), dtype=bool)
    for k, (line, fields) in enumerate(rows):
        if idx >= len(fields):
            raise ValueError(f"{path}: line {line} has {len(fields)} fields, too few for column {label!r}")
        cell = fields[idx].lower()
        if cell in _TRUE:
            out[k] = True
        elif cell in _FALSE:
            out[k] = False
        else:
            raise ValueError(f"{path}: line {line}, column {label!r}: {fields[idx]!r} is not a boolean (0/1, true/false)")
    return out


def _check_arguments(p: Path, columns, units, rate, time_column, delimiter, skip_rows):
    """(columns, units, SI factors, rate or None) of :func:`load_csv`'s arguments, checked in order."""
    if not p.is_file():
        raise FileNotFoundError(f"CSV file not found: {p}")
    cols = _check_columns(columns)
    units = _check_units(units)
    factors = {key: _unit_factor(key, units) for key in ("gyr", "acc", "mag", "time")}
    if rate is None and time_column is None:
        raise ValueError("give rate (Hz) or time_column (timestamps); neither was given")
    if rate is not None:
        try:
            rate = float(rate)
        except (TypeError, ValueError):
            raise ValueError(f"rate must be a positive number of Hz, got {rate!r}") from None
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    if not isinstance(delimiter, str) or len(delimiter) != 1:
        raise ValueError(f"delimiter must be one character, got {delimiter!r}")
    if not isinstance(skip_rows, int) or skip_rows < 0:
        raise ValueError(f"skip_rows must be an integer >= 0, got {skip_rows!r}")
    return cols, units, factors, rate


def _quantities(cols: dict, rows, head, p: Path, factors: dict) -> dict:
    """Quantity -> SI array of every column group in ``cols``."""
    data = {}
    for key, names in cols.items():
        resolved = [_resolve_column(c, head, p, key) for c in names]
        if key == "movement":
            data[key] = _bool_values(rows, *resolved[0], p)
            continue
        allow_empty = key in ("quat_ref", "pos")
        arr = np.column_stack([_column_values(rows, i, label, p, allow_empty) for i, label in resolved])
        if key in factors:
            arr = arr * factors[key]
        if key == "quat_ref":
            # Partially missing rows mean no reference at that sample.
            bad = ~np.all(np.isfinite(arr), axis=1)
            arr[bad] = np.nan
        data[key] = arr
    return data


def _sample_times(time_column, rows, head, p: Path, rate, factor: float, units: dict) -> np.ndarray:
    """Times (s) of the time column: finite, strictly increasing, agreeing with ``rate`` if given.

    Without a time column the samples are evenly spaced at ``rate`` from t = 0.
    """
    n = len(rows)
    if time_column is None:
        return np.arange(n) / rate
    ti, tlabel = _resolve_column(time_column, head, p, "time")
    t = _column_values(rows, ti, tlabel, p, allow_empty=False) * factor
    bad = ~np.isfinite(t)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(f"{p}: line {rows[k][0]}, column {tlabel!r}: time {t[k]} is not finite")
    step = np.diff(t)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0)) + 1
        raise ValueError(
            f"{p}: line {rows[k][0]}, column {tlabel!r}: time is not increasing "
            f"({t[k]} s after {t[k - 1]} s on line {rows[k - 1][0]})"
        )
    if rate is not None and n > 1:
        median = float(np.median(step))
        if abs(median * rate - 1.0) > 0.1:
            raise ValueError(
                f"{p}: column {tlabel!r}: median interval {median:g} s does not match rate {rate:g} Hz; "
                f"check units['time'] (now {units.get('time', 's')!r}) or rate"
            )
    if rate is None and n < 2:
        raise ValueError(f"{p}: one data row: give rate to know its sampling rate")
    return t


def load_csv(
    path,
    columns: dict,
    units: dict | None = None,
    *,
    rate: float | None = None,
    time_column: str | int | None = None,
    delimiter: str = ",",
    header: bool = True,
    comment: str | None = "#",
    skip_rows: int = 0,
    name: str | None = None,
) -> ImuRecording:
    """Read an IMU recording from a delimited text file, converting to SI.

    Parameters
    ----------
    path : str or Path
        The file (UTF-8, optional BOM).
    columns : dict
        Quantity -> column names (header names, or 0-based indices): ``"gyr"``,
        ``"acc"`` (required, three each, x y z), ``"mag"`` (three),
        ``"quat_ref"`` (four, in the order w x y z; the quaternion must be
        Hamilton, rotating sensor-frame vectors into ENU — convert other
        conventions with :mod:`wsnmocap.frames` afterwards), ``"pos"`` (three,
        m), ``"movement"`` (one, 0/1 or true/false).
    units : dict, optional
        ``{"gyr": "rad/s" | "deg/s" | "dps", "acc": "m/s²" | "m/s^2" | "g" | "mg",
        "mag": "µT" | "uT" | "nT" | "mT" | "T" | "gauss" | "G" | "mG",
        "time": "s" | "ms" | "us" | "ns"}``; SI when a key is absent. ``g`` is
        standard gravity 9.80665 m/s².
    rate : float, optional
        Sampling rate, Hz. Without ``time_column`` the samples are taken as
        evenly spaced at ``rate`` from t = 0.
    time_column : str or int, optional
        Column of timestamps (unit ``units["time"]``), strictly increasing.
        With ``rate`` as well, ``rate`` is the nominal rate and must agree with
        the median interval within 10 % (catches a wrong time unit).
    delimiter, header, comment, skip_rows :
        One-character field delimiter; whether the first data line is a header
        of column names; lines whose first field starts with ``comment`` are
        skipped (``None``: none); lines skipped before anything is read.
    name : str, optional
        Recording name (default: the file name without suffix).

    Cells must be numbers (``nan`` allowed); an empty cell is an error except
    in ``quat_ref`` and ``pos`` columns, where it means "no reference" (NaN).
    Any problem raises ``ValueError`` naming the column, unit or line; nothing
    is returned unless the whole file was read.
    """
    p = Path(path)
    cols, units, factors, rate = _check_arguments(p, columns, units, rate, time_column, delimiter, skip_rows)
    head, rows = _read_rows(p, delimiter, comment, skip_rows, header)
    if not rows:
        raise ValueError(f"{p}: no data rows")
    data = _quantities(cols, rows, head, p, factors)
    t = _sample_times(time_column, rows, head, p, rate, factors["time"], units)
    # data holds gyr, acc and whichever of mag, quat_ref, movement, pos the columns name.
    return ImuRecording(name=p.stem if name is None else str(name), t=t, rate=rate, path=p, **data)
