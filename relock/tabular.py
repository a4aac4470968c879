"""Guarded reading of the files a user hands to relock: tables (CSV, Parquet), text, JSON.

Every input goes through here before any of its content is trusted: the size is checked up
front (``MAX_FILE_BYTES``, ``MAX_ROWS``), text must be UTF-8 (an optional byte-order mark is
skipped; the first bad byte is named by line and offset), a table has one header row
without duplicated names and a bounded number of rows, ids are bounded in length
(``MAX_ID_CHARS``) before they become fixed-width numpy text, and the column converters name
the row and column of the first bad value. Every refusal is one ``ReadTableError`` line:
what, where, what is allowed.

(About 600 lines: every guarded reader of user files in one place, sharing the limits below
and one wording of refusals.)
"""

from __future__ import annotations

import codecs
import csv
import json
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Largest table file read [bytes] (a read table of ~10 million reads is about 1 GB of CSV).
MAX_FILE_BYTES = 2 * 2**30
#: Most data rows in one table.
MAX_ROWS = 10_000_000
#: Longest id (tag EPC, antenna port) [characters]; an EPC is at most 124 hex digits.
MAX_ID_CHARS = 256
#: Memory the ids of one column may take as fixed-width numpy text [bytes].
MAX_ID_TEXT_BYTES = 2 * 2**30
#: Longest header line [bytes].
MAX_HEADER_BYTES = 2**20
#: Longest field of a CSV row the reader takes in one piece [characters].
MAX_FIELD_CHARS = 2**24
#: Text characters never allowed in an id: C0/C1 controls (tab, newline, NUL, escape, ...)
#: and the Unicode line and paragraph separators.
_BAD_ID_CHARS = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


class ReadTableError(ValueError):
    """Bad read/estimate table or file; the message is one line naming what, where, allowed."""


@dataclass(frozen=True)
class Where:
    """How to name a data row in messages: ``f"{source} {unit} {index + base}"``."""

    source: str
    unit: str = "row"
    base: int = 1

    def at(self, i: int) -> str:
        return f"{self.source} {self.unit} {int(i) + self.base}"


def short(value: object, limit: int = 40) -> str:
    """repr of a value, cut to ``limit`` characters (a one-line, bounded quote of user data)."""
    s = value if isinstance(value, str) else repr(value)
    if len(s) > limit:
        return repr(s[:limit]) + f"... ({len(s)} characters)"
    return repr(s) if isinstance(value, str) else s


def one_line(text: str, limit: int = 200) -> str:
    """First line of a message, non-printable characters escaped, cut to ``limit``."""
    lines = str(text).strip().splitlines()
    s = lines[0] if lines else ""
    s = "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)
    return s if len(s) <= limit else s[:limit] + "..."


def _size_text(n: float) -> str:
    for unit, k in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{int(n)} bytes"


# ----------------------------------------------------------------------------- files, text

