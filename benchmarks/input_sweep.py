"""Bad-input sweep: a catalogue of broken (and oddly valid) inputs run through the real
command lines as subprocesses, each classified by what the user sees.

Every case builds its input files in a fresh folder, runs one command with a timeout and a
memory cap, then checks the result:

- ``ok``         a bad input got exactly one stderr line naming the case's file or field,
                 exit 2; a valid one (``expect="accept"``) exited 0
- ``vague``      exit 2 with one line, but the line names neither the file nor the field
- ``multiline``  exit 2 with more than one stderr line (warnings, a second message)
- ``traceback``  a Python traceback, a crash, any other exit code (a MemoryError under the
                 cap counts here: the allocation was due to an up-front refusal)
- ``hang``       still running at the timeout
- ``garbage``    exit 0 on a bad input (silent acceptance)
- ``refused``    a valid input refused
- ``changed``    (counted on its own) an input file was modified, moved or deleted

    .venv/bin/python benchmarks/input_sweep.py [--only SUITE] [--case SUBSTRING] [--list]
        [--verbose] [--timeout S] [--keep DIR]

Prints one table per suite (counts per outcome) and every case that is not ``ok``; the exit
code is 1 when any case is not ``ok``. To add a command, append a ``Suite`` to ``SUITES``
(its argv prefix and its cases); a case is a name, a category, and a function that writes
the inputs into a folder and returns the rest of the command line (see ``Case``).

(About 1,100 lines: a catalogue of a few hundred cases, a few lines each, beside one runner.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUTCOMES = ("ok", "vague", "multiline", "traceback", "hang", "garbage", "refused")
MEMORY_CAP_BYTES = 6 * 2**30  # address-space cap of each child (a runaway allocation fails)
DEFAULT_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Case:
    """One input. ``build(folder)`` writes the input files into ``folder`` and returns the
    arguments after the suite's prefix. ``expect`` "reject" (one line, exit 2) or "accept"
    (exit 0). ``names``: substrings of which the error line must hold one (default: the
    basename of every file ``build`` created); ``outputs``: names the command may create
    (not inputs)."""

    name: str
    category: str
    build: Callable[[Path], list[str]]
    expect: str = "reject"
    names: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ("out.csv", "out.parquet", "out")
    timeout_s: float | None = None


@dataclass
class Suite:
    """A command (argv prefix) and its cases."""

    name: str
    prefix: list[str]
    cases: list[Case] = field(default_factory=list)


@dataclass
class Result:
    case: Case
    outcome: str
    changed: bool
    rc: int | None
    first_line: str
    seconds: float


# ============================================================================ the runner

def _limit_memory() -> None:  # in the child, before exec
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP_BYTES, MEMORY_CAP_BYTES))


def _snapshot(folder: Path, skip: tuple[str, ...]) -> dict[str, str]:
    """relative path -> sha256 of every file under folder (sparse giants by size+mtime)."""
    snap = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if rel.split("/")[0] in skip or rel in skip or not p.is_file():
            continue
        st = p.stat()
        if st.st_size > 64 * 2**20:
            snap[rel] = f"size={st.st_size} mtime={st.st_mtime_ns}"
            continue
        snap[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return snap


def run_case(suite: Suite, case: Case, scratch: Path, timeout_s: float,
             code: Path = ROOT) -> Result:
    folder = scratch / f"{suite.name.replace(' ', '_')}__{case.name}"
    folder.mkdir(parents=True)
    args = case.build(folder)
    before = _snapshot(folder, case.outputs)
    names = case.names or tuple(before) or ("",)
    env = dict(os.environ, PYTHONPATH=str(code), OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONWARNINGS="default")
    t0 = time.perf_counter()
    try:
        r = subprocess.run(suite.prefix + args, cwd=folder, env=env, capture_output=True,
                           text=True, errors="replace", timeout=case.timeout_s or timeout_s,
                           preexec_fn=_limit_memory, stdin=subprocess.DEVNULL)
        rc: int | None = r.returncode
        err = r.stderr
    except subprocess.TimeoutExpired as exc:
        rc = None
        err = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else ""
    dt = time.perf_counter() - t0
    after = _snapshot(folder, case.outputs)
    changed = any(after.get(k) != v for k, v in before.items())
    lines = [ln for ln in err.splitlines() if ln.strip()]
    first = lines[-1] if "Traceback" in err else (lines[0] if lines else "")
    if rc is None:
        outcome = "hang"
    elif "Traceback (most recent call last)" in err or rc not in (0, 2):
        outcome = "traceback"
    elif case.expect == "accept":
        outcome = "ok" if rc == 0 else "refused"
    elif rc == 0:
        outcome = "garbage"
    elif len(lines) != 1:
        outcome = "multiline"
    elif not any(n in lines[0] for n in names):
        outcome = "vague"
    else:
        outcome = "ok"
    return Result(case, outcome, changed, rc, first[:300], dt)


def report(suite: Suite, results: list[Result], verbose: bool) -> None:
    cnt = Counter(r.outcome for r in results)
    n_changed = sum(r.changed for r in results)
    print(f"\n## {suite.name}: {len(results)} cases")
    print("| " + " | ".join(OUTCOMES) + " | input changed |")
    print("|" + "---|" * (len(OUTCOMES) + 1))
    print("| " + " | ".join(str(cnt.get(o, 0)) for o in OUTCOMES) + f" | {n_changed} |")
    bad = [r for r in results if r.outcome != "ok" or r.changed]
    for r in bad if not verbose else results:
        flag = " CHANGED" if r.changed else ""
        print(f"- [{r.outcome}{flag}] {r.case.category}/{r.case.name} (rc {r.rc}, "
              f"{r.seconds:.1f} s): {r.first_line}")


# ============================================================================ base inputs

READ_HEADER = "tag,antenna,t,phase,frequency,ax,ay,az,bx,by,bz"


def _base_read_table():
    from relock import synth

    base, hd = synth.s_path(120, 3.0, 0.4, 1.0)
    parts = []
    for k, (h, el) in enumerate(((1.0, 30.0), (1.4, -20.0))):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(el))
        parts.append(synth.simulate_reads(
            np.array([[1.0, 1.2, 1.5], [2.0, 1.4, 0.9]]), pos, bore,
            rng=np.random.default_rng(k), t_s=np.arange(120) * 0.05, antenna_id=str(k + 1),
            tag_ids=["E2000001", "E2000002"]))
    return synth.concat(parts)


_CACHE: dict[str, object] = {}


def reads_csv_text() -> str:
    """A valid read table (2 tags x 2 antennas x 120 reads) as CSV text."""
    if "reads" not in _CACHE:
        from relock.io import write_read_table

        with tempfile.TemporaryDirectory() as d:
            write_read_table(Path(d) / "r.csv", _base_read_table())
            _CACHE["reads"] = (Path(d) / "r.csv").read_text()
    return str(_CACHE["reads"])


def reads_rows() -> list[list[str]]:
    return [ln.split(",") for ln in reads_csv_text().splitlines()[1:]]


def _join(header: str, rows: list[list[str]], eol: str = "\n") -> str:
    return eol.join([header] + [",".join(r) for r in rows]) + eol


COL = {c: i for i, c in enumerate(READ_HEADER.split(","))}


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], 1)


def import_inputs() -> dict[str, str]:
    """A valid reader log (2 antennas, channel index), TUM trajectory and mounts.json."""
    if "import" in _CACHE:
        return dict(_CACHE["import"])  # type: ignore[call-overload]
    from relock.importer import FCC_CHANNELS_HZ, interpolate_pose
    from relock.unwrap import C0_M_S

    n = 200
    t = np.linspace(0.0, 30.0, n)
    x = t / 10.0
    y = 0.4 * np.sin(2 * np.pi * x / 3.0)
    yaw = np.arctan2(np.gradient(y, x), 1.0)
    q = _yaw_quat(yaw)
    tum = "# t x y z qx qy qz qw\n" + "".join(
        f"{t[i]:.6f} {x[i]:.9f} {y[i]:.9f} 0 {float(q[i, 1])!r} {float(q[i, 2])!r} "
        f"{float(q[i, 3])!r} {float(q[i, 0])!r}\n"
        for i in range(n))
    mounts = {}
    for aid, h, el in (("1", 1.0, 30.0), ("2", 1.4, -20.0)):
        e = np.deg2rad(el)
        T = np.eye(4)
        zb = np.array([0.0, np.cos(e), np.sin(e)])
        xb = np.array([1.0, 0.0, 0.0])
        T[:3, 0], T[:3, 1], T[:3, 2] = xb, np.cross(zb, xb), zb
        T[:3, 3] = [0.0, 0.0, h]
        mounts[aid] = T
    mj = json.dumps({"antennas": {k: v.tolist() for k, v in mounts.items()},
                     "lidar": np.eye(4).tolist()}, indent=2) + "\n"
    tr = np.linspace(0.05, 29.95, 300)
    p, R = interpolate_pose(t, np.stack([x, y, np.zeros(n)], 1), q, tr)
    lines = ["EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,channel_index"]
    for i in range(tr.size):
        aid = "1" if i % 2 == 0 else "2"
        T = mounts[aid]
        a = p[i] + R[i] @ T[:3, 3]
        tag = np.array([1.5, 1.3, 1.6]) if i % 4 < 2 else np.array([2.0, 1.2, 1.1])
        epc = "E200ABCD0001" if i % 4 < 2 else "E200ABCD0002"
        ch = 1 + (i // 60) % 4
        f = FCC_CHANNELS_HZ[ch]
        ph = (4 * np.pi * f / C0_M_S * np.linalg.norm(a - tag) + 0.7 * ch) % (2 * np.pi)
        lines.append(f"{epc},{aid},{int(round(tr[i] * 1e6))},-60.5,{round(float(ph), 6)!r},"
                     f"{ch}")
    out = {"log.csv": "\n".join(lines) + "\n", "traj.tum": tum, "mounts.json": mj}
    _CACHE["import"] = out
    return dict(out)


# ============================================================================ relock locate

def _write(folder: Path, name: str, data: str | bytes) -> Path:
    p = folder / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_bytes(data.encode("utf-8"))
    return p


def _locate_file(name: str, make: Callable[[], str | bytes], extra: tuple[str, ...] = ()
                 ) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        _write(folder, name, make())
        return [name, "--out", "out.csv", *extra]
    return build


def _cell(row: int, col: str, value: str) -> Callable[[], str]:
    def make() -> str:
        rows = reads_rows()
        rows[row][COL[col]] = value
        return _join(READ_HEADER, rows)
    return make


def _rows(fn: Callable[[list[list[str]]], list[list[str]]], header: str = READ_HEADER
          ) -> Callable[[], str]:
    return lambda: _join(header, fn(reads_rows()))


def _all_col(col: str, fn: Callable[[str], str]) -> Callable[[], str]:
    def mut(rows: list[list[str]]) -> list[list[str]]:
        for r in rows:
            r[COL[col]] = fn(r[COL[col]])
        return rows
    return _rows(mut)


def _parquet(build_table: Callable[[], object]) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        import pyarrow.parquet as pq

        pq.write_table(build_table(), folder / "reads.parquet")
        return ["reads.parquet", "--out", "out.csv"]
    return build


def _pa_base(**override: object) -> object:
    import pyarrow as pa

    rows = reads_rows()
    data: dict[str, object] = {}
    for c, i in COL.items():
        vals = [r[i] for r in rows]
        data[c] = pa.array(vals) if c in ("tag", "antenna") else pa.array(
            [float(v) for v in vals])
    for k, v in override.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    return pa.table(data)


def _pa_dup_column() -> object:
    import pyarrow as pa

    t = _pa_base()
    return pa.Table.from_arrays(list(t.columns) + [t.column("phase")],  # type: ignore[attr-defined]
                                names=list(t.column_names) + ["phase"])  # type: ignore[attr-defined]


def _n_rows() -> int:
    return len(reads_rows())


def _pa(kind: str) -> object:
    import pyarrow as pa

    n = _n_rows()
    if kind == "phase_str":
        return _pa_base(phase=pa.array(["abc"] * n))
    if kind == "phase_bool":
        return _pa_base(phase=pa.array([True] * n))
    if kind == "phase_list":
        return _pa_base(phase=pa.array([[1.0, 2.0]] * n))
    if kind == "phase_null":
        return _pa_base(phase=pa.array([None] + [1.0] * (n - 1), pa.float64()))
    if kind == "t_timestamp":
        return _pa_base(t=pa.array(np.arange(n).astype("datetime64[s]")))
    if kind == "tag_int":
        return _pa_base(tag=pa.array([int(r[0][1:]) for r in reads_rows()]))
    if kind == "missing_bz":
        return _pa_base(bz=None)
    if kind == "extra":
        return _pa_base(rssi=pa.array([-60.0] * n))
    if kind == "dict_tag":
        base = _pa_base()
        return _pa_base(tag=base.column("tag").dictionary_encode())  # type: ignore[attr-defined]
    if kind == "zero_rows":
        return _pa_base().slice(0, 0)  # type: ignore[attr-defined]
    if kind == "float32":
        base = _pa_base()
        return _pa_base(t=base.column("t").cast(pa.float32()))  # type: ignore[attr-defined]
    if kind == "phase_struct":
        return _pa_base(phase=pa.array([{"a": 1.0}] * n))
    if kind == "tag_binary":
        return _pa_base(tag=pa.array([b"\xff\xfe"] * n, pa.binary()))
    if kind == "tag_long":
        return _pa_base(tag=pa.array(["T" * 10**6] + ["E2000001"] * (n - 1)))
    if kind == "int_huge":
        return _pa_base(frequency=pa.array([2**63 - 1] * n, pa.int64()))
    if kind == "fused":
        return _pa_base(antenna=pa.array(["fused"] * n))
    if kind in ("bomb_phase", "bomb_tag"):  # a small file that reads as 5 GB of text
        base = _pa_base().slice(0, 1).take(pa.array(np.zeros(5000, np.int64)))  # type: ignore
        col, text = ("phase", "1") if kind == "bomb_phase" else ("tag", "T")
        bomb = pa.DictionaryArray.from_arrays(pa.array(np.zeros(5000, np.int32)),
                                              pa.array([text * 10**6]))
        return base.set_column(base.column_names.index(col), col, bomb)
    if kind == "list_of_text":
        return _pa_base(tag=pa.array([["T" * 1000] * 100] * n))
    raise KeyError(kind)


def _bytes(make: Callable[[], str], enc: Callable[[str], bytes]) -> Callable[[], bytes]:
    return lambda: enc(make())


def _latin1_tag() -> bytes:
    rows = reads_rows()
    rows[3][0] = "Tagé"
    return _join(READ_HEADER, rows).encode("latin-1")


def _dup_all(rows: list[list[str]]) -> list[list[str]]:
    return [r for r in rows for _ in (0, 1)]


def _dup_one(rows: list[list[str]]) -> list[list[str]]:
    return rows[:10] + [rows[9]] + rows[10:]


def _single_row(rows: list[list[str]]) -> list[list[str]]:
    return rows[:1]


def _same_position(rows: list[list[str]]) -> list[list[str]]:
    for r in rows:
        r[COL["ax"]], r[COL["ay"]], r[COL["az"]] = "1.0", "0.0", "1.0"
    return rows


def _same_time(rows: list[list[str]]) -> list[list[str]]:
    for r in rows:
        r[COL["t"]] = "5.0"
    return rows


def _shift(col: str, by: float, scale: float = 1.0) -> Callable[[str], str]:
    return lambda v: repr(float(v) * scale + by)


def _many_tags(n: int) -> Callable[[], str]:
    def make() -> str:
        r = reads_rows()[0]
        return READ_HEADER + "\n" + "".join(
            f"T{i},1,{r[2]},{r[3]},{r[4]},{r[5]},{r[6]},{r[7]},{r[8]},{r[9]},{r[10]}\n"
            for i in range(n))
    return make


def _sparse(size: int, name: str) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        with open(folder / name, "wb") as fh:
            fh.write((READ_HEADER + "\n").encode())
            fh.truncate(size)
        return [name, "--out", "out.csv"]
    return build


def _reversed_time_in_track(rows: list[list[str]]) -> list[list[str]]:
    rows[5], rows[6] = rows[6], rows[5]
    return rows


def _reorder_columns() -> str:
    rows = reads_rows()
    order = list(reversed(range(len(COL))))
    hdr = ",".join(READ_HEADER.split(",")[i] for i in order)
    return _join(hdr, [[r[i] for i in order] for r in rows])


def _quoted_newline_tag(rows: list[list[str]]) -> list[list[str]]:
    for r in rows[:120]:
        r[0] = '"E2000001\nX"'
    return rows


def _gzip_bytes() -> bytes:
    import gzip

    return gzip.compress(reads_csv_text().encode())


def _parquet_bytes() -> bytes:
    import io as _io

    import pyarrow.parquet as pq

    buf = _io.BytesIO()
    pq.write_table(_pa_base(), buf)
    return buf.getvalue()


def _truncated_parquet(folder: Path) -> list[str]:
    _write(folder, "reads.parquet", _parquet_bytes()[:-200])
    return ["reads.parquet", "--out", "out.csv"]


def _csv_as_parquet(folder: Path) -> list[str]:
    _write(folder, "reads.parquet", reads_csv_text())
    return ["reads.parquet", "--out", "out.csv"]


def _symlink(target: str) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        (folder / "reads.csv").symlink_to(target)
        return ["reads.csv", "--out", "out.csv"]
    return build


def _dir_input(folder: Path) -> list[str]:
    (folder / "reads.csv").mkdir()
    (folder / "reads.csv" / "x").write_text("x")
    return ["reads.csv", "--out", "out.csv"]


def _opts(*extra: str, names: tuple[str, ...]) -> Case:
    return Case(f"option{'_'.join(extra).replace('-', '')}", "options",
                _locate_file("reads.csv", reads_csv_text, extra), names=names)


def _random_bytes(n: int, seed: int) -> Callable[[], bytes]:
    return lambda: np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


LOCATE_CASES: list[Case] = [
    # --- valid inputs (the sweep's control group: must exit 0)
    Case("valid_csv", "valid", _locate_file("reads.csv", reads_csv_text), "accept"),
    Case("valid_crlf", "valid", _locate_file(
        "reads.csv", lambda: reads_csv_text().replace("\n", "\r\n")), "accept"),
    Case("valid_bom", "valid", _locate_file(
        "reads.csv", lambda: "\ufeff" + reads_csv_text()), "accept"),
    Case("valid_reordered_columns", "valid", _locate_file("reads.csv", _reorder_columns),
         "accept"),
    Case("valid_parquet", "valid", _parquet(_pa_base), "accept"),
    Case("valid_parquet_dict_tag", "valid", _parquet(lambda: _pa("dict_tag")), "accept"),
    Case("valid_parquet_float32_t", "valid", _parquet(lambda: _pa("float32")), "accept"),
    Case("valid_parquet_int_tag", "valid", _parquet(lambda: _pa("tag_int")), "accept"),
    Case("valid_single_read", "odd-but-valid", _locate_file("reads.csv", _rows(_single_row)),
         "accept"),
    Case("valid_same_position", "odd-but-valid",
         _locate_file("reads.csv", _rows(_same_position)), "accept"),
    Case("valid_same_time", "odd-but-valid", _locate_file("reads.csv", _rows(_same_time)),
         "accept"),
    Case("valid_far_origin_1e6m", "odd-but-valid", _locate_file("reads.csv", _rows(
        lambda rows: [r[:5] + [repr(float(r[5]) + 1e6), repr(float(r[6]) - 1e6)] + r[7:]
                      for r in rows])), "accept"),
    Case("valid_epoch_seconds", "odd-but-valid", _locate_file(
        "reads.csv", _all_col("t", _shift("t", 1.7e9))), "accept"),
    Case("valid_unicode_tag", "valid", _locate_file(
        "reads.csv", _all_col("tag", lambda v: v + "-é✓")), "accept"),
    Case("valid_many_tags_1e5", "odd-but-valid", _locate_file("reads.csv", _many_tags(10**5)),
         "accept"),
    # --- files that are not read tables
    Case("missing_file", "file", lambda d: ["nope.csv", "--out", "out.csv"], names=("nope.csv",)),
    Case("directory", "file", _dir_input, names=("reads.csv",)),
    Case("unknown_suffix", "file", _locate_file("reads.txt", reads_csv_text)),
    Case("empty_file", "structure", _locate_file("reads.csv", lambda: "")),
    Case("whitespace_only", "structure", _locate_file("reads.csv", lambda: "\n\n  \n")),
    Case("header_only", "structure", _locate_file("reads.csv", lambda: READ_HEADER + "\n")),
    Case("no_header", "structure", _locate_file(
        "reads.csv", lambda: "\n".join(reads_csv_text().splitlines()[1:]) + "\n")),
    Case("missing_column", "structure", _locate_file("reads.csv", lambda: _join(
        READ_HEADER.rsplit(",", 1)[0], [r[:-1] for r in reads_rows()]))),
    Case("extra_column", "structure", _locate_file("reads.csv", lambda: _join(
        READ_HEADER + ",rssi", [r + ["-60"] for r in reads_rows()]))),
    Case("duplicated_column", "structure", _locate_file("reads.csv", lambda: _join(
        READ_HEADER + ",phase", [r + [r[3]] for r in reads_rows()]))),
    Case("header_spaces", "structure", _locate_file("reads.csv", lambda: _join(
        READ_HEADER.replace(",", ", "), reads_rows()))),
    Case("row_too_many_fields", "structure", _locate_file("reads.csv", _rows(
        lambda rows: rows[:7] + [rows[7] + ["1"]] + rows[8:]))),
    Case("row_too_few_fields", "structure", _locate_file("reads.csv", _rows(
        lambda rows: rows[:7] + [rows[7][:-2]] + rows[8:]))),
    Case("unterminated_quote", "structure", _locate_file("reads.csv", _cell(4, "tag", '"E20'))),
    Case("quoted_newline_in_tag", "ids", _locate_file("reads.csv", _rows(_quoted_newline_tag))),
    Case("random_bytes", "encoding", _locate_file("reads.csv", _random_bytes(5000, 1))),
    Case("gzip_named_csv", "encoding", _locate_file("reads.csv", _gzip_bytes)),
    Case("parquet_named_csv", "encoding", _locate_file("reads.csv", _parquet_bytes)),
    Case("csv_named_parquet", "encoding", _csv_as_parquet),
    Case("latin1_tag", "encoding", _locate_file("reads.csv", _latin1_tag)),
    Case("latin1_header", "encoding", _locate_file(
        "reads.csv", lambda: reads_csv_text().replace("tag", "tagé", 1).encode("latin-1"))),
    Case("utf16", "encoding", _locate_file(
        "reads.csv", lambda: reads_csv_text().encode("utf-16"))),
    Case("nul_bytes", "encoding", _locate_file("reads.csv", _cell(3, "tag", "E20\x0001"))),
    Case("control_char_tag", "ids", _locate_file("reads.csv", _cell(3, "tag", "E20\x1b[31m"))),
    # --- values
    Case("phase_nan", "values", _locate_file("reads.csv", _cell(4, "phase", "nan"))),
    Case("phase_inf", "values", _locate_file("reads.csv", _cell(4, "phase", "inf"))),
    Case("phase_empty", "values", _locate_file("reads.csv", _cell(4, "phase", ""))),
    Case("phase_text", "values", _locate_file("reads.csv", _cell(4, "phase", "abc"))),
    Case("phase_degrees", "units", _locate_file(
        "reads.csv", _all_col("phase", lambda v: repr(float(v) * 180 / np.pi)))),
    Case("phase_negative", "values", _locate_file("reads.csv", _cell(4, "phase", "-0.5"))),
    Case("phase_two_pi", "values", _locate_file("reads.csv", _cell(4, "phase", repr(2 * np.pi)))),
    Case("phase_true", "values", _locate_file("reads.csv", _cell(4, "phase", "True"))),
    Case("phase_hex", "values", _locate_file("reads.csv", _cell(4, "phase", "0x1"))),
    Case("frequency_mhz", "units", _locate_file(
        "reads.csv", _all_col("frequency", lambda v: repr(float(v) / 1e6)))),
    Case("frequency_negative", "values", _locate_file(
        "reads.csv", _cell(4, "frequency", "-866900000.0"))),
    Case("frequency_zero", "values", _locate_file("reads.csv", _cell(4, "frequency", "0"))),
    Case("frequency_huge", "values", _locate_file("reads.csv", _cell(4, "frequency", "1e300"))),
    Case("position_huge", "values", _locate_file("reads.csv", _cell(4, "ax", "1e300"))),
    Case("position_1e400", "values", _locate_file("reads.csv", _cell(4, "ay", "1e400"))),
    Case("position_1e8m", "values", _locate_file(
        "reads.csv", _all_col("ax", lambda v: repr(float(v) * 1e8)))),
    Case("time_huge", "values", _locate_file("reads.csv", _cell(4, "t", "1e300"))),
    Case("time_epoch_us", "units", _locate_file(
        "reads.csv", _all_col("t", _shift("t", 1.7e15, 1e6)))),
    Case("time_negative_huge", "values", _locate_file("reads.csv", _cell(0, "t", "-1e200"))),
    Case("time_backwards_in_track", "values", _locate_file(
        "reads.csv", _rows(_reversed_time_in_track))),
    Case("boresight_zero", "values", _locate_file("reads.csv", _rows(
        lambda rows: rows[:4] + [rows[4][:8] + ["0", "0", "0"]] + rows[5:]))),
    Case("boresight_not_unit", "values", _locate_file("reads.csv", _cell(4, "bx", "0.9"))),
    Case("boresight_nan", "values", _locate_file("reads.csv", _cell(4, "bz", "nan"))),
    # --- ids
    Case("tag_empty", "ids", _locate_file("reads.csv", _cell(4, "tag", ""))),
    Case("tag_1e6_chars", "ids", _locate_file("reads.csv", _cell(4, "tag", "T" * 10**6))),
    Case("antenna_1e6_chars", "ids", _locate_file("reads.csv", _cell(4, "antenna", "1" * 10**6))),
    Case("tag_surrounding_space", "ids", _locate_file("reads.csv", _cell(4, "tag", " E2000001"))),
    Case("antenna_fused", "ids", _locate_file(
        "reads.csv", _all_col("antenna", lambda v: "fused" if v == "2" else v))),
    Case("antenna_empty", "ids", _locate_file("reads.csv", _cell(4, "antenna", ""))),
    # --- duplicates
    Case("every_read_duplicated", "duplicates", _locate_file("reads.csv", _rows(_dup_all))),
    Case("one_read_duplicated", "duplicates", _locate_file("reads.csv", _rows(_dup_one))),
    # --- sizes (up-front limits)
    Case("sparse_3gib_file", "size", _sparse(3 * 2**30, "reads.csv"), timeout_s=30),
    # --- Parquet schema
    Case("parquet_phase_text", "parquet", _parquet(lambda: _pa("phase_str"))),
    Case("parquet_phase_bool", "parquet", _parquet(lambda: _pa("phase_bool"))),
    Case("parquet_phase_list", "parquet", _parquet(lambda: _pa("phase_list"))),
    Case("parquet_phase_struct", "parquet", _parquet(lambda: _pa("phase_struct"))),
    Case("parquet_phase_null", "parquet", _parquet(lambda: _pa("phase_null"))),
    Case("parquet_t_timestamp", "parquet", _parquet(lambda: _pa("t_timestamp"))),
    Case("parquet_missing_column", "parquet", _parquet(lambda: _pa("missing_bz"))),
    Case("parquet_extra_column", "parquet", _parquet(lambda: _pa("extra"))),
    Case("parquet_duplicated_column", "parquet", _parquet(_pa_dup_column)),
    Case("parquet_zero_rows", "parquet", _parquet(lambda: _pa("zero_rows"))),
    Case("parquet_tag_binary", "parquet", _parquet(lambda: _pa("tag_binary"))),
    Case("parquet_tag_1e6_chars", "parquet", _parquet(lambda: _pa("tag_long"))),
    Case("parquet_frequency_int_max", "parquet", _parquet(lambda: _pa("int_huge"))),
    Case("parquet_antenna_fused", "parquet", _parquet(lambda: _pa("fused"))),
    Case("parquet_truncated", "parquet", _truncated_parquet),
    Case("parquet_bomb_phase_text", "size", _parquet(lambda: _pa("bomb_phase"))),
    Case("parquet_bomb_tag_text", "size", _parquet(lambda: _pa("bomb_tag"))),
    Case("parquet_tag_list_of_text", "parquet", _parquet(lambda: _pa("list_of_text"))),
    Case("tag_20mb_field", "size", _locate_file("reads.csv", _cell(4, "tag", "T" * 20 * 2**20))),
    Case("symlink_dev_zero", "file", _symlink("/dev/zero"), names=("reads.csv",)),
    Case("symlink_dev_urandom", "file", _symlink("/dev/urandom"), names=("reads.csv",)),
    # --- options
    _opts("--ci-threshold", "nan", names=("ci-threshold", "ci_threshold")),
    _opts("--ci-threshold", "-1", names=("ci-threshold", "ci_threshold")),
    _opts("--ci-threshold", "abc", names=("ci-threshold",)),
    _opts("--ci-threshold", "inf", names=("ci-threshold", "ci_threshold")),
    _opts("--path-scale-sigma", "-0.5", "--ci-method", "calibrated",
          names=("path-scale-sigma", "path_scale_sigma")),
    _opts("--path-scale-sigma", "nan", "--ci-method", "calibrated",
          names=("path-scale-sigma", "path_scale_sigma")),
    _opts("--path-scale-sigma", "inf", "--ci-method", "calibrated",
          names=("path-scale-sigma", "path_scale_sigma")),
    _opts("--turn-sector-deg", "0", names=("turn-sector-deg",)),
    _opts("--turn-sector-deg", "nan", names=("turn-sector-deg",)),
    _opts("--fuse", "bogus", names=("fuse",)),
]


# ============================================================================ relock import

def _imp(log: Callable[[str], str | bytes] | None = None,
         traj: Callable[[str], str | bytes] | None = None,
         mounts: Callable[[str], str | bytes] | None = None,
         extra: tuple[str, ...] = (), plan: str | None = "fcc",
         files: dict[str, str | bytes] | None = None) -> Callable[[Path], list[str]]:
    """Write the valid import inputs, each optionally transformed (the log's channel index
    read with the FCC plan unless ``plan`` is None; ``files``: more input files)."""
    def build(folder: Path) -> list[str]:
        base = import_inputs()
        for name, fn in (("log.csv", log), ("traj.tum", traj), ("mounts.json", mounts)):
            _write(folder, name, base[name] if fn is None else fn(base[name]))
        for name, data in (files or {}).items():
            _write(folder, name, data)
        return ["log.csv", "--trajectory", "traj.tum", "--mounts", "mounts.json",
                "--out", "out.csv", *(("--channel-plan", plan) if plan else ()), *extra]
    return build


def _log_rows(fn: Callable[[list[list[str]]], list[list[str]]]) -> Callable[[str], str]:
    def mut(text: str) -> str:
        lines = text.splitlines()
        rows = fn([ln.split(",") for ln in lines[1:]])
        return "\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n"
    return mut


LOG_COL = {"epc": 0, "antenna": 1, "time": 2, "rssi": 3, "phase": 4, "channel": 5}


def _log_cell(row: int, col: str, value: str) -> Callable[[str], str]:
    def fn(rows: list[list[str]]) -> list[list[str]]:
        rows[row][LOG_COL[col]] = value
        return rows
    return _log_rows(fn)


def _log_all(col: str, f: Callable[[str], str]) -> Callable[[str], str]:
    def fn(rows: list[list[str]]) -> list[list[str]]:
        for r in rows:
            r[LOG_COL[col]] = f(r[LOG_COL[col]])
        return rows
    return _log_rows(fn)


def _log_header(new: str) -> Callable[[str], str]:
    def mut(text: str) -> str:
        lines = text.splitlines()
        return "\n".join([new] + lines[1:]) + "\n"
    return mut


def _log_drop_col(i: int) -> Callable[[str], str]:
    def mut(text: str) -> str:
        rows = [ln.split(",") for ln in text.splitlines()]
        return "\n".join(",".join(r[:i] + r[i + 1:]) for r in rows) + "\n"
    return mut


def _log_add_col(name: str, value: Callable[[list[str]], str]) -> Callable[[str], str]:
    def mut(text: str) -> str:
        lines = text.splitlines()
        rows = [ln.split(",") for ln in lines[1:]]
        return "\n".join([lines[0] + "," + name]
                         + [",".join(r + [value(r)]) for r in rows]) + "\n"
    return mut


def _tum_line(i: int, fn: Callable[[list[str]], list[str]]) -> Callable[[str], str]:
    def mut(text: str) -> str:
        lines = text.splitlines()
        lines[i + 1] = " ".join(fn(lines[i + 1].split()))
        return "\n".join(lines) + "\n"
    return mut


def _tum_set(i: int, field_: int, value: str) -> Callable[[str], str]:
    def fn(p: list[str]) -> list[str]:
        p[field_] = value
        return p
    return _tum_line(i, fn)


def _tum_all(field_: int, f: Callable[[str], str]) -> Callable[[str], str]:
    def mut(text: str) -> str:
        lines = text.splitlines()
        out = [lines[0]]
        for ln in lines[1:]:
            p = ln.split()
            p[field_] = f(p[field_])
            out.append(" ".join(p))
        return "\n".join(out) + "\n"
    return mut


def _mounts(fn: Callable[[dict], object]) -> Callable[[str], str]:
    return lambda text: json.dumps(fn(json.loads(text)))


def _m_set(path: tuple[str | int, ...], value: object) -> Callable[[str], str]:
    def fn(d: dict) -> object:
        cur: object = d
        for k in path[:-1]:
            cur = cur[k]  # type: ignore[index]
        cur[path[-1]] = value  # type: ignore[index]
        return d
    return _mounts(fn)


def _rot_mount(d: dict) -> dict:
    T = np.asarray(d["antennas"]["1"])
    T[:3, 0] *= -1.0  # a reflection: still orthonormal, det -1
    d["antennas"]["1"] = T.tolist()
    return d


def _sec(v: str) -> str:
    return repr(int(v) / 1e6)


def _ms(v: str) -> str:
    return str(int(v) // 1000)


def _deg(v: str) -> str:
    return repr(float(v) * 180 / np.pi)


def _llrp(v: str) -> str:
    return str(int(float(v) / (2 * np.pi) * 4096) % 4096)


def _fused_log(text: str) -> str:
    return _log_all("antenna", lambda v: "fused" if v == "2" else v)(text)


def _fused_mounts(text: str) -> str:
    d = json.loads(text)
    d["antennas"]["fused"] = d["antennas"].pop("2")
    return json.dumps(d)


def _dup_keys_mounts(text: str) -> str:
    T = json.dumps(np.eye(4).tolist())
    d = json.loads(text)
    body = ", ".join(f'"{k}": {json.dumps(v)}' for k, v in d["antennas"].items())
    return '{"antennas": {' + body + f', "1": {T}' + "}}"


def _tum_swap(text: str) -> str:
    lines = text.splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    return "\n".join(lines) + "\n"


def _tum_first(n: int) -> Callable[[str], str]:
    return lambda text: "\n".join(text.splitlines()[: n + 1]) + "\n"


FCC_HZ = {i: 902.75e6 + 0.5e6 * (i - 1) for i in range(1, 51)}
EPOCH_US = 1_700_000_000 * 10**6  # an epoch clock [µs]

IMPORT_CASES: list[Case] = [
    # --- valid inputs
    Case("valid", "valid", _imp(), "accept"),
    Case("valid_crlf_all", "valid", _imp(lambda s: s.replace("\n", "\r\n"),
                                         lambda s: s.replace("\n", "\r\n"),
                                         lambda s: s.replace("\n", "\r\n")), "accept"),
    Case("valid_bom_all", "valid", _imp(lambda s: "\ufeff" + s, lambda s: "\ufeff" + s,
                                        lambda s: "\ufeff" + s), "accept"),
    Case("valid_phase_deg", "valid", _imp(_log_all("phase", _deg),
                                          extra=("--phase-unit", "deg")), "accept"),
    Case("valid_phase_minus_pi_pi", "valid", _imp(_log_all(
        "phase", lambda v: repr(float(v) - np.pi))), "accept"),
    Case("valid_outside_drop_some", "valid", _imp(traj=_tum_first(150),
                                                  extra=("--outside", "drop")), "accept"),
    Case("valid_tum_commas", "valid", _imp(traj=lambda s: "\n".join(
        ln if ln.startswith("#") else ",".join(ln.split()) for ln in s.splitlines()) + "\n"),
        "accept"),
    Case("valid_phase_llrp", "valid", _imp(_log_all("phase", _llrp),
                                           extra=("--phase-unit", "llrp")), "accept"),
    Case("valid_spaces_after_commas", "valid", _imp(lambda s: s.replace(",", ", ")), "accept"),
    Case("valid_extra_log_columns", "valid", _imp(_log_add_col("Reader Name", lambda r: "spd")),
         "accept"),
    # --- reader log: files
    Case("log_missing", "log-file", lambda d: (_imp()(d), (d / "log.csv").unlink())[0],
         names=("log.csv",)),
    Case("log_empty", "log-structure", _imp(lambda s: ""), names=("log.csv",)),
    Case("log_header_only", "log-structure", _imp(lambda s: s.splitlines()[0] + "\n"),
         names=("log.csv",)),
    Case("log_random_bytes", "log-encoding", _imp(lambda s: _random_bytes(4000, 2)()),
         names=("log.csv",)),
    Case("log_latin1", "log-encoding", _imp(
        lambda s: _log_cell(5, "epc", "E200é")(s).encode("latin-1")), names=("log.csv",)),
    Case("log_utf16", "log-encoding", _imp(lambda s: s.encode("utf-16")), names=("log.csv",)),
    Case("log_nul", "log-encoding", _imp(_log_cell(5, "epc", "E2\x0000")), names=("log.csv",)),
    Case("log_missing_epc", "log-structure", _imp(_log_drop_col(0)), names=("log.csv",)),
    Case("log_missing_phase", "log-structure", _imp(_log_drop_col(4)), names=("log.csv",)),
    Case("log_missing_time", "log-structure", _imp(_log_drop_col(2)), names=("log.csv",)),
    Case("log_missing_frequency", "log-structure", _imp(_log_drop_col(5)), names=("log.csv",)),
    Case("log_duplicated_column", "log-structure", _imp(_log_add_col("EPC", lambda r: r[0])),
         names=("log.csv",)),
    Case("log_two_phase_columns", "log-structure", _imp(
        _log_add_col("phase_deg", lambda r: _deg(r[4]))), names=("log.csv",)),
    Case("log_ragged_row", "log-structure", _imp(_log_rows(
        lambda rows: rows[:3] + [rows[3] + ["x"]] + rows[4:])), names=("log.csv",)),
    Case("log_unterminated_quote", "log-structure", _imp(_log_cell(7, "epc", '"E200')),
         names=("log.csv",)),
    # --- reader log: values and units
    Case("log_phase_degrees_as_rad", "units", _imp(_log_all("phase", _deg)), names=("log.csv",)),
    Case("log_phase_llrp_as_rad", "units", _imp(_log_all("phase", _llrp)), names=("log.csv",)),
    Case("log_phase_llrp_as_deg", "units", _imp(_log_all("phase", _llrp),
                                                extra=("--phase-unit", "deg")),
         names=("log.csv",)),
    Case("log_phase_rad_as_deg", "units", _imp(extra=("--phase-unit", "deg")),
         names=("log.csv",)),
    Case("log_time_seconds_as_us", "units", _imp(_log_all("time", _sec)), names=("log.csv",)),
    Case("log_time_whole_seconds_as_us", "units", _imp(_log_all(
        "time", lambda v: str(int(v) // 10**6))), names=("log.csv",)),
    Case("log_time_ms_as_us", "units", _imp(_log_all("time", _ms)), names=("log.csv",)),
    Case("log_time_all_equal", "units", _imp(_log_all("time", lambda v: "1000000")),
         names=("log.csv",)),
    Case("log_phase_deg_column_as_rad", "units", _imp(_log_header(
        "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,phase_deg,channel_index")),
        names=("log.csv",)),
    Case("log_time_ns_as_us", "units", _imp(_log_all("time", lambda v: str(int(v) * 1000))),
         names=("log.csv",)),
    Case("log_phase_nan", "log-values", _imp(_log_cell(5, "phase", "nan")), names=("log.csv",)),
    Case("log_phase_text", "log-values", _imp(_log_cell(5, "phase", "x")), names=("log.csv",)),
    Case("log_phase_empty", "log-values", _imp(_log_cell(5, "phase", "")), names=("log.csv",)),
    Case("log_phase_huge", "log-values", _imp(_log_cell(5, "phase", "1e300")),
         names=("log.csv",)),
    Case("log_time_text", "log-values", _imp(_log_cell(5, "time", "noon")), names=("log.csv",)),
    Case("log_time_inf", "log-values", _imp(_log_cell(5, "time", "inf")), names=("log.csv",)),
    Case("log_time_huge", "log-values", _imp(_log_cell(5, "time", "1e300")), names=("log.csv",)),
    Case("log_channel_out_of_plan", "log-values", _imp(_log_cell(5, "channel", "99")),
         names=("log.csv",)),
    Case("log_channel_fraction", "log-values", _imp(_log_cell(5, "channel", "1.5")),
         names=("log.csv",)),
    Case("log_channel_in_mhz_column", "units", _imp(_log_header(
        "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,ChannelInMhz")),
        names=("log.csv",)),
    Case("log_freq_hz_in_mhz_column", "units", _imp(lambda s: _log_all(
        "channel", lambda v: repr(FCC_HZ[int(v)]))(_log_header(
            "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,ChannelInMhz")(s))),
        names=("log.csv",)),
    Case("valid_freq_mhz", "valid", _imp(lambda s: _log_all(
        "channel", lambda v: repr(FCC_HZ[int(v)] / 1e6))(_log_header(
            "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,ChannelInMhz")(s))),
        "accept"),
    Case("log_freq_negative", "log-values", _imp(lambda s: _log_all(
        "channel", lambda v: "-866.0")(_log_header(
            "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,ChannelInMhz")(s))),
        names=("log.csv",)),
    Case("log_epc_empty", "ids", _imp(_log_cell(5, "epc", "")), names=("log.csv",)),
    Case("log_epc_1e6_chars", "ids", _imp(_log_cell(5, "epc", "E" * 10**6)), names=("log.csv",)),
    Case("log_epc_control_chars", "ids", _imp(_log_cell(5, "epc", "E2\x1b[0m")),
         names=("log.csv",)),
    Case("log_antenna_fused", "ids", _imp(_fused_log, mounts=_fused_mounts),
         names=("log.csv", "mounts.json")),
    Case("log_antenna_unknown", "log-values", _imp(_log_cell(5, "antenna", "7")),
         names=("log.csv",)),
    Case("log_every_read_duplicated", "duplicates", _imp(_log_rows(_dup_all)),
         names=("log.csv",)),
    Case("log_one_read_duplicated", "duplicates", _imp(_log_rows(_dup_one)), names=("log.csv",)),
    Case("log_reads_outside_trajectory", "time span", _imp(traj=_tum_first(100)),
         names=("log.csv", "traj.tum")),
    Case("log_all_outside_drop", "time span", _imp(
        _log_all("time", lambda v: str(int(v) + 10**9)), extra=("--outside", "drop")),
        names=("log.csv", "traj.tum")),
    Case("log_time_backwards_in_track", "log-values", _imp(_log_rows(
        lambda rows: rows[:8] + [rows[12]] + rows[9:12] + [rows[8]] + rows[13:])),
        names=("log.csv",)),
    Case("log_sparse_3gib", "size", lambda d: (_imp()(d), os.truncate(d / "log.csv", 3 * 2**30)
                                               )[0], names=("log.csv",), timeout_s=30),
    # --- trajectory (TUM)
    Case("tum_missing", "tum", lambda d: (_imp()(d), (d / "traj.tum").unlink())[0],
         names=("traj.tum",)),
    Case("tum_empty", "tum", _imp(traj=lambda s: ""), names=("traj.tum",)),
    Case("tum_one_pose", "tum", _imp(traj=_tum_first(1)), names=("traj.tum",)),
    Case("tum_latin1", "tum", _imp(traj=lambda s: ("# é\n" + s).encode("latin-1")),
         names=("traj.tum",)),
    Case("tum_random_bytes", "tum", _imp(traj=lambda s: _random_bytes(3000, 3)()),
         names=("traj.tum",)),
    Case("tum_nan_quaternion", "tum", _imp(traj=_tum_set(5, 7, "nan")), names=("traj.tum",)),
    Case("tum_zero_quaternion", "tum", _imp(traj=_tum_line(
        5, lambda p: p[:4] + ["0", "0", "0", "0"])), names=("traj.tum",)),
    Case("tum_non_unit_quaternion", "tum", _imp(traj=_tum_set(5, 7, "3")), names=("traj.tum",)),
    Case("tum_time_backwards", "tum", _imp(traj=_tum_swap), names=("traj.tum",)),
    Case("tum_time_repeated", "tum", _imp(traj=_tum_set(11, 0, "1.507538")),
         names=("traj.tum",)),
    Case("tum_seven_fields", "tum", _imp(traj=_tum_line(5, lambda p: p[:7])),
         names=("traj.tum",)),
    Case("tum_text_field", "tum", _imp(traj=_tum_set(5, 2, "y")), names=("traj.tum",)),
    Case("tum_position_huge", "tum", _imp(traj=_tum_set(5, 1, "1e300")), names=("traj.tum",)),
    Case("tum_1e6_char_line", "tum", _imp(traj=lambda s: s + "1" * 10**6 + "\n"),
         names=("traj.tum",)),
    # --- mounts.json
    Case("mounts_missing", "mounts", lambda d: (_imp()(d), (d / "mounts.json").unlink())[0],
         names=("mounts.json",)),
    Case("mounts_empty", "mounts", _imp(mounts=lambda s: ""), names=("mounts.json",)),
    Case("mounts_not_json", "mounts", _imp(mounts=lambda s: s[:-20]), names=("mounts.json",)),
    Case("mounts_latin1", "mounts", _imp(mounts=lambda s: s.replace(
        '"lidar"', '"lidaré"').encode("latin-1")), names=("mounts.json",)),
    Case("mounts_list", "mounts", _imp(mounts=lambda s: "[1, 2]"), names=("mounts.json",)),
    Case("mounts_no_antennas_key", "mounts", _imp(mounts=_mounts(
        lambda d: {"lidar": d["lidar"]})), names=("mounts.json",)),
    Case("mounts_bare_mapping", "mounts", _imp(mounts=_mounts(lambda d: d["antennas"])),
         names=("mounts.json",)),
    Case("mounts_unknown_key", "mounts", _imp(mounts=_m_set(("base",), [1])),
         names=("mounts.json",)),
    Case("mounts_antennas_empty", "mounts", _imp(mounts=_m_set(("antennas",), {})),
         names=("mounts.json",)),
    Case("mounts_antennas_list", "mounts", _imp(mounts=_m_set(("antennas",), [1])),
         names=("mounts.json",)),
    Case("mounts_3x3", "mounts", _imp(mounts=_m_set(("antennas", "1"), np.eye(3).tolist())),
         names=("mounts.json",)),
    Case("mounts_ragged", "mounts", _imp(mounts=_m_set(("antennas", "1"),
                                                        [[1, 0, 0, 0], [0, 1, 0], [0], []])),
         names=("mounts.json",)),
    Case("mounts_strings", "mounts", _imp(mounts=_m_set(("antennas", "1", 0, 0), "one")),
         names=("mounts.json",)),
    Case("mounts_bool", "mounts", _imp(mounts=_m_set(("antennas", "1", 0, 0), True)),
         names=("mounts.json",)),
    Case("mounts_nan", "mounts", _imp(mounts=lambda s: s.replace("1.0", "NaN", 1)),
         names=("mounts.json",)),
    Case("mounts_not_orthonormal", "mounts", _imp(mounts=_m_set(("antennas", "1", 0, 0), 2.0)),
         names=("mounts.json",)),
    Case("mounts_reflection", "mounts", _imp(mounts=_mounts(_rot_mount)),
         names=("mounts.json",)),
    Case("mounts_bottom_row", "mounts", _imp(mounts=_m_set(("antennas", "1", 3), [1, 2, 3, 4])),
         names=("mounts.json",)),
    Case("mounts_translation_huge", "mounts", _imp(mounts=_m_set(("antennas", "1", 0, 3),
                                                                  1e300)),
         names=("mounts.json",)),
    Case("mounts_duplicate_key", "mounts", _imp(mounts=_dup_keys_mounts),
         names=("mounts.json",)),
    Case("mounts_deep_nesting", "mounts", _imp(mounts=lambda s: "[" * 100000 + "]" * 100000),
         names=("mounts.json",)),
    Case("mounts_sparse_3gib", "size", lambda d: (_imp()(d), os.truncate(
        d / "mounts.json", 3 * 2**30))[0], names=("mounts.json",), timeout_s=30),
    Case("mounts_antenna_key_empty", "mounts", _imp(mounts=_mounts(
        lambda d: {"antennas": {"": d["antennas"]["1"], **d["antennas"]}})),
        names=("mounts.json",)),
    # --- options
    Case("option_phase_unit_bogus", "options", _imp(extra=("--phase-unit", "grad")),
         names=("phase-unit",)),
    Case("option_outside_bogus", "options", _imp(extra=("--outside", "keep")),
         names=("outside",)),
    # --- options of issue 18: clocks, sign, channel plans, column map, dialects
    Case("valid_channel_plan_etsi", "valid", _imp(plan="etsi"), "accept"),
    Case("valid_channel_plan_file", "valid", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n" + "".join(f"{k},{910e6 + k * 1e6!r}\n"
                                                     for k in range(1, 5))}), "accept"),
    Case("valid_phase_sign_minus", "valid", _imp(extra=("--phase-sign", "-1")), "accept"),
    Case("valid_time_offset", "valid", _imp(_log_all("time", lambda v: str(int(v) + 10**8)),
                                            extra=("--time-offset-s", "-100")), "accept"),
    Case("valid_epoch_log_tum_from_0", "valid", _imp(_log_all(
        "time", lambda v: str(int(v) + EPOCH_US))), "accept"),
    Case("valid_relative_log_epoch_tum", "valid", _imp(traj=_tum_all(
        0, lambda v: repr(float(v) + EPOCH_US / 1e6))), "accept"),
    Case("valid_map_columns", "valid", _imp(_log_header("id,ant,t [us],rssi,phi,ch"), extra=(
        "--map", "id=tag", "--map", "ant=antenna", "--map", "t [us]=time_us", "--map",
        "phi=phase", "--map", "ch=channel_index")), "accept"),
    Case("valid_octane_names", "valid", _imp(lambda s: _log_all(
        "channel", lambda v: repr(FCC_HZ[int(v)] / 1e6))(_log_header(
            "Epc,AntennaPortNumber,FirstSeenTime,PeakRssiInDbm,PhaseAngleInRadians,ChannelInMhz"
        )(s)), plan=None), "accept"),
    Case("valid_sllurp_names", "valid", _imp(lambda s: _log_all("phase", _llrp)(_log_header(
        "EPC-96,AntennaID,FirstSeenTimestampUTC,PeakRSSI,ImpinjRFPhaseAngle,ChannelIndex")(s))),
        "accept"),
    Case("valid_phase_rounded_above_2pi", "valid", _imp(_log_cell(5, "phase", "6.2832")),
         "accept"),
    Case("valid_octane_grouped_epc", "valid", _imp(_log_all(
        "epc", lambda v: " ".join(v[k:k + 4] for k in range(0, len(v), 4)))), "accept"),
    Case("valid_sllurp_bytes_epc", "valid", _imp(_log_all("epc", lambda v: f"b'{v.lower()}'")),
         "accept"),
    Case("valid_map_time_ms", "valid", _imp(_log_all("time", lambda v: repr(int(v) / 1000)),
                                            extra=("--map", "Timestamp_us=time_ms")), "accept"),
    Case("log_channel_index_no_plan", "options", _imp(plan=None), names=("--channel-plan",)),
    Case("log_channel_zero_based", "log-values", _imp(_log_all(
        "channel", lambda v: str(int(v) - 1)), plan="etsi"), names=("log.csv",)),
    Case("log_channel_fcc_under_etsi", "log-values", _imp(_log_cell(
        40, "channel", "17"), plan="etsi"), names=("log.csv",)),
    Case("option_channel_plan_missing_file", "options", _imp(plan="nope.csv"),
         names=("channel-plan",)),
    Case("plan_file_wrong_header", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "channel,mhz\n1,866.3\n"}), names=("plan.csv",)),
    Case("plan_file_mhz", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n1,866.3\n2,866.9\n"}), names=("plan.csv",)),
    Case("plan_file_repeated_index", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n1,866.3e6\n1,866.9e6\n"}), names=("plan.csv",)),
    Case("plan_file_fraction_index", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n1.5,866.3e6\n"}), names=("plan.csv",)),
    Case("plan_file_header_only", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n"}), names=("plan.csv",)),
    Case("plan_file_latin1", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n1,866.3e6 \xe9\n".encode("latin-1")}),
        names=("plan.csv",)),
    Case("plan_file_misses_a_channel", "channel plan", _imp(plan="plan.csv", files={
        "plan.csv": "index,frequency_hz\n1,866.3e6\n2,866.9e6\n"}), names=("log.csv",)),
    Case("option_phase_sign_bogus", "options", _imp(extra=("--phase-sign", "2")),
         names=("phase-sign",)),
    Case("option_time_offset_nan", "options", _imp(extra=("--time-offset-s", "nan")),
         names=("time-offset-s",)),
    Case("option_time_offset_huge", "options", _imp(extra=("--time-offset-s", "1e300")),
         names=("time-offset-s",)),
    Case("option_time_offset_text", "options", _imp(extra=("--time-offset-s", "soon")),
         names=("time-offset-s",)),
    Case("clock_both_epoch_apart", "time span", _imp(_log_all(
        "time", lambda v: str(int(v) + EPOCH_US)), traj=_tum_all(
            0, lambda v: repr(float(v) + EPOCH_US / 1e6 - 1e6))), names=("log.csv",)),
    Case("clock_both_relative_apart", "time span", _imp(_log_all(
        "time", lambda v: str(int(v) + 10**9))), names=("log.csv",)),
    Case("clock_epoch_log_longer_than_tum", "time span", _imp(_log_all(
        "time", lambda v: str(int(v) + EPOCH_US)), traj=_tum_first(50)), names=("log.csv",)),
    Case("clock_offset_puts_reads_outside", "time span", _imp(
        extra=("--time-offset-s", "5")), names=("log.csv",)),
    Case("option_map_unknown_field", "options", _imp(extra=("--map", "EPC=serial")),
         names=("--map",)),
    Case("option_map_unknown_column", "options", _imp(extra=("--map", "Serial=tag")),
         names=("--map",)),
    Case("option_map_no_equals", "options", _imp(extra=("--map", "EPC")), names=("--map",)),
    Case("option_map_column_twice", "options", _imp(extra=("--map", "EPC=tag", "--map",
                                                          "EPC=antenna")), names=("--map",)),
    Case("option_map_field_twice", "options", _imp(extra=("--map", "EPC=tag", "--map",
                                                         "Antenna Port=tag")),
         names=("--map",)),
    Case("option_map_empty_column", "options", _imp(extra=("--map", "=tag")),
         names=("--map",)),
    Case("log_map_time_s_on_us", "units", _imp(extra=("--map", "Timestamp_us=time_s")),
         names=("log.csv",)),
    Case("log_llrp_name_as_rad", "units", _imp(lambda s: _log_all("phase", _llrp)(_log_header(
        "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,ImpinjRFPhaseAngle,channel_index")(s)),
        extra=("--phase-unit", "rad")), names=("log.csv",)),
    Case("log_llrp_name_holding_radians", "units", _imp(_log_header(
        "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,ImpinjRFPhaseAngle,channel_index")),
        names=("log.csv",)),
    Case("log_tag_seen_count_3", "log-values", _imp(lambda s: _log_rows(
        lambda rows: [r[:-1] + [r[-1] + (",3" if i == 7 else ",1")] for i, r in enumerate(rows)])(
            _log_header("EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,channel_index,"
                        "TagSeenCount")(s))), names=("log.csv",)),
    Case("log_sllurp_epc_bytes_empty", "ids", _imp(_log_cell(5, "epc", "b''")),
         names=("log.csv",)),
    Case("log_itemtest_export", "log-structure", _imp(lambda s: "// 20/10/2025 14:40:07\n"
                                                      "// Timestamp, EPC, Antenna\n"
                                                      + s.replace(",", ";")),
         names=("log.csv",)),
    Case("log_frequency_in_mhz_as_hz", "units", _imp(lambda s: _log_all(
        "channel", lambda v: repr(FCC_HZ[int(v)] / 1e6))(_log_header(
            "EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,frequency")(s)), plan=None),
        names=("log.csv",)),
    Case("log_phase_above_2pi_beyond_rounding", "units", _imp(_log_cell(5, "phase", "6.35")),
         names=("log.csv",)),
]


def _mounts_case(name: str, *argv: str, expect: str = "reject",
                 names: tuple[str, ...] = ("--antenna",),
                 existing: str | None = None) -> Case:
    """``python -m relock mounts ARGV --out mounts.json``; ``existing``: a mounts.json there
    before (checked unchanged when the case is a refusal)."""
    def build(folder: Path) -> list[str]:
        if existing is not None:
            _write(folder, "mounts.json", existing)
        return [*argv, "--out", "mounts.json"]
    keep = existing is not None and expect == "reject"
    return Case(name, "mounts" if expect == "reject" else "valid", build, expect, names,
                outputs=() if keep else ("mounts.json",))


MOUNTS_CASES: list[Case] = [
    _mounts_case("valid", "--antenna", "1:height=0.63,tilt=30,side=left", "--antenna",
                 "2:height=1.07,tilt=15", expect="accept"),
    _mounts_case("valid_all_keys", "--antenna", "A_1:height=1,tilt=-90,side=back,yaw=-10,x=0.2,"
                 "y=-0.1,mast=0", "--lidar", "height=0.45,x=0.1", expect="accept"),
    _mounts_case("no_antenna", names=("--antenna",)),
    _mounts_case("no_height", "--antenna", "1:tilt=30"),
    _mounts_case("no_colon", "--antenna", "height=0.6"),
    _mounts_case("empty_id", "--antenna", ":height=0.6"),
    _mounts_case("fused_id", "--antenna", "fused:height=0.6"),
    _mounts_case("control_char_id", "--antenna", "a\x1b:height=0.6"),
    _mounts_case("tilt_out_of_range", "--antenna", "1:height=0.6,tilt=120"),
    _mounts_case("side_unknown", "--antenna", "1:height=0.6,side=up"),
    _mounts_case("height_text", "--antenna", "1:height=tall"),
    _mounts_case("height_nan", "--antenna", "1:height=nan"),
    _mounts_case("height_negative", "--antenna", "1:height=-0.6"),
    _mounts_case("height_huge", "--antenna", "1:height=1e300"),
    _mounts_case("x_inf", "--antenna", "1:height=0.6,x=inf"),
    _mounts_case("unknown_key", "--antenna", "1:height=0.6,roll=5"),
    _mounts_case("key_twice", "--antenna", "1:height=0.6,tilt=1,tilt=2"),
    _mounts_case("no_equals", "--antenna", "1:height"),
    _mounts_case("id_twice", "--antenna", "1:height=0.6", "--antenna", "1:height=0.9"),
    _mounts_case("lidar_no_height", "--antenna", "1:height=0.6", "--lidar", "x=0.1",
                 names=("--lidar",)),
    _mounts_case("out_not_a_mounts_file", "--antenna", "1:height=0.6",
                 existing='{"my": "notes"}\n', names=("mounts.json",)),
    _mounts_case("out_earlier_mounts_file", "--antenna", "1:height=0.6", expect="accept",
                 existing=json.dumps({"antennas": {"9": np.eye(4).tolist()}})),
]


SUITES: list[Suite] = [
    Suite("relock locate", [sys.executable, "-m", "relock", "locate"], LOCATE_CASES),
    Suite("relock import", [sys.executable, "-m", "relock", "import"], IMPORT_CASES),
    Suite("relock mounts", [sys.executable, "-m", "relock", "mounts"], MOUNTS_CASES),
]


def _add_sim_suites() -> None:
    """The simulator's commands and the env (benchmarks/input_sweep_sim.py), same runner."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import input_sweep_sim

    SUITES.extend(input_sweep_sim.suites(sys.modules[__name__]))


