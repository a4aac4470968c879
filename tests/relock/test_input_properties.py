"""Property-based tests (hypothesis, derandomized: the same examples on every run) over
everything a user feeds relock: the read table (CSV and Parquet), and the importer's log,
trajectory and mounts through the command line's entry point.

The rule: each call either succeeds or refuses with one ReadTableError line (exit 2 through
``relock.cli.main``); never another exception; the input files are left as they were; and
whatever is accepted satisfies the contract (it reads back to the same table).
"""

import contextlib
import hashlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from relock.cli import main
from relock.io import (
    READ_COLUMNS,
    ReadTable,
    ReadTableError,
    read_read_table,
    write_read_table,
)

_BASE = settings(derandomize=True, database=None, deadline=None, print_blob=False,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def props(n: int) -> settings:
    """Derandomized (the same examples every run), no example database, ``n`` examples."""
    return settings(_BASE, max_examples=n)


pytestmark = pytest.mark.slow  # each property runs tens of examples (seconds)

# ------------------------------------------------------------------------ strategies

_ID_CHARS = st.characters(codec="utf-8", exclude_categories=("Cc", "Cs", "Zl", "Zp"))
_IDS = st.text(_ID_CHARS, min_size=1, max_size=24).filter(
    lambda s: s == s.strip() and s != "fused" and not any(0x80 <= ord(c) <= 0x9F for c in s))
_FINITE = {"allow_nan": False, "allow_infinity": False}


@st.composite
def read_tables(draw, max_rows: int = 25) -> ReadTable:
    """Valid read tables: any ids (commas, quotes, digits with leading zeros, non-ASCII),
    any floats within the contract, strictly increasing time (no two reads alike)."""
    n = draw(st.integers(0, max_rows))
    tags = draw(st.lists(_IDS, min_size=1, max_size=3, unique=True))
    ants = draw(st.lists(_IDS, min_size=1, max_size=2, unique=True))
    steps = draw(st.lists(st.floats(1e-6, 10.0, **_FINITE), min_size=n, max_size=n))
    t0 = draw(st.floats(-1e9, 1e9, **_FINITE))
    t = t0 + np.cumsum(np.asarray(steps, float)) if n else np.zeros(0)
    t = np.maximum.accumulate(t)
    if n > 1 and np.any(np.diff(t) <= 0):  # cumsum rounding at large t0: start at zero
        t = np.cumsum(np.asarray(steps, float))
    row = st.tuples(st.sampled_from(tags), st.sampled_from(ants),
                    st.floats(0.0, 2 * np.pi, exclude_max=True, **_FINITE),
                    st.floats(1e8, 1e10, **_FINITE),
                    st.tuples(*[st.floats(-1e7, 1e7, **_FINITE)] * 3),
                    st.tuples(*[st.floats(-1.0, 1.0, **_FINITE)] * 3).filter(
                        lambda b: np.linalg.norm(b) > 0.1))
    rows = draw(st.lists(row, min_size=n, max_size=n))
    b = np.array([r[5] for r in rows], float).reshape(n, 3)
    b = b / np.linalg.norm(b, axis=1, keepdims=True) if n else b
    return ReadTable(
        tag=np.array([r[0] for r in rows], dtype=str), antenna=np.array([r[1] for r in rows],
                                                                        dtype=str),
        t_s=t, phase_rad=np.array([r[2] for r in rows], float),
        freq_hz=np.array([r[3] for r in rows], float),
        antenna_pos_m=np.array([r[4] for r in rows], float).reshape(n, 3), boresight=b)


NASTY = ["", "nan", "inf", "-inf", "1e400", "-1e308", "0x1", "True", "fused", " 1", "é",
         '"', ",", "\n", "\r\n", "\x00", "\x1b", "\ufeff", "9" * 400, "T" * 300, "-0.0",
         "6.283185307179586", "866", "1e15", "tag", "antenna", "phase"]


@st.composite
def mutated(draw, text: str) -> bytes:
    """A valid text file, broken by a few random edits: bytes replaced, deleted or
    inserted; lines duplicated, swapped or dropped; a nasty token put into a field."""
    data = bytearray(text.encode())
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["bytes", "delete", "token", "dupline", "swap", "dropline",
                                   "latin1", "digit", "digit"]))
        lines = bytes(data).split(b"\n")
        digits = [i for i, c in enumerate(data) if 0x30 <= c <= 0x39]
        if op == "digit" and digits:  # a number changed: often still valid
            i = draw(st.sampled_from(digits))
            data[i] = draw(st.integers(0x30, 0x39))
        elif op == "bytes":
            i = draw(st.integers(0, max(len(data) - 1, 0)))
            data[i:i + 1] = draw(st.binary(min_size=1, max_size=4))
        elif op == "delete":
            i = draw(st.integers(0, max(len(data) - 1, 0)))
            del data[i:i + draw(st.integers(1, 40))]
        elif op == "latin1":
            i = draw(st.integers(0, max(len(data) - 1, 0)))
            data[i:i] = b"\xe9"
        elif op in ("dupline", "swap", "dropline") and len(lines) > 2:
            i = draw(st.integers(0, len(lines) - 2))
            j = draw(st.integers(0, len(lines) - 2))
            if op == "dupline":
                lines.insert(j, lines[i])
            elif op == "swap":
                lines[i], lines[j] = lines[j], lines[i]
            else:
                del lines[i]
            data = bytearray(b"\n".join(lines))
        else:  # token into a random field of a random line
            i = draw(st.integers(0, max(len(lines) - 1, 0)))
            sep = b"," if b"," in lines[i] else b" "
            fields = lines[i].split(sep)
            k = draw(st.integers(0, max(len(fields) - 1, 0)))
            fields[k] = draw(st.sampled_from(NASTY)).encode()
            lines[i] = sep.join(fields)
            data = bytearray(b"\n".join(lines))
    return bytes(data)


