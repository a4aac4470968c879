"""Read-table and estimates-table contracts: dataclasses, validation, CSV/Parquet I/O.

File columns of a read table: ``tag,antenna,t,phase,frequency,ax,ay,az,bx,by,bz``
(phase [rad] in [0, 2π), frequency [Hz], ``a*`` antenna phase centre [m] and ``b*`` unit
boresight, both in the world frame). Estimates table columns: see ``ESTIMATE_COLUMNS``.
All writes are atomic (temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

import relock.tabular as tabular
from relock.outfile import atomic_write
from relock.tabular import ReadTableError, Where

TWO_PI = 2.0 * np.pi

READ_COLUMNS = ("tag", "antenna", "t", "phase", "frequency", "ax", "ay", "az", "bx", "by", "bz")
ESTIMATE_COLUMNS = (
    "tag", "antenna", "x", "y", "z", "offset", "ci_x", "ci_y", "ci_z",
    "n_reads", "rms_residual", "reliable", "status",
)
#: Accepted carrier frequencies [Hz]; outside this a value is "unknown" (e.g. given in MHz).
FREQ_MIN_HZ = 1.0e8
FREQ_MAX_HZ = 1.0e10
#: Allowed deviation of |boresight| from 1.
UNIT_TOL = 1e-3
#: Largest |t| [s] (about 300 years: Unix-epoch seconds pass, epoch ms/us/ns do not).
MAX_ABS_T_S = 1.0e10
#: Largest |coordinate| of an antenna position [m] (UTM/ECEF-sized frames pass).
MAX_ABS_POS_M = 1.0e7
#: Antenna ids the estimates table reserves (its fused rows).
RESERVED_ANTENNA_IDS = ("fused",)

__all__ = [
    "ESTIMATE_COLUMNS", "FREQ_MAX_HZ", "FREQ_MIN_HZ", "MAX_ABS_POS_M", "MAX_ABS_T_S",
    "READ_COLUMNS", "RESERVED_ANTENNA_IDS", "UNIT_TOL", "EstimateTable", "ReadTable",
    "ReadTableError", "check_duplicate_reads", "check_frequency", "check_read_arrays",
    "check_time_order", "read_estimates", "read_read_table", "time_backwards_rows",
    "track_ids", "write_estimates", "write_read_table",
]


def check_frequency(f: np.ndarray, where: Where, name: str = "frequency") -> None:
    """Carrier frequencies [Hz] within [FREQ_MIN_HZ, FREQ_MAX_HZ]; MHz and kHz get a hint."""
    bad = ~((f >= FREQ_MIN_HZ) & (f <= FREQ_MAX_HZ))
    if bad.any():
        i = int(np.argmax(bad))
        v = float(f[i])
        hint = (" (looks like MHz; give Hz)" if 1e2 <= v <= 1e4 else
                " (looks like kHz; give Hz)" if 1e5 <= v <= 1e7 else "")
        raise ReadTableError(
            f"{where.at(i)}: column '{name}' is {v!r}{hint}; "
            f"allowed: carrier frequency in Hz within [{FREQ_MIN_HZ:.0e}, {FREQ_MAX_HZ:.0e}]"
        )


def check_read_arrays(cols: dict[str, np.ndarray], source: str, row_base: int = 0,
                      unit: str = "row") -> None:
    """Validate read-table columns; raise ReadTableError naming source, column and row.

    ``row_base`` is added to reported row indices (e.g. 1 for 1-based data rows of a file).
    """
    where = Where(source, unit, row_base)
    n = len(cols["t"])
    for name in ("t", "phase", "frequency", "ax", "ay", "az", "bx", "by", "bz"):
        tabular.finite_or_raise(cols[name], name, where)
    ph = cols["phase"]
    bad = (ph < 0.0) | (ph >= TWO_PI)
    if bad.any():
        i = int(np.argmax(bad))
        hint = " (looks like degrees; give radians)" if 6.3 <= ph[i] <= 360.0 else ""
        raise ReadTableError(
            f"{where.at(i)}: column 'phase' is {float(ph[i])!r} rad{hint}; "
            "allowed: wrapped phase in [0, 2π)"
        )
    check_frequency(cols["frequency"], where)
    t = cols["t"]
    bad = np.abs(t) > MAX_ABS_T_S
    if bad.any():
        i = int(np.argmax(bad))
        hint = " (looks like ms, µs or ns since an epoch; give seconds)" \
            if abs(t[i]) >= 1e11 and abs(t[i]) < 1e20 else ""
        raise ReadTableError(
            f"{where.at(i)}: column 't' is {float(t[i])!r} s{hint}; allowed: |t| <= "
            f"{MAX_ABS_T_S:.0e} s")
    for name in ("ax", "ay", "az"):
        bad = np.abs(cols[name]) > MAX_ABS_POS_M
        if bad.any():
            i = int(np.argmax(bad))
            raise ReadTableError(
                f"{where.at(i)}: column '{name}' is {float(cols[name][i])!r} m; allowed: "
                f"antenna coordinates within ±{MAX_ABS_POS_M:.0e} m")
    b = np.stack([cols["bx"], cols["by"], cols["bz"]], axis=1) if n else np.zeros((0, 3))
    norm = np.linalg.norm(b, axis=1)
    bad = np.abs(norm - 1.0) > UNIT_TOL
    if bad.any():
        i = int(np.argmax(bad))
        raise ReadTableError(
            f"{where.at(i)}: boresight (bx,by,bz) has norm {norm[i]:.6g}; "
            f"allowed: unit vector (|b| within {UNIT_TOL} of 1)"
        )
    for name in ("tag", "antenna"):
        v = cols[name]
        bad = np.char.str_len(v.astype(str)) == 0 if n else np.zeros(0, bool)
        if bad.any():
            i = int(np.argmax(bad))
            raise ReadTableError(
                f"{where.at(i)}: column '{name}' is empty; allowed: a non-empty id"
            )
    for rid in RESERVED_ANTENNA_IDS:
        bad = cols["antenna"] == rid if n else np.zeros(0, bool)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ReadTableError(
                f"{where.at(i)}: column 'antenna' is {rid!r}, a reserved name (the estimates "
                "table uses it for fused rows); allowed: any other id")


def check_duplicate_reads(cols: dict[str, np.ndarray], source: str, row_base: int = 0,
                          unit: str = "row", columns: tuple[str, ...] = READ_COLUMNS) -> None:
    """Refuse reads that repeat an earlier read in every column (a log written twice would
    count each read twice and shrink every CI by a false factor of 1/sqrt(2))."""
    dup = tabular.first_duplicate([cols[c] for c in columns])
    if dup is not None:
        count, first, original = dup
        where = Where(source, unit, row_base)
        raise ReadTableError(
            f"{where.at(first)}: repeats {unit} {original + row_base} exactly ({count} of "
            f"{len(cols[columns[0]])} {unit}s are exact copies of an earlier one); allowed: "
            "each read once")


def check_time_order(cols: dict[str, np.ndarray], source: str, row_base: int = 0,
                     unit: str = "row", name: str = "t") -> None:
    """Raise ReadTableError if t decreases within a (tag, antenna, frequency) track (file order)."""
    tid = track_ids(cols["tag"], cols["antenna"], cols["frequency"])
    bad = time_backwards_rows(tid, cols["t"])
    if bad.size:
        i = int(bad[0])
        raise ReadTableError(
            f"{Where(source, unit, row_base).at(i)}: column '{name}' goes backwards within track "
            f"(tag {tabular.short(str(cols['tag'][i]))}, antenna "
            f"{tabular.short(str(cols['antenna'][i]))}, "
            f"frequency {cols['frequency'][i]:.0f} Hz); "
            "allowed: non-decreasing time within each track"
        )


def track_ids(tag: np.ndarray, antenna: np.ndarray, freq_hz: np.ndarray) -> np.ndarray:
    """(N,) int64 id of the (tag, antenna, frequency) track of each read (sorted key order)."""
    _, ti = np.unique(np.asarray(tag), return_inverse=True)
    _, ai = np.unique(np.asarray(antenna), return_inverse=True)
    _, fi = np.unique(np.asarray(freq_hz), return_inverse=True)
    ti, ai, fi = ti.ravel(), ai.ravel(), fi.ravel()
    key = (ti.astype(np.int64) * (ai.max(initial=0) + 1) + ai) * (fi.max(initial=0) + 1) + fi
    _, tid = np.unique(key, return_inverse=True)
    return tid.ravel().astype(np.int64)


def time_backwards_rows(track: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Indices (in the given order) of reads whose t is earlier than the previous read of the
    same track (int ids ``track``). Shape (K,) int64, sorted."""
    n = len(t_s)
    if n < 2:
        return np.zeros(0, np.int64)
    order = np.argsort(track, kind="stable")
    ts = np.asarray(t_s)[order]
    tr = np.asarray(track)[order]
    back = (tr[1:] == tr[:-1]) & (ts[1:] < ts[:-1])
    return np.sort(order[1:][back]).astype(np.int64)


