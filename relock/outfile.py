"""Where relock writes: its one atomic-write primitive and the guard of its single-file outputs.

- `atomic_write(path, write_fn)`: `write_fn(tmp)` fills `.NAME.tmp-PID-TOKEN[.ext]` beside
  `path` (created with mode 0666 minus the umask), which is then renamed onto `path`;
  removed on any exception (SIGTERM included, under `handle_signals`).
- `check_output(path, kind, inputs, force)`: before any work, refuse an output that is an
  input (always), a folder, or an existing non-empty file that is not an earlier output of
  that kind (a read table or an estimates table, by its columns) unless `force`; sweep dead
  temporaries beside it (those of processes that no longer run, of our pattern only).

`relock` imports nothing from `sim`, whose `sim.outputs.outdir` follows the same rules for folders.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import signal
import string
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

#: Our temporaries (the same pattern as `sim.outputs.outdir.TEMP_RE`).
TEMP_RE = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>[0-9]+)-[0-9a-z]{8}(?:\.[0-9A-Za-z]{1,12})?$")
_TOKEN = string.digits + string.ascii_lowercase


class OutputFileError(OSError):
    """An output file that may not be written (one-line message, exit status 2)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C's KeyboardInterrupt is (the same clean-up runs)."""


def atomic_write(path: str | os.PathLike[str], write_fn: Callable[[str], Any]) -> None:
    """Write `path` through a temporary sibling filled by `write_fn(tmp_path)` and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    token = "".join(secrets.choice(_TOKEN) for _ in range(8))
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}-{token}{path.suffix}"
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        write_fn(os.fspath(tmp))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


def sweep(folder: str | os.PathLike[str]) -> list[str]:
    """Remove our temporary files in `folder` whose process no longer runs; never raises."""
    done = []
    with contextlib.suppress(OSError):
        for e in os.scandir(folder):
            m = TEMP_RE.match(e.name)
            if m and e.is_file(follow_symlinks=False) and not _alive(int(m["pid"])):
                with contextlib.suppress(OSError):
                    os.unlink(e.path)
                    done.append(e.name)
    return done


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def table_columns(path: Path) -> list[str] | None:
    """The column names of a CSV (its header line) or Parquet file; None if unreadable."""
    try:
        if path.suffix.lower() == ".csv":
            with open(path, encoding="utf-8", newline="") as fh:
                head = fh.readline(1 << 16)
            return [c.strip().strip('"') for c in head.rstrip("\r\n").split(",")]
        # pyarrow on use (see the package docstring): `import relock` stays without it
        import pyarrow.parquet as pq

        return list(pq.read_schema(path).names)
    except Exception:  # not a table at all: not recognised
        return None


def check_output(path: str | os.PathLike[str], *, columns: Iterable[str], kind: str,
                 inputs: Iterable[str | os.PathLike[str]] = (), force: bool = False,
                 what: str = "--out") -> None:
    """Refuse (OutputFileError) to write `path` where that could lose data (see module)."""
    given = os.fspath(path)
    if given.strip() == "":
        raise OutputFileError(f"{what} '': give a file name")
    p = Path(given).resolve()
    for inp in inputs:
        ip = Path(inp).resolve()
        if ip == p or _same(ip, p):
            raise OutputFileError(f"{what} {given}: is the input {os.fspath(inp)}; write the "
                                  "output to another file")
    folder = p.parent
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise OutputFileError(f"{what} {given}: cannot write in {folder} (not a writable "
                              "folder)")
    if os.path.lexists(p):
        if p.is_dir():
            raise OutputFileError(f"{what} {given}: is a folder; give a file name")
        if not force and p.stat().st_size > 0 and table_columns(p) != list(columns):
            raise OutputFileError(f"{what} {given}: exists and is not {kind}; use --force to "
                                  "overwrite it or give a new file name")
    sweep(p.parent)


def _on_signal(signum: int, frame: Any) -> None:
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """SIGTERM raises `Terminated` within the block (command lines only; main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