def _digest(paths) -> dict:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def _equal(a: ReadTable, b: ReadTable) -> None:
    assert a.tag.tolist() == b.tag.tolist() and a.antenna.tolist() == b.antenna.tolist()
    for f in ("t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def _load_or_one_line(path: Path) -> ReadTable | None:
    """read_read_table's answer: a table, or None after a one-line ReadTableError."""
    try:
        tb = read_read_table(path)
    except ReadTableError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and "\r" not in msg, msg
        assert str(path) in msg, msg  # names the file
        event("refused")
        return None
    event("accepted")
    return tb


# ------------------------------------------------------------------------ the read table

@props(60)
@given(table=read_tables(), suffix=st.sampled_from([".csv", ".parquet"]))
def test_read_table_round_trip_is_exact(table, suffix):
    """Any valid table written as CSV or Parquet reads back bit-exact (ids with commas,
    quotes, leading zeros and non-ASCII text included)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"reads{suffix}"
        write_read_table(p, table)
        _equal(read_read_table(p), table)


@props(80)
@given(data=st.binary(max_size=3000), suffix=st.sampled_from([".csv", ".parquet"]))
def test_arbitrary_bytes_load_or_refuse_on_one_line(data, suffix):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"reads{suffix}"
        p.write_bytes(data)
        before = _digest([p])
        _load_or_one_line(p)
        assert _digest([p]) == before


def _valid_csv_text() -> str:
    from relock import synth

    base, hd = synth.s_path(12, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(30.0))
    tb = synth.simulate_reads(np.array([[1.0, 1.2, 1.5], [2.0, 1.4, 1.7]]), pos, bore,
                              rng=np.random.default_rng(0), tag_ids=["001", "E200"])
    with tempfile.TemporaryDirectory() as d:
        write_read_table(Path(d) / "r.csv", tb)
        return (Path(d) / "r.csv").read_text()


VALID_CSV = _valid_csv_text()


@props(150)
@given(data=mutated(VALID_CSV))
def test_mutated_read_table_loads_a_valid_table_or_refuses_on_one_line(data):
    """A broken valid file: refused on one line naming it, or (when the edit left a valid
    table) loaded as one that satisfies the contract: written back, it reads back equal."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "reads.csv"
        p.write_bytes(data)
        before = _digest([p])
        tb = _load_or_one_line(p)
        assert _digest([p]) == before
        if tb is not None:
            q = Path(d) / "again.parquet"
            write_read_table(q, tb)
            _equal(read_read_table(q), tb)


_ARROW_COLUMNS = {
    "text": lambda n: pa.array(["x"] * n),
    "numbers_as_text": lambda n: pa.array(["1.5"] * n),
    "int": lambda n: pa.array(np.arange(n) + 1),
    "float32": lambda n: pa.array(np.full(n, 0.5, np.float32)),
    "bool": lambda n: pa.array([True] * n),
    "null": lambda n: pa.nulls(n),
    "with_null": lambda n: pa.array([None] + [1.0] * (n - 1), pa.float64()),
    "list": lambda n: pa.array([[1.0]] * n),
    "binary": lambda n: pa.array([b"\xff"] * n, pa.binary()),
    "timestamp": lambda n: pa.array(np.arange(n).astype("datetime64[s]")),
    "dictionary": lambda n: pa.array(["7"] * n).dictionary_encode(),
    "huge_int": lambda n: pa.array([2**62] * n, pa.int64()),
}


@props(60)
@given(col=st.sampled_from(READ_COLUMNS + ("extra",)),
       kind=st.sampled_from(sorted(_ARROW_COLUMNS)), drop=st.booleans())
def test_parquet_with_a_wrong_column_type_loads_or_refuses_on_one_line(col, kind, drop):
    """Parquet from another tool: a column of another type (or missing, or extra)."""
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "r.csv"
        src.write_text(VALID_CSV)
        tb = read_read_table(src)
        p = Path(d) / "reads.parquet"
        write_read_table(p, tb)
        tbl = pq.read_table(p)
        n = tbl.num_rows
        if drop and col in tbl.column_names:
            tbl = tbl.drop_columns([col])
        elif col in tbl.column_names:
            tbl = tbl.set_column(tbl.column_names.index(col), col, _ARROW_COLUMNS[kind](n))
        else:
            tbl = tbl.append_column(col, _ARROW_COLUMNS[kind](n))
        pq.write_table(tbl, p)
        before = _digest([p])
        _load_or_one_line(p)
        assert _digest([p]) == before


# ------------------------------------------------------------------------ the command line

def _run(argv: list[str]) -> tuple[int, str]:
    """relock.cli.main in-process: (exit code, stderr); argparse's SystemExit(2) counted."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
    return rc, err.getvalue()


def _assert_ok_or_one_line(rc: int, err: str) -> None:
    assert rc in (0, 2), (rc, err)
    event(f"exit {rc}")
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("relock: "), err


def _import_inputs(unit: str) -> dict[str, str]:
    from relock.importer import FCC_CHANNELS_HZ, interpolate_pose
    from relock.unwrap import C0_M_S

    n = 40
    t = np.linspace(0.0, 20.0, n)
    x = t / 10.0
    yaw = 0.2 * np.sin(t / 3.0)
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    tum = "# t x y z qx qy qz qw\n" + "".join(
        f"{t[i]:.6f} {x[i]:.6f} 0 0 0 0 {q[i, 3]:.9f} {q[i, 0]:.9f}\n" for i in range(n))
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # boresight (site +z) = base +y
    mounts = json.dumps({"antennas": {"1": T.tolist(), "2": T.tolist()},
                         "lidar": np.eye(4).tolist()})
    tr = np.linspace(0.1, 19.9, 30)
    p, R = interpolate_pose(t, np.stack([x, 0 * x, 0 * x], 1), q, tr)
    a = p + R @ T[:3, 3]
    ch = 1 + np.arange(tr.size) % 3
    f = np.array([FCC_CHANNELS_HZ[c] for c in ch])
    ph = (4 * np.pi * f / C0_M_S * np.linalg.norm(a - [1.0, 1.5, 1.4], axis=1)) % (2 * np.pi)
    ph = {"rad": ph, "deg": np.rad2deg(ph), "llrp": np.floor(ph / (2 * np.pi) * 4096)}[unit]
    log = "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,channel_index\n" + "".join(
        f"E200{i % 2},{1 + i % 2},{int(round(tr[i] * 1e6))},-60,{ph[i]:.5f},{ch[i]}\n"
        for i in range(tr.size))
    return {"log.csv": log, "traj.tum": tum, "mounts.json": mounts}


IMPORT_INPUTS = {u: _import_inputs(u) for u in ("rad", "deg", "llrp")}


@st.composite
def import_case(draw) -> tuple[str, dict[str, bytes]]:
    """A phase unit and the three importer inputs (the log in that unit), one or two of them
    broken."""
    unit = draw(st.sampled_from(sorted(IMPORT_INPUTS)))
    files = {k: v.encode() for k, v in IMPORT_INPUTS[unit].items()}
    for name in draw(st.lists(st.sampled_from(sorted(files)), min_size=1, max_size=2,
                              unique=True)):
        files[name] = draw(mutated(IMPORT_INPUTS[unit][name]))
    return unit, files


@pytest.mark.parametrize("unit", ["rad", "deg", "llrp"])
def test_import_inputs_are_valid(tmp_path, unit):
    """The unbroken inputs import (so the property below sees real successes too)."""
    for k, v in IMPORT_INPUTS[unit].items():
        (tmp_path / k).write_text(v)
    rc, err = _run(["import", str(tmp_path / "log.csv"), "--trajectory",
                    str(tmp_path / "traj.tum"), "--mounts", str(tmp_path / "mounts.json"),
                    "--out", str(tmp_path / "out.csv"), "--phase-unit", unit,
                    "--channel-plan", "fcc"])
    assert rc == 0, err
    assert len(read_read_table(tmp_path / "out.csv")) == 30


@props(120)
@given(case=import_case(), outside=st.sampled_from(["error", "drop"]))
def test_mutated_import_succeeds_or_exits_2_on_one_line(case, outside):
    """``python -m relock import`` on broken logs, trajectories and mounts: exit 0 with a
    read table that satisfies the file contract, or exit 2 with one line; inputs unchanged."""
    unit, files = case
    with tempfile.TemporaryDirectory() as d:
        paths = {}
        for k, v in files.items():
            paths[k] = Path(d) / k
            paths[k].write_bytes(v)
        before = _digest(paths.values())
        out = Path(d) / "out.csv"
        rc, err = _run(["import", str(paths["log.csv"]), "--trajectory", str(paths["traj.tum"]),
                        "--mounts", str(paths["mounts.json"]), "--out", str(out),
                        "--phase-unit", unit, "--outside", outside, "--channel-plan", "fcc"])
        _assert_ok_or_one_line(rc, err)
        assert _digest(paths.values()) == before
        if rc == 0:
            assert len(read_read_table(out)) > 0  # the importer's output is a valid file
        else:
            assert not out.exists()


@props(40)
@given(data=mutated(VALID_CSV), fuse=st.sampled_from(["none", "joint"]))
def test_mutated_locate_succeeds_or_exits_2_on_one_line(data, fuse):
    """``python -m relock locate`` on broken read tables: exit 0 or one line with exit 2."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "reads.csv"
        p.write_bytes(data)
        before = _digest([p])
        rc, err = _run(["locate", str(p), "--out", str(Path(d) / "est.csv"), "--fuse", fuse])
        _assert_ok_or_one_line(rc, err)
        assert _digest([p]) == before