@dataclass(frozen=True)
class ReadTable:
    """Phase reads with the antenna pose of each read; arrays of length N (validated)."""

    tag: np.ndarray            # (N,) str
    antenna: np.ndarray        # (N,) str, antenna id, e.g. "1"
    t_s: np.ndarray            # (N,) float64 [s]
    phase_rad: np.ndarray      # (N,) float64 in [0, 2π)
    freq_hz: np.ndarray        # (N,) float64 [Hz]
    antenna_pos_m: np.ndarray  # (N, 3) antenna phase centre, world frame [m]
    boresight: np.ndarray      # (N, 3) unit boresight, world frame

    def __post_init__(self) -> None:
        conv: dict[str, Any] = {
            "tag": np.asarray(self.tag).astype(str),
            "antenna": np.asarray(self.antenna).astype(str),
            "t_s": np.asarray(self.t_s, dtype=np.float64),
            "phase_rad": np.asarray(self.phase_rad, dtype=np.float64),
            "freq_hz": np.asarray(self.freq_hz, dtype=np.float64),
            "antenna_pos_m": np.asarray(self.antenna_pos_m, dtype=np.float64),
            "boresight": np.asarray(self.boresight, dtype=np.float64),
        }
        n = conv["t_s"].shape[0]
        for k, v in conv.items():
            want = (n, 3) if k in ("antenna_pos_m", "boresight") else (n,)
            if v.shape != want:
                raise ReadTableError(f"ReadTable: field '{k}' has shape {v.shape}; allowed: {want}")
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        check_read_arrays(self._columns(), "ReadTable")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def _columns(self) -> dict[str, np.ndarray]:
        a, b = self.antenna_pos_m, self.boresight
        return {
            "tag": self.tag, "antenna": self.antenna, "t": self.t_s, "phase": self.phase_rad,
            "frequency": self.freq_hz, "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2],
            "bx": b[:, 0], "by": b[:, 1], "bz": b[:, 2],
        }

    def select(self, mask: np.ndarray) -> ReadTable:
        """Rows where ``mask`` (bool (N,) or index array) selects."""
        return ReadTable(self.tag[mask], self.antenna[mask], self.t_s[mask], self.phase_rad[mask],
                         self.freq_hz[mask], self.antenna_pos_m[mask], self.boresight[mask])