def check_file(path: Path, max_bytes: int, what: str) -> int:
    """Size of an existing regular file, refused up front when larger than ``max_bytes``."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ReadTableError(f"{path}: file not found") from None
    except OSError as exc:
        raise ReadTableError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ReadTableError(f"{path}: is a directory; allowed: a {what} file")
    if not stat.S_ISREG(st.st_mode):
        raise ReadTableError(f"{path}: not a regular file (a device, pipe or socket); "
                             f"allowed: a {what} file")
    if st.st_size > max_bytes:
        raise ReadTableError(
            f"{path}: {_size_text(st.st_size)} ({st.st_size} bytes); allowed: a {what} of at "
            f"most {_size_text(max_bytes)} ({max_bytes} bytes)")
    return int(st.st_size)


def _utf8_error(source: str, data: bytes, start: int, base_offset: int = 0,
                base_line: int = 1) -> ReadTableError:
    line = base_line + data.count(b"\n", 0, start)
    off = base_offset + start
    bad = data[start:start + 1].hex()
    hint = ""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff") and base_offset == 0:
        hint = " (the file looks like UTF-16: save it as UTF-8)"
    elif data[:4] == b"PAR1" and base_offset == 0:
        hint = " (the file looks like Parquet: name it .parquet)"
    elif data[:2] == b"\x1f\x8b" and base_offset == 0:
        hint = " (the file looks gzip-compressed: decompress it first)"
    return ReadTableError(
        f"{source} line {line}: byte 0x{bad} at offset {off} is not UTF-8 text{hint}; "
        "allowed: UTF-8 (ASCII is UTF-8)")


def decode_utf8(data: bytes, source: str) -> str:
    """UTF-8 bytes (an optional BOM skipped) -> str; else one line naming line and offset."""
    skip = 3 if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _utf8_error(source, data, exc.start + skip) from None


def read_text(path: str | os.PathLike[str], max_bytes: int, what: str) -> str:
    """Whole small text file, size-checked, UTF-8-checked (BOM skipped)."""
    p = Path(path)
    check_file(p, max_bytes, what)
    return decode_utf8(p.read_bytes(), str(p))


def _find_utf8_error(path: Path) -> ReadTableError | None:
    """The first invalid UTF-8 byte of a file, by line (error path only)."""
    offset = 0
    with open(path, "rb") as fh:
        for line_no, raw in enumerate(fh, 1):
            skip = 3 if line_no == 1 and raw.startswith(codecs.BOM_UTF8) else 0
            try:
                raw[skip:].decode("utf-8")
            except UnicodeDecodeError as exc:
                head = b"" if line_no > 1 else raw
                err = _utf8_error(str(path), raw, exc.start + skip, offset, line_no)
                if head[:2] in (b"\xff\xfe", b"\xfe\xff", b"\x1f\x8b") or head[:4] == b"PAR1":
                    err = _utf8_error(str(path), raw, exc.start + skip, 0, 1)
                return err
            offset += len(raw)
    return None


def read_json(path: str | os.PathLike[str], max_bytes: int, what: str) -> Any:
    """A small JSON file: size, UTF-8, syntax, no duplicated keys, no NaN/Infinity literals."""
    p = Path(path)
    text = read_text(p, max_bytes, what)
    if not text.strip():
        raise ReadTableError(f"{p}: empty file; allowed: a JSON {what}")

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise ReadTableError(f"{p}: key {short(k)} appears twice in one object; "
                                     "allowed: each key once")
            out[k] = v
        return out

    def constant(name: str) -> float:
        raise ReadTableError(f"{p}: {name} is not a JSON number; allowed: finite numbers")

    try:
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except json.JSONDecodeError as exc:
        raise ReadTableError(f"{p} line {exc.lineno} column {exc.colno}: not JSON "
                             f"({exc.msg})") from None
    except RecursionError:
        raise ReadTableError(f"{p}: JSON nested too deeply; allowed: a {what}") from None


# ----------------------------------------------------------------------------- tables

@dataclass
class Table:
    """Columns of a table file (pyarrow chunked arrays, CSV columns as text), by name."""

    source: str
    names: list[str]
    columns: dict[str, Any]  # name -> pyarrow.ChunkedArray
    n_rows: int


def _header(path: Path, size: int) -> list[str]:
    with open(path, "rb") as fh:
        head = fh.read(MAX_HEADER_BYTES + 1)
    end = head.find(b"\n")
    if end < 0:
        if len(head) > MAX_HEADER_BYTES:
            raise ReadTableError(f"{path} line 1: header longer than {MAX_HEADER_BYTES} bytes; "
                                 "allowed: a header row of column names")
        end = len(head)
    line = decode_utf8(head[:end], str(path)).rstrip("\r")
    if not line.strip():
        raise ReadTableError(f"{path} line 1: empty; allowed: a header row of column names "
                             "first")
    names = next(csv.reader([line]), [])
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise ReadTableError(f"{path}: column {short(n)} appears twice in the header; "
                                 "allowed: each column once")
        seen.add(n)
    for n in names:
        if not n.strip():
            raise ReadTableError(f"{path}: the header has an empty column name; allowed: "
                                 "named columns")
    return names


def _diagnose_csv(path: Path, n_cols: int) -> str | None:
    """First row whose field count differs from the header's (error path only)."""
    old = csv.field_size_limit()
    csv.field_size_limit(2**31 - 1)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rd = csv.reader(fh)
            next(rd, None)
            row = 0
            for fields in rd:
                if not fields:
                    continue
                row += 1
                longest = max(len(f) for f in fields)
                if longest > MAX_FIELD_CHARS:
                    return (f"{path} row {row} (line {rd.line_num}): a field of {longest} "
                            f"characters; allowed: at most {MAX_FIELD_CHARS}")
                if len(fields) != n_cols:
                    return (f"{path} row {row} (line {rd.line_num}): {len(fields)} fields; "
                            f"the header has {n_cols}")
    except (csv.Error, UnicodeDecodeError, OSError):
        return None
    finally:
        csv.field_size_limit(old)
    return None


