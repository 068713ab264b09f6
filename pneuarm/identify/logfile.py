"""The identification log: its columns and units, reading and writing it, checking it.

One row per sample, SI units, pressures absolute (eq. 9 uses absolute pressures, §3.1.2):

==============  =====  ========  ==============================================================
column          unit   required  meaning
==============  =====  ========  ==============================================================
``t_s``         s      yes       sample time: strictly increasing, a constant interval that is
                                 a whole number of physics substeps (1 ms = 5 substeps at 5 kHz)
``u_v``         V      yes       valve voltage as applied at the valve over the interval that
                                 starts at this sample
``x_m``         m      yes       piston position from the retracted end cap (0) to the stroke
``p_a_pa``      Pa     yes       cap-side chamber (a) pressure, absolute
``p_b_pa``      Pa     yes       rod-side chamber (b) pressure, absolute
``p_s_pa``      Pa     no        supply pressure after the regulator, absolute
``f_load_n``    N      no        load cell between the rod and the clamp (N, + pushes the rod out)
``phase``       -      yes       ``kind/name``: kind ``clamp`` (the piston blocked), ``free`` (the
                                 piston free), ``move`` (positioning: simulated, not fitted)
==============  =====  ========  ==============================================================

A segment is a run of consecutive rows with the same ``phase`` label. Parquet (``.parquet``)
or CSV (``.csv``, a header row of column names) are read; ``write_log`` writes either.
Every check names the column and what is wrong (``LogError``, a ``ValueError``).
"""

from __future__ import annotations

import csv
import difflib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pneuarm.identify.program import KINDS


@dataclass(frozen=True)
class Column:
    """One log column: name, unit, whether a log must have it, what it holds."""

    name: str
    unit: str
    required: bool
    meaning: str


COLUMNS = (
    Column("t_s", "s", True, "sample time, strictly increasing, constant interval (a whole number of physics substeps)"),
    Column("u_v", "V", True, "valve voltage as applied at the valve from this sample to the next"),
    Column("x_m", "m", True, "piston position from the retracted end cap (0) to the stroke"),
    Column("p_a_pa", "Pa", True, "cap-side chamber (a) pressure, absolute"),
    Column("p_b_pa", "Pa", True, "rod-side chamber (b) pressure, absolute"),
    Column("p_s_pa", "Pa", False, "supply pressure after the regulator, absolute"),
    Column("f_load_n", "N", False, "load cell between the rod and the clamp (+ pushes the rod out)"),
    Column("phase", "-", True, "segment label kind/name, kind = clamp | free | move"),
)
NUMERIC = tuple(c.name for c in COLUMNS if c.name != "phase")
PRESSURES = ("p_a_pa", "p_b_pa", "p_s_pa")
MIN_SAMPLES = 500  # assumed: half a second at 1 kHz, the shortest log anything can be fitted on
CLAMP_TRAVEL_MAX_M = 5e-4  # assumed: a clamped piston that moves more than 0.5 mm is not clamped
INTERVAL_TOLERANCE = 0.01  # assumed: sample intervals may jitter by 1 % of their median


class LogError(ValueError):
    """A log that cannot be identified from: the message names the column and the problem."""


@dataclass
class Log:
    """A log's columns (``COLUMNS``), its metadata (Parquet key-value pairs) and its source."""

    columns: dict[str, np.ndarray]
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "log"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(self.columns["t_s"])

    @property
    def interval_s(self) -> float:
        """The median sample interval."""
        return float(np.median(np.diff(self.columns["t_s"])))

    def segments(self) -> list[tuple[int, int, str]]:
        """(first row, end row, label) of every run of rows with the same phase label."""
        labels = self.columns["phase"]
        cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        starts = np.r_[0, cut]
        ends = np.r_[cut, len(labels)]
        return [(int(a), int(b), str(labels[a])) for a, b in zip(starts, ends)]


@dataclass(frozen=True)
class LogLimits:
    """What a log of this cylinder may contain: its stroke, valve range, atmosphere, substep."""

    stroke_m: float
    u_min_v: float
    u_max_v: float
    p_atm_pa: float
    substep_s: float