_add_sim_suites()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", help="suite name (repeatable)")
    ap.add_argument("--case", default="", help="only cases whose name contains this")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--verbose", action="store_true", help="print every case, not only failures")
    ap.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="seconds per case")
    ap.add_argument("--keep", default=None, help="keep the case folders under this folder")
    ap.add_argument("--code", default=str(ROOT),
                    help="checkout whose code the commands run (default: this one), e.g. an "
                         "older commit's tree for before/after figures")
    args = ap.parse_args(argv)
    suites = [s for s in SUITES if not args.only or s.name in args.only]
    names = {s.name for s in SUITES}
    unknown = set(args.only or ()) - names
    if unknown:
        print(f"input_sweep: unknown suite {sorted(unknown)[0]!r}; allowed: "
              + ", ".join(sorted(names)), file=sys.stderr)
        return 2
    for s in suites:
        seen = set()
        for c in s.cases:
            assert c.name not in seen, f"duplicate case name {c.name}"
            seen.add(c.name)
    if args.list:
        for s in suites:
            for c in s.cases:
                print(f"{s.name}\t{c.category}\t{c.name}\t{c.expect}")
        return 0
    if args.keep:
        scratch = Path(args.keep)
        scratch.mkdir(parents=True, exist_ok=True)
        tmp = None
    else:
        tmp = tempfile.TemporaryDirectory(prefix="input_sweep-")
        scratch = Path(tmp.name)
    total: Counter[str] = Counter()
    n_changed = 0
    try:
        for s in suites:
            results = []
            for c in s.cases:
                if args.case and args.case not in c.name:
                    continue
                results.append(run_case(s, c, scratch, args.timeout, Path(args.code)))
            report(s, results, args.verbose)
            total.update(r.outcome for r in results)
            n_changed += sum(r.changed for r in results)
    finally:
        if tmp is not None:
            tmp.cleanup()
    n = sum(total.values())
    print(f"\ntotal: {n} cases; " + ", ".join(f"{o} {total.get(o, 0)}" for o in OUTCOMES)
          + f"; input changed {n_changed}")
    return 0 if total.get("ok", 0) == n and n_changed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