def _arrow_msg(exc: BaseException) -> str:
    return one_line(str(exc), 160) or type(exc).__name__


def read_csv(path: str | os.PathLike[str], what: str = "table") -> Table:
    """A CSV file with a header row -> text columns; size, encoding, header, rows checked."""
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa
    import pyarrow.csv as pacsv

    p = Path(path)
    size = check_file(p, MAX_FILE_BYTES, what)
    if size == 0:
        raise ReadTableError(f"{p}: empty file; allowed: a CSV {what} with a header row")
    names = _header(p, size)
    batches = []
    n = 0
    try:
        reader = pacsv.open_csv(
            p,
            read_options=pacsv.ReadOptions(block_size=MAX_FIELD_CHARS, use_threads=False),
            convert_options=pacsv.ConvertOptions(
                column_types={h: pa.string() for h in names}, strings_can_be_null=False,
                auto_dict_encode=False),
        )
        if reader.schema.names != names:
            raise ReadTableError(f"{p}: cannot read the header row; allowed: one header row "
                                 "of column names")
        for batch in reader:
            n += batch.num_rows
            if n > MAX_ROWS:
                raise ReadTableError(f"{p}: more than {MAX_ROWS} data rows; allowed: at most "
                                     f"{MAX_ROWS} (split the file)")
            batches.append(batch)
    except ReadTableError:
        raise
    except Exception as exc:  # pyarrow parse errors: find the row, else keep to one line
        msg = str(exc)
        if "UTF8" in msg or "UTF-8" in msg:
            err = _find_utf8_error(p)
            if err is not None:
                raise err from None
        diag = _diagnose_csv(p, len(names))
        if diag is not None:
            raise ReadTableError(diag) from None
        raise ReadTableError(f"{p}: cannot parse CSV ({_arrow_msg(exc)})") from None
    tbl = pa.Table.from_batches(batches, schema=reader.schema)
    cols = {h: tbl.column(i) for i, h in enumerate(names)}
    return Table(str(p), names, cols, tbl.num_rows)


def _type_ok(kind: str, typ: Any) -> bool:
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa

    t = typ.value_type if pa.types.is_dictionary(typ) else typ
    text = pa.types.is_string(t) or pa.types.is_large_string(t)
    if kind == "id":
        return text or pa.types.is_integer(t)
    if kind == "number":
        return text or pa.types.is_integer(t) or pa.types.is_floating(t) or \
            pa.types.is_decimal(t)
    return text or pa.types.is_boolean(t) or pa.types.is_integer(t)  # "bool"


_KIND_ALLOWED = {"id": "text (or integers)", "number": "numbers (float or integer, or their text)",
                 "bool": "booleans (or true/false text)"}


def read_parquet(path: str | os.PathLike[str], kinds: dict[str, str],
                 what: str = "table") -> Table:
    """A Parquet file -> the columns named in ``kinds`` ("id", "number" or "bool"). Size, row
    count, duplicated names and column types are checked from the metadata before any data
    is read; text is read dictionary-encoded (a long repeated value is held once)."""
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    check_file(p, MAX_FILE_BYTES, what)
    try:
        pf = pq.ParquetFile(p)
        schema = pf.schema_arrow
        n = int(pf.metadata.num_rows)
    except Exception as exc:
        raise ReadTableError(f"{p}: not a readable Parquet file ({_arrow_msg(exc)})") from None
    names = list(schema.names)
    seen: set[str] = set()
    for h in names:
        if h in seen:
            raise ReadTableError(f"{p}: column {short(h)} appears twice; allowed: each "
                                 "column once")
        seen.add(h)
    if n > MAX_ROWS:
        raise ReadTableError(f"{p}: {n} rows; allowed: at most {MAX_ROWS} (split the file)")
    want = [h for h in names if h in kinds]
    for h in want:
        typ = schema.field(h).type
        if not _type_ok(kinds[h], typ):
            raise ReadTableError(f"{p}: column '{h}' has type {typ}; allowed: "
                                 f"{_KIND_ALLOWED[kinds[h]]}")
    text = [h for h in want if pa.types.is_string(schema.field(h).type)
            or pa.types.is_large_string(schema.field(h).type)]
    try:
        tbl = pq.read_table(p, columns=want, read_dictionary=text or None)
    except Exception as exc:
        raise ReadTableError(f"{p}: not a readable Parquet file ({_arrow_msg(exc)})") from None
    cols = {h: tbl.column(h) for h in want}
    return Table(str(p), names, cols, n)