@dataclass(frozen=True)
class EstimateTable:
    """Tag position estimates, arrays of length M (one row per tag and antenna or "fused")."""

    tag: np.ndarray           # (M,) str
    antenna: np.ndarray       # (M,) str: antenna id or "fused"
    x: np.ndarray             # (M,) [m]
    y: np.ndarray             # (M,) [m]
    z: np.ndarray             # (M,) [m]
    offset: np.ndarray        # (M,) phase offset [rad] (of the largest segment), in [0, 2π)
    ci_x: np.ndarray          # (M,) 95% CI half-width [m]; inf = no confidence
    ci_y: np.ndarray          # (M,) [m]
    ci_z: np.ndarray          # (M,) [m]
    n_reads: np.ndarray       # (M,) int64, reads used
    rms_residual: np.ndarray  # (M,) [rad]
    reliable: np.ndarray      # (M,) bool
    status: np.ndarray        # (M,) str: "ok" or a short reason

    def __post_init__(self) -> None:
        m = len(np.asarray(self.tag))
        for f in fields(self):
            v = np.asarray(getattr(self, f.name))
            if f.name in ("tag", "antenna", "status"):
                v = v.astype(str)
            elif f.name == "n_reads":
                v = v.astype(np.int64)
            elif f.name == "reliable":
                v = v.astype(bool)
            else:
                v = v.astype(np.float64)
            if v.shape != (m,):
                raise ReadTableError(
                    f"EstimateTable: field '{f.name}' has shape {v.shape}; allowed: ({m},)")
            v.setflags(write=False)
            object.__setattr__(self, f.name, v)

    def __len__(self) -> int:
        return int(self.tag.shape[0])

    def columns(self) -> dict[str, np.ndarray]:
        """Contract column name -> array."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


# ----------------------------------------------------------------------------- file helpers

def _atomic_write(path: Path, write_fn: Any) -> None:
    atomic_write(path, write_fn)


def _kind(path: Path) -> str:
    suf = path.suffix.lower()
    if suf == ".csv":
        return "csv"
    if suf in (".parquet", ".pq"):
        return "parquet"
    raise ReadTableError(f"{path}: unknown file type '{suf}'; allowed: .csv or .parquet")


def _read_columns(path: Path, kinds: dict[str, str]) -> tabular.Table:
    """A CSV/Parquet table with exactly the columns of ``kinds`` (name -> "id", "number" or
    "bool"), as pyarrow columns."""
    path = Path(path)
    required = tuple(kinds)
    if _kind(path) == "csv":
        tbl = tabular.read_csv(path, what="table")
    else:
        tbl = tabular.read_parquet(path, kinds, what="table")
    tabular.check_columns(tbl, required)
    return tbl


def read_read_table(path: str | os.PathLike[str]) -> ReadTable:
    """Read and validate a read table (.csv or .parquet); raise ReadTableError on bad input.

    Beyond the values (``check_read_arrays``) and time order, the file must have exactly the
    contract's columns, ids without control characters or surrounding spaces (at most
    ``tabular.MAX_ID_CHARS``), and no read repeated exactly (``check_duplicate_reads``).
    """
    path = Path(path)
    src = str(path)
    tbl = _read_columns(path, {c: "id" if c in ("tag", "antenna") else "number"
                               for c in READ_COLUMNS})
    where = Where(src, "row", 1)
    cols: dict[str, np.ndarray] = {}
    for c in READ_COLUMNS:
        if c in ("tag", "antenna"):
            reserved = RESERVED_ANTENNA_IDS if c == "antenna" else ()
            cols[c] = tabular.id_column(tbl.columns[c], c, where, reserved)
        else:
            cols[c] = tabular.float_column(tbl.columns[c], c, where)
    check_read_arrays(cols, src, 1)
    check_duplicate_reads(cols, src, 1)
    check_time_order(cols, src, 1)
    return ReadTable(
        tag=cols["tag"], antenna=cols["antenna"], t_s=cols["t"], phase_rad=cols["phase"],
        freq_hz=cols["frequency"],
        antenna_pos_m=np.stack([cols["ax"], cols["ay"], cols["az"]], axis=1),
        boresight=np.stack([cols["bx"], cols["by"], cols["bz"]], axis=1),
    )


def _write_columns(path: Path, cols: dict[str, np.ndarray]) -> None:
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa

    kind = _kind(path)
    arrays = {}
    for k, v in cols.items():
        if v.dtype.kind in ("U", "S", "O"):
            arrays[k] = pa.array(v.astype(str).tolist(), type=pa.string())
        else:
            arrays[k] = pa.array(v)
    tbl = pa.table(arrays)

    def write(tmp: str) -> None:
        if kind == "csv":
            _write_csv(tmp, cols)
        else:
            # pyarrow on use (see the package docstring): `import relock` stays without it
            import pyarrow.parquet as pq

            pq.write_table(tbl, tmp)

    _atomic_write(path, write)


def _fmt(v: np.ndarray) -> list[str]:
    if v.dtype.kind == "b":
        return ["true" if x else "false" for x in v]
    if v.dtype.kind in ("i", "u"):
        return [str(int(x)) for x in v]
    if v.dtype.kind == "f":
        return [repr(float(x)) for x in v]  # shortest round-trip repr; 'nan', 'inf'
    return [str(x) for x in v]


def _write_csv(tmp: str, cols: dict[str, np.ndarray]) -> None:
    names = list(cols)
    text = [_fmt(np.asarray(cols[n])) for n in names]
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        w.writerows(zip(*text))


def write_read_table(path: str | os.PathLike[str], table: ReadTable) -> None:
    """Write a read table to .csv or .parquet (by suffix), atomically."""
    _write_columns(Path(path), table._columns())


def write_estimates(path: str | os.PathLike[str], est: EstimateTable) -> None:
    """Write an estimates table to .csv or .parquet (by suffix), atomically."""
    _write_columns(Path(path), est.columns())


def read_estimates(path: str | os.PathLike[str]) -> EstimateTable:
    """Read an estimates table (.csv or .parquet)."""
    path = Path(path)
    src = str(path)
    tbl = _read_columns(path, {c: "id" if c in ("tag", "antenna", "status") else
                               "bool" if c == "reliable" else "number"
                               for c in ESTIMATE_COLUMNS})
    where = Where(src, "row", 1)
    kw: dict[str, np.ndarray] = {}
    for c in ESTIMATE_COLUMNS:
        if c in ("tag", "antenna"):
            kw[c] = tabular.id_column(tbl.columns[c], c, where)
        elif c == "status":
            kw[c] = tabular.id_column(tbl.columns[c], c, where)
        elif c == "reliable":
            kw[c] = tabular.bool_column(tbl.columns[c], c, where)
        else:
            kw[c] = tabular.float_column(tbl.columns[c], c, where)
    bad = ~tabular.is_whole(kw["n_reads"]) | (kw["n_reads"] < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise ReadTableError(f"{where.at(i)}: column 'n_reads' is {float(kw['n_reads'][i])!r}; "
                             "allowed: a whole number >= 0")
    kw["n_reads"] = kw["n_reads"].astype(np.int64)
    return EstimateTable(**kw)