def read_log(path: str | Path) -> Log:
    """A log from a ``.parquet`` or ``.csv`` file (columns as read; ``check_log`` checks them)."""
    path = Path(path)
    where = f"log {str(path)!r}"
    if path.suffix.lower() not in (".parquet", ".csv"):
        raise LogError(f"{where}: must end in .parquet or .csv")
    if not path.is_file():
        raise LogError(f"{where}: no such file")
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(path)
        except Exception as exc:  # noqa: BLE001 (pyarrow's errors: one line naming the file)
            raise LogError(f"{where}: not a readable Parquet file ({type(exc).__name__}: {exc})") from None
        cols = {}
        for name in table.column_names:
            values = table.column(name).to_pylist()
            cols[name] = np.array(values, dtype=object)
        meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
        return _typed(Log(cols, meta, str(path)))
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{where}: cannot read it as text ({exc})") from None
    if not rows:
        raise LogError(f"{where}: empty (a header row of column names, then one row per sample)")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if r]
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise LogError(f"{where}: row {i + 1} has {len(r)} fields, the header {len(header)}")
    cols = {h: np.array([r[k].strip() for r in body], dtype=object) for k, h in enumerate(header)}
    return _typed(Log(cols, {}, str(path)))


def _typed(log: Log) -> Log:
    """Numeric columns as float arrays (an error naming the column and row otherwise)."""
    for name, values in list(log.columns.items()):
        if name == "phase":
            log.columns[name] = np.array([str(v) for v in values])
            continue
        if name not in NUMERIC:
            continue
        out = np.empty(len(values))
        for i, v in enumerate(values):
            try:
                if isinstance(v, bool) or v is None or (isinstance(v, str) and not v):
                    raise ValueError
                out[i] = float(v)
            except (TypeError, ValueError):
                raise LogError(f"{log.source}: column {name!r}: row {i + 1} holds {v!r}, not a number") from None
        log.columns[name] = out
    return log


def write_log(log: Log, path: str | Path) -> Path:
    """Write ``log`` to ``path`` (Parquet with its metadata, or CSV by the suffix)."""
    path = Path(path)
    order = [c.name for c in COLUMNS if c.name in log.columns]
    if path.suffix.lower() == ".csv":
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(order)
            for i in range(len(log)):
                w.writerow([log.columns[n][i] if n == "phase" else f"{log.columns[n][i]:.9g}" for n in order])
        return path
    from pneuarm.sim.record import write_parquet

    return write_parquet({n: log.columns[n] for n in order}, path, log.metadata)


def check_log(log: Log, limits: LogLimits) -> Log:
    """``log`` if every column is present, finite, in SI units and consistent; else ``LogError``.

    Checks, each naming the column: required columns present and no unknown ones (the nearest
    known name suggested), finite numbers, at least ``MIN_SAMPLES`` rows, time strictly
    increasing at a constant interval of whole substeps, pressures absolute pascals (not bar,
    kPa or gauge), positions in metres inside the stroke, voltages inside the valve's range,
    phase labels of a known kind, clamped segments that do not move.
    """
    src, cols = log.source, log.columns
    known = [c.name for c in COLUMNS]
    absent = [k for k in known if k not in cols]  # a misnamed column is one of these
    for name in cols:
        if name not in known:
            close = ([k for k in absent if k.startswith(name) or name.startswith(k)]
                     or difflib.get_close_matches(name, absent, n=1, cutoff=0.5))
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise LogError(f"{src}: column {name!r} is not a log column{hint}; the columns are {known}")
    for c in COLUMNS:
        if c.required and c.name not in cols:
            raise LogError(f"{src}: column {c.name!r} is missing ({c.meaning}, {c.unit}); the log has {list(cols)}")
    n = len(cols["t_s"])
    if n < MIN_SAMPLES:
        raise LogError(f"{src}: column 't_s': the log has {n} samples; identification needs at least {MIN_SAMPLES}")
    for name in NUMERIC:
        if name in cols:
            bad = np.flatnonzero(~np.isfinite(cols[name]))
            if len(bad):
                raise LogError(f"{src}: column {name!r}: {len(bad)} values are NaN or infinite, the first in "
                               f"row {bad[0] + 1}")
    _check_time(src, cols["t_s"], limits.substep_s)
    for name in PRESSURES:
        if name in cols:
            _check_pressure(src, name, cols[name], limits.p_atm_pa)
    _check_position(src, cols["x_m"], limits.stroke_m)
    u = cols["u_v"]
    if u.min() < limits.u_min_v - 0.05 or u.max() > limits.u_max_v + 0.05:
        raise LogError(f"{src}: column 'u_v': values {u.min():.4g} to {u.max():.4g} V lie outside the valve's range "
                       f"[{limits.u_min_v:g}, {limits.u_max_v:g}] V")
    _check_phases(src, log)
    return log