def check_columns(table: Table, required: tuple[str, ...], exact: bool = True) -> None:
    """Missing columns (and, if ``exact``, unknown ones) are one-line errors."""
    missing = [c for c in required if c not in table.names]
    if missing:
        found = ", ".join(short(h, 20) for h in table.names[:12])
        more = " ..." if len(table.names) > 12 else ""
        raise ReadTableError(
            f"{table.source}: missing column(s) {', '.join(missing)}; required: "
            f"{','.join(required)} (found: {found}{more})")
    if exact:
        extra = [h for h in table.names if h not in required]
        if extra:
            raise ReadTableError(
                f"{table.source}: unknown column {short(extra[0], 40)}; allowed: exactly "
                f"{','.join(required)}")


# ----------------------------------------------------------------------------- converters

def check_id_text(value: str, label: str, where_text: str, reserved: tuple[str, ...] = ()
                  ) -> None:
    """One id (``label`` names it in messages, e.g. "column 'tag'"): non-empty, at most
    MAX_ID_CHARS, no control characters, no surrounding spaces, not reserved."""
    if value == "":
        raise ReadTableError(f"{where_text}: {label} is empty; allowed: a non-empty id")
    if len(value) > MAX_ID_CHARS:
        raise ReadTableError(
            f"{where_text}: {label} is {len(value)} characters long; allowed: ids of "
            f"at most {MAX_ID_CHARS} characters")
    m = _BAD_ID_CHARS.search(value)
    if m:
        raise ReadTableError(
            f"{where_text}: {label} is {short(value)}, with control character "
            f"U+{ord(m.group()):04X}; allowed: printable text")
    if value != value.strip():
        raise ReadTableError(
            f"{where_text}: {label} is {short(value)}, with surrounding spaces; "
            "allowed: an id without leading or trailing spaces")
    if value in reserved:
        raise ReadTableError(
            f"{where_text}: {label} is {value!r}, a reserved name (the estimates "
            f"table uses it for fused rows); allowed: any other id")


def id_column(col: Any, name: str, where: Where, reserved: tuple[str, ...] = (),
              strip: bool = False) -> np.ndarray:
    """Text or integer pyarrow column -> (N,) numpy str, every distinct id checked
    (``check_id_text``) before the fixed-width array is built. ``strip``: trim spaces first."""
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa
    import pyarrow.compute as pc

    typ = col.type
    if pa.types.is_dictionary(typ):
        vt = typ.value_type
        col = col.unify_dictionaries() if col.num_chunks > 1 else col
        ok = pa.types.is_string(vt) or pa.types.is_large_string(vt) or pa.types.is_integer(vt)
    else:
        ok = pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_integer(typ)
    if not ok:
        raise ReadTableError(f"{where.source}: column '{name}' has type {typ}; allowed: text "
                             "(or integers)")
    if not pa.types.is_dictionary(typ):
        if not (pa.types.is_string(typ) or pa.types.is_large_string(typ)):
            col = pc.cast(col, pa.string())
        col = pc.dictionary_encode(col)
        col = col.unify_dictionaries() if col.num_chunks > 1 else col
    arr = col.combine_chunks() if col.num_chunks else pa.array([], pa.string()).dictionary_encode()
    values = arr.dictionary
    if not (pa.types.is_string(values.type) or pa.types.is_large_string(values.type)):
        values = pc.cast(values, pa.string())
    if strip:
        values = pc.utf8_trim_whitespace(values)
    idx = arr.indices.to_numpy(zero_copy_only=False) if arr.null_count == 0 else None
    if idx is None:
        nulls = np.asarray(arr.is_null().to_numpy(zero_copy_only=False))
        i = int(np.argmax(nulls))
        raise ReadTableError(f"{where.at(i)}: column '{name}' is empty; allowed: a non-empty id")
    lengths = np.asarray(pc.utf8_length(values).to_numpy(zero_copy_only=False), np.int64)
    if lengths.size and lengths.max() > MAX_ID_CHARS:
        k = int(np.argmax(lengths > MAX_ID_CHARS))
        i = int(np.flatnonzero(idx == k)[0])
        raise ReadTableError(
            f"{where.at(i)}: column '{name}' is {int(lengths[k])} characters long; allowed: "
            f"ids of at most {MAX_ID_CHARS} characters")
    py_values = values.to_pylist()
    bad = np.zeros(len(py_values), bool)
    for k, v in enumerate(py_values):  # distinct ids only
        try:
            check_id_text(v, f"column '{name}'", "", reserved)
        except ReadTableError:
            bad[k] = True
    if bad.any():
        rows = np.flatnonzero(bad[idx])
        if rows.size:
            i = int(rows[0])
            check_id_text(py_values[int(idx[i])], f"column '{name}'", where.at(i), reserved)
    width = int(lengths.max()) if lengths.size else 1
    need = len(idx) * max(width, 1) * 4
    if need > MAX_ID_TEXT_BYTES:
        raise ReadTableError(
            f"{where.source}: column '{name}': {len(idx)} ids of up to {width} characters need "
            f"{_size_text(need)} of memory; allowed: at most {_size_text(MAX_ID_TEXT_BYTES)} "
            "(shorter ids or fewer rows)")
    table = np.asarray(py_values, dtype=f"<U{max(width, 1)}")
    return table[idx] if idx.size else np.zeros(0, dtype="<U1")


def _py_floats(vals: list[Any], name: str, where: Where) -> np.ndarray:
    out = np.empty(len(vals), dtype=np.float64)
    for i, v in enumerate(vals):
        if v is None or (isinstance(v, str) and v.strip() == ""):
            raise ReadTableError(f"{where.at(i)}: column '{name}' is empty; allowed: a number")
        try:
            out[i] = float(v)
        except (TypeError, ValueError, OverflowError):
            raise ReadTableError(
                f"{where.at(i)}: column '{name}' is {short(v)}; allowed: a number") from None
    return out


#: Longest text of one number [characters].
MAX_NUMBER_CHARS = 100


def float_column(col: Any, name: str, where: Where) -> np.ndarray:
    """Numeric or text pyarrow column -> (N,) float64; the first non-number is named.
    A dictionary-encoded column is parsed once per distinct value."""
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa
    import pyarrow.compute as pc

    typ = col.type
    if pa.types.is_dictionary(typ):
        if col.null_count:
            nulls = np.asarray(col.is_null().to_numpy(zero_copy_only=False))
            raise ReadTableError(f"{where.at(int(np.argmax(nulls)))}: column '{name}' is empty; "
                                 "allowed: a number")
        col = col.unify_dictionaries() if col.num_chunks > 1 else col
        arr = col.combine_chunks() if col.num_chunks else None
        if arr is None:
            return np.zeros(0)
        idx = arr.indices.to_numpy(zero_copy_only=False)
        values = arr.dictionary
        if pa.types.is_string(values.type) or pa.types.is_large_string(values.type):
            lengths = np.asarray(pc.utf8_length(values).to_numpy(zero_copy_only=False))
            if lengths.size and lengths.max() > MAX_NUMBER_CHARS:
                k = int(np.argmax(lengths > MAX_NUMBER_CHARS))
                i = int(np.flatnonzero(idx == k)[0])
                raise ReadTableError(f"{where.at(i)}: column '{name}' is {int(lengths[k])} "
                                     f"characters long; allowed: a number")
        used = np.zeros(len(values), bool)
        used[idx] = True
        vals = values.to_pylist()                 # distinct values, each parsed once
        parsed = np.zeros(len(vals))
        bad = np.zeros(len(vals), bool)
        for j in np.flatnonzero(used).tolist():
            try:
                parsed[j] = float(vals[j])
            except (TypeError, ValueError, OverflowError):
                bad[j] = True
        if bad.any():
            i = int(np.argmax(bad[idx]))
            v = vals[int(idx[i])]
            what = "empty" if v is None or str(v).strip() == "" else short(v)
            raise ReadTableError(f"{where.at(i)}: column '{name}' is {what}; allowed: a number")
        return parsed[idx]
    numeric = pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_decimal(typ)
    text = pa.types.is_string(typ) or pa.types.is_large_string(typ)
    if not (numeric or text):
        raise ReadTableError(f"{where.source}: column '{name}' has type {typ}; allowed: "
                             f"{_KIND_ALLOWED['number']}")
    if col.null_count:
        nulls = np.asarray(col.is_null().to_numpy(zero_copy_only=False))
        i = int(np.argmax(nulls))
        raise ReadTableError(f"{where.at(i)}: column '{name}' is empty; allowed: a number")
    if numeric:  # integers beyond 2^53 round to the nearest float
        return np.asarray(pc.cast(col, pa.float64(), safe=False).to_numpy(
            zero_copy_only=False), dtype=np.float64)
    try:
        return np.asarray(pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False),
                          dtype=np.float64)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        pass  # spaces, underscores, a bad value: Python's float() rules, row by row
    return _py_floats(col.to_pylist(), name, where)