def _check_time(src: str, t: np.ndarray, substep_s: float) -> None:
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if len(bad):
        i = bad[0] + 1
        raise LogError(f"{src}: column 't_s': time does not increase at row {i + 1} "
                       f"({t[i]:.6g} s after {t[i - 1]:.6g} s)")
    med = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - med) > INTERVAL_TOLERANCE * med)
    if len(off):
        i = off[0] + 1
        raise LogError(f"{src}: column 't_s': the sample interval is {med:.6g} s but {dt[off[0]]:.6g} s at row "
                       f"{i + 1}; the identifier needs a constant rate (resample the log)")
    ratio = med / substep_s
    if abs(ratio - round(ratio)) > 1e-3 * ratio or round(ratio) < 1:
        raise LogError(f"{src}: column 't_s': the sample interval {med:.6g} s is not a whole number of "
                       f"physics substeps of {substep_s:g} s")


def _check_pressure(src: str, name: str, p: np.ndarray, p_atm: float) -> None:
    lo, hi = float(p.min()), float(p.max())
    what = f"{src}: column {name!r}: values {lo:.4g} to {hi:.4g}"
    if hi < 100.0:
        raise LogError(f"{what} look like bar (or MPa); the log needs absolute pascals (1 bar = 1e5 Pa)")
    if hi < 5000.0:
        raise LogError(f"{what} look like kPa (or psi); the log needs absolute pascals")
    if lo < 0.5 * p_atm:
        raise LogError(f"{what} Pa go far below the atmosphere ({p_atm:g} Pa): gauge pressure? The log "
                       f"needs absolute pascals (add the atmospheric pressure)")
    if hi > 5e6:
        raise LogError(f"{what} Pa exceed 50 bar: not absolute pascals of a pneumatic cylinder")


def _check_position(src: str, x: np.ndarray, stroke_m: float) -> None:
    lo, hi = float(x.min()), float(x.max())
    if hi > 2.0 and hi < 2000.0 * stroke_m:
        raise LogError(f"{src}: column 'x_m': values {lo:.4g} to {hi:.4g} look like millimetres; "
                       f"the log needs metres (the stroke is {stroke_m:g} m)")
    margin = 0.02 * stroke_m + 1e-3
    if lo < -margin or hi > stroke_m + margin:
        raise LogError(f"{src}: column 'x_m': values {lo:.4g} to {hi:.4g} m leave the stroke [0, {stroke_m:g}] m "
                       "(x is measured from the retracted end cap; is the stroke set right?)")


def _check_phases(src: str, log: Log) -> None:
    x, t = log.columns["x_m"], log.columns["t_s"]
    for a, b, label in log.segments():
        kind = label.split("/", 1)[0]
        if kind not in KINDS or "/" not in label:
            raise LogError(f"{src}: column 'phase': row {a + 1} has label {label!r}; a label is kind/name with "
                           f"kind one of {list(KINDS)}")
        if kind == "clamp":
            travel = float(x[a:b].max() - x[a:b].min())
            if travel > CLAMP_TRAVEL_MAX_M:
                raise LogError(f"{src}: column 'x_m': in phase {label!r} (t = {t[a]:.4g}-{t[b - 1]:.4g} s) the clamped "
                               f"piston moves by {1e3 * travel:.3g} mm (at most {1e3 * CLAMP_TRAVEL_MAX_M:g} mm)")