def bool_column(col: Any, name: str, where: Where) -> np.ndarray:
    """Boolean or text (true/false/1/0/yes/no) pyarrow column -> (N,) bool."""
    # pyarrow on use (see the package docstring): `import relock` stays without it
    import pyarrow as pa

    if pa.types.is_boolean(col.type) and not col.null_count:
        return np.asarray(col.to_numpy(zero_copy_only=False), dtype=bool)
    vals = col.to_pylist()
    out = np.empty(len(vals), bool)
    for i, v in enumerate(vals):
        s = str(v).strip().lower()
        if s in ("true", "1", "yes"):
            out[i] = True
        elif s in ("false", "0", "no"):
            out[i] = False
        else:
            raise ReadTableError(f"{where.at(i)}: column '{name}' is {short(v)}; "
                                 "allowed: true/false")
    return out


def first_duplicate(keys: list[np.ndarray]) -> tuple[int, int, int] | None:
    """Rows equal in every key array: (how many rows repeat an earlier row, the first such
    row, the earlier row it repeats), or None. Keys: (N,) arrays (text or numbers)."""
    n = len(keys[0]) if keys else 0
    if n < 2:
        return None
    cols = [np.asarray(k) for k in keys]  # compared as values: -0.0 == 0.0 (no NaN here)
    order = np.lexsort(cols[::-1])        # stable: equal rows keep file order
    same = np.ones(n - 1, bool)
    for c in cols:
        cs = c[order]
        same &= cs[1:] == cs[:-1]
    if not same.any():
        return None
    group = np.concatenate([[0], np.cumsum(~same)])
    dup_pos = np.flatnonzero(same) + 1          # positions (in order) of repeats
    rows = order[dup_pos]
    j = int(np.argmin(rows))
    first_row = int(rows[j])
    g = group[dup_pos[j]]
    original = int(order[np.flatnonzero(group == g)[0]])
    return int(dup_pos.size), first_row, original


def finite_or_raise(v: np.ndarray, name: str, where: Where) -> None:
    bad = ~np.isfinite(v)
    if bad.any():
        i = int(np.argmax(bad))
        raise ReadTableError(f"{where.at(i)}: column '{name}' is {float(v[i])!r}; allowed: "
                             "finite numbers (no NaN/inf/empty)")


def is_whole(v: np.ndarray) -> np.ndarray:
    """(N,) bool: finite and integer-valued."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(v) & (np.floor(v) == v)


__all__ = [
    "MAX_FILE_BYTES", "MAX_ID_CHARS", "MAX_ID_TEXT_BYTES", "MAX_ROWS", "ReadTableError",
    "Table", "Where", "bool_column", "check_columns", "check_file", "check_id_text",
    "decode_utf8", "first_duplicate", "float_column", "id_column", "one_line", "read_csv",
    "read_json", "read_parquet", "read_text", "short",
]
