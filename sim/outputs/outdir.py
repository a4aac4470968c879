"""Where and how every `sim` command writes: output folders and files that lose no data.

One mechanism for every command that takes ``--out``:

- **Marker.** A folder a command wrote holds `.relock-out.json`: the command, the tool's
  version and every file and folder the command wrote there (deterministic: no time, no
  PID). ``--out DIR`` takes a missing or empty DIR, or an earlier output of the same command;
  any other folder needs ``--force``.
- **Atomic.** A run is written into a temporary sibling `.DIR.tmp-<PID>-<token>` and put in
  place at the end by one exchange of the two names (`renameat2(RENAME_EXCHANGE)`; two
  renames where the file system lacks it, with `.DIR.old-<PID>-<token>` between them, which
  the next run puts back if it finds DIR missing). Killed at any moment, DIR is either absent
  or the previous complete run.
- **Nothing lost.** Replacing an earlier run drops only what its marker lists; everything
  else in DIR (a user's notes, a folder they added) is carried into the new run (hard links,
  or a copy where a link is not allowed) before the exchange. With ``--force`` on a foreign
  folder nothing is dropped either, except that a file of a name the command writes is
  replaced by the new one. Without ``--force`` such a collision is refused at the end and
  the earlier run is left as it was.
- **Clean.** Temporaries carry the owning PID; SIGTERM and SIGINT remove them
  (`handle_signals`, installed by the command lines only), and the next command that
  writes beside them removes those of processes that no longer run (`sweep`).
- **Umask.** Files and folders are created with the default modes (0666 / 0777 minus the
  umask), temporaries too.

Single-file outputs (`check_output_file`) never overwrite a file that is not recognisably an
earlier output of the same kind unless forced, and never an input.

The file primitives below it (signals, temporaries, atomic files, renames) are
`sim.outputs.tempfiles`; the ones commands use are re-exported here.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterable, Iterator, Sequence
from importlib.metadata import version
from pathlib import Path
from typing import Any

from sim.outputs.tempfiles import (
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    TEMP_RE,
    Terminated,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    deferred_signals,
    exchange,
    exit_status,
    handle_signals,
    is_stale_temporary,
    pid_alive,
    remove_quietly,
    rename_noreplace,
    sweep,
    temp_name,
)

__all__ = [
    # this module's
    "MARKER", "MARKER_SCHEMA", "OutputDir", "OutputError", "check_output_file", "marker_text",
    "read_marker", "safe_name", "tool_version", "tree",
    # sim.outputs.tempfiles', which every command uses beside OutputDir
    "EXIT_INTERRUPTED", "EXIT_TERMINATED", "TEMP_RE", "Terminated", "atomic_path",
    "atomic_write_bytes", "atomic_write_text", "exit_status", "handle_signals", "pid_alive",
    "sweep", "temp_name",
]

#: Name of the marker file in every folder a command wrote.
MARKER = ".relock-out.json"
MARKER_SCHEMA = "relock-testbed/out/1"
_MAX_MARKER_BYTES = 50_000_000


class OutputError(OSError):
    """An output that cannot or may not be written (one-line message, exit status 2)."""


# ---------------------------------------------------------------- names and paths

_UNSAFE = re.compile(r"[^0-9A-Za-z._+-]")


def safe_name(name: str, used: Iterable[str] = (), fallback: str = "run") -> str:
    """`name` as one safe path component: characters other than letters, digits and
    `._+-` become `_`, leading dots are dropped, at most 100 characters, never empty, `.`
    or `..`; `-2`, `-3`, ... appended when it is among `used` (compared case-blind)."""
    s = _UNSAFE.sub("_", str(name)).lstrip(".")[:100] or fallback
    taken = {u.lower() for u in used}
    out, k = s, 2
    while out.lower() in taken:
        out, k = f"{s}-{k}", k + 1
    return out


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _check_inputs(out: Path, given: str, inputs: Iterable[str | os.PathLike[str]],
                  what: str) -> None:
    """Refuse an output that is an input or holds one (resolved paths and samefile)."""
    for inp in inputs:
        if inp is None or os.fspath(inp) == "":
            continue
        ip = Path(inp).resolve()
        if ip == out or _same(ip, out):
            raise OutputError(f"{what} {given}: is the input {os.fspath(inp)}; write the "
                              "output to another path")
        if out in ip.parents or any(_same(q, out) for q in ip.parents):
            raise OutputError(f"{what} {given}: holds the input {os.fspath(inp)}; write the "
                              "output to another folder")


def _check_path(path: str | os.PathLike[str], what: str) -> tuple[Path, str]:
    given = os.fspath(path)
    if given.strip() == "":
        raise OutputError(f"{what} '': an empty path names the current folder; give a new "
                          "or empty folder")
    p = Path(given).resolve()
    if p.parent == p:
        raise OutputError(f"{what} {given}: is the root of the file system; give a new or "
                          "empty folder")
    return p, given


def _writable_ancestor(p: Path) -> None:
    """Fail early (OutputError) when nothing could be created at `p` later."""
    a = p.parent
    while not os.path.lexists(a) and a.parent != a:
        a = a.parent
    if not a.is_dir():
        raise OutputError(f"cannot write run directory {p}: {a} is a file, not a folder")
    if not os.access(a, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write run directory {p}: permission denied in {a}")


def _make_parents(folder: Path) -> list[Path]:
    """Create `folder` and missing parents; return those created (deepest last)."""
    missing: list[Path] = []
    a = folder
    while not os.path.lexists(a):
        missing.append(a)
        a = a.parent
    created = []
    try:
        for d in reversed(missing):
            os.mkdir(d)
            created.append(d)
    except OSError as exc:
        _remove_empty(created)
        raise OutputError(f"cannot write run directory {folder}: "
                          f"{exc.strerror or exc}") from None
    return created


def _remove_empty(created: Sequence[Path]) -> None:
    for d in reversed(created):
        with contextlib.suppress(OSError):
            os.rmdir(d)


# ---------------------------------------------------------------- the marker

def tool_version() -> str:
    """The installed distribution's version (the marker's `version`)."""
    try:
        return version("relock-testbed")
    except Exception:  # not installed (a source checkout on PYTHONPATH)
        return "unknown"


def read_marker(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The marker of `folder`, or None when it has none or it is not one of ours."""
    p = Path(folder) / MARKER
    try:
        if p.is_symlink() or not p.is_file() or p.stat().st_size > _MAX_MARKER_BYTES:
            return None
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if (not isinstance(data, dict) or data.get("schema") != MARKER_SCHEMA
            or not isinstance(data.get("command"), str)
            or not isinstance(data.get("files"), list)
            or not all(isinstance(f, str) for f in data["files"])):
        return None
    return data


def marker_text(command: str, files: Iterable[str]) -> str:
    return json.dumps({"schema": MARKER_SCHEMA, "command": command, "version": tool_version(),
                       "files": sorted(set(files))}, indent=1) + "\n"


def tree(folder: str | os.PathLike[str]) -> list[str]:
    """Every entry below `folder` as a relative POSIX path, folders with a trailing `/`,
    sorted; the top-level marker left out."""
    root = Path(folder)
    out: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        for d in list(dirnames):
            if os.path.islink(os.path.join(dirpath, d)):  # a link to a folder: an entry
                dirnames.remove(d)
                out.append((rel / d).as_posix())
            else:
                out.append((rel / d).as_posix() + "/")
        for f in filenames:
            r = (rel / f).as_posix()
            if r != MARKER:
                out.append(r)
    return sorted(out)


# ---------------------------------------------------------------- carrying a user's files

def _clone(src: str, dst: str) -> None:
    """Put a user's entry `src` at `dst` as well (hard links; copies where not allowed)."""
    if os.path.isdir(src) and not os.path.islink(src):
        if os.path.ismount(src):
            raise OutputError(f"{src} is a mount point; cannot carry it into the new run "
                              "(unmount it or write the run to a new folder)")
        os.mkdir(dst)
        for e in sorted(os.scandir(src), key=lambda e: e.name):
            _clone(e.path, os.path.join(dst, e.name))
        shutil.copystat(src, dst, follow_symlinks=False)
        return
    try:
        os.link(src, dst, follow_symlinks=False)
    except OSError:
        if os.path.islink(src):
            os.symlink(os.readlink(src), dst)
        elif os.path.isfile(src):
            shutil.copy2(src, dst)
        else:
            raise


class _Carry:
    """Walks an existing folder and clones into the new run whatever it does not drop."""

    def __init__(self, given: str, command: str, ours: set[str], written: set[str],
                 force: bool):
        self.given, self.command, self.ours, self.written = given, command, ours, written
        self.force = force

    def run(self, src: Path, dst: Path) -> None:
        try:
            self._walk(src, dst, "")
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"cannot keep {exc.filename or src} in the new run of "
                              f"{self.given}: {exc.strerror or exc}; move it out of "
                              f"{self.given} or write to a new folder") from None

    def _walk(self, src: Path, dst: Path, rel: str) -> None:
        for e in sorted(os.scandir(src), key=lambda e: e.name):
            r = rel + e.name
            if (not rel and e.name == MARKER) or TEMP_RE.match(e.name):
                continue
            is_dir = e.is_dir(follow_symlinks=False)
            target = dst / e.name
            if is_dir and (r + "/") in self.ours:  # our folder: keep what the user put in it
                if target.is_dir() and not target.is_symlink():
                    self._walk(Path(e.path), target, r + "/")
                elif not os.path.lexists(target):
                    self._walk_lazy(Path(e.path), target, r + "/")
                else:
                    self._walk_lazy(Path(e.path), None, r + "/")
                continue
            if not is_dir and r in self.ours:
                continue  # our earlier file: replaced or dropped
            if os.path.lexists(target):  # the user's entry where the new run wrote one
                if is_dir and target.is_dir() and not target.is_symlink():
                    self._walk(Path(e.path), target, r + "/")
                    continue
                if self.force:
                    continue
                raise OutputError(
                    f"{self.given}/{r} was not written by an earlier `{self.command}` and "
                    "this run writes that name; move it away or use --force (the earlier "
                    "run is left as it was)")
            _clone(e.path, os.fspath(target))

    def _walk_lazy(self, src: Path, dst: Path | None, rel: str) -> None:
        """Our old folder that the new run does not write: keep only the user's entries."""
        keep = [e for e in os.scandir(src) if not TEMP_RE.match(e.name) and not (
            (e.is_dir(follow_symlinks=False) and (rel + e.name + "/") in self.ours)
            or (not e.is_dir(follow_symlinks=False) and (rel + e.name) in self.ours))]
        nested = [e for e in os.scandir(src)
                  if e.is_dir(follow_symlinks=False) and (rel + e.name + "/") in self.ours]
        if not keep and not any(self._has_user_entries(Path(e.path), rel + e.name + "/")
                                for e in nested):
            return
        if dst is None:  # the new run wrote a file of this folder's name
            if self.force:
                return
            raise OutputError(
                f"{self.given}/{rel} holds files not written by `{self.command}` and this run "
                "writes a file of that name; move them away or use --force")
        os.mkdir(dst)
        shutil.copystat(src, dst, follow_symlinks=False)
        self._walk(src, dst, rel)

    def _has_user_entries(self, src: Path, rel: str) -> bool:
        for e in os.scandir(src):
            if TEMP_RE.match(e.name):
                continue
            if e.is_dir(follow_symlinks=False) and (rel + e.name + "/") in self.ours:
                if self._has_user_entries(Path(e.path), rel + e.name + "/"):
                    return True
            elif not (not e.is_dir(follow_symlinks=False) and (rel + e.name) in self.ours):
                return True
        return False


# ---------------------------------------------------------------- output folders

class OutputDir:
    """A folder one command writes: checked before the work, put in place at the end.

    `command` identifies the writer (e.g. "testbed run"); an existing folder whose marker
    names another command, or a non-empty folder without a marker, needs `force`.
    `inputs`: files the command reads, which the folder may neither be nor hold.
    Construction checks everything it can without writing (and raises OutputError); then
    `staged()` (a whole run, atomically), `update(replaces)` (add or replace some files of an
    earlier run, atomically) or `in_place(planned)` (a resumable folder) does the writing.
    """

    def __init__(self, path: str | os.PathLike[str], command: str, *, force: bool = False,
                 inputs: Iterable[str | os.PathLike[str]] = (), what: str = "--out"):
        self.path, self.given = _check_path(path, what)
        self.command, self.force, self.what = command, force, what
        self.inputs = [os.fspath(i) for i in inputs if i is not None]
        try:
            cwd = Path.cwd()
        except OSError:  # the current folder was removed
            cwd = Path("/nonexistent-cwd")
        if self.path == cwd or self.path in cwd.parents:
            raise OutputError(f"{what} {self.given}: is the current folder or holds it; give a "
                              f"new folder, e.g. {os.path.join(self.given, 'run')}")
        _check_inputs(self.path, self.given, self.inputs, what)
        self.check()

    # -- state
    def state(self) -> tuple[str, dict[str, Any] | None]:
        """("new" | "empty" | "ours" | "foreign", marker or None) of the folder now."""
        p = self.path
        if not os.path.lexists(p):
            _writable_ancestor(p)
            return "new", None
        if not p.is_dir():
            raise OutputError(f"cannot write run directory {p}: a file is in the way")
        marker = read_marker(p)
        if marker is not None and marker["command"] == self.command:
            return "ours", marker
        try:
            names = [n for n in os.listdir(p) if not is_stale_temporary(n)]
        except OSError as exc:
            raise OutputError(f"cannot read {p}: {exc.strerror or exc}") from None
        return ("empty" if not names else "foreign"), marker

    def check(self) -> str:
        """Raise OutputError unless this command may write the folder; return its state."""
        state, marker = self.state()
        if state == "foreign" and not self.force:
            if marker is not None:
                raise OutputError(
                    f"{self.what} {self.given}: holds an earlier output of `{marker['command']}`,"
                    f" not of `{self.command}`; use --force to write into it anyway (its other "
                    "files are kept) or give a new or empty folder")
            raise OutputError(
                f"{self.what} {self.given}: folder is not empty and not an earlier output of "
                f"`{self.command}`; use --force (keeps its files, replaces those of the names "
                f"`{self.command}` writes) or give a new or empty folder")
        if os.path.lexists(self.path) and not os.access(self.path.parent, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write run directory {self.path}: permission denied in "
                              f"{self.path.parent}")
        return state

    # -- a whole run
    @contextlib.contextmanager
    def staged(self) -> Iterator[Path]:
        """Yield an empty temporary sibling to write the run into; on success it replaces
        the folder atomically (carrying over what the user put there), on any exception it
        is removed and the folder is left as it was."""
        self.check()
        created = _make_parents(self.path.parent)
        sweep(self.path.parent)
        tmp = self.path.parent / temp_name(self.path.name)
        try:
            os.mkdir(tmp)
        except OSError as exc:
            _remove_empty(created)
            raise OutputError(f"cannot write run directory {self.path}: "
                              f"{exc.strerror or exc}") from None
        try:
            yield tmp
            self._commit(tmp, tree(tmp), drop=None)
        except BaseException:
            remove_quietly(tmp)  # the partial new run, or after the exchange the old one
            _remove_empty(created)
            raise

    @contextlib.contextmanager
    def update(self, replaces: Iterable[str]) -> Iterator[Path]:
        """Yield a temporary sibling to write some files into; at the end they are added to
        the existing folder (replacing earlier ones of the same names) atomically: the
        folder's other entries are carried over as they are, and the marker gains the new
        files."""
        state = self.check()
        if state in ("new", "empty"):
            raise OutputError(f"{self.given}: not a run directory")
        sweep(self.path.parent)
        tmp = self.path.parent / temp_name(self.path.name)
        try:
            os.mkdir(tmp)
        except OSError as exc:
            raise OutputError(f"cannot write into {self.path}: {exc.strerror or exc}") from None
        try:
            yield tmp
            written = tree(tmp)
            self._commit(tmp, written, drop=set(replaces) | set(written))
        except BaseException:
            remove_quietly(tmp)
            raise

    def _commit(self, tmp: Path, written: list[str], drop: set[str] | None) -> None:
        state = self.check()  # the folder may have changed while the run was computed
        marker = read_marker(self.path) if state in ("ours", "foreign") else None
        if drop is None:  # a whole run: drop the earlier run's files
            ours = set(marker["files"]) if state == "ours" and marker else set()
            files = set(written)
            command = self.command
        else:  # an update: drop only the earlier versions (ours) of the files it replaces
            listed = set(marker["files"]) if marker else set()
            ours = drop & listed
            files = (listed - ours) | set(written)
            command = marker["command"] if marker else self.command
        with open(tmp / MARKER, "w", encoding="utf-8") as fh:
            fh.write(marker_text(command, files))
        if state == "new":
            with deferred_signals():
                rename_noreplace(tmp, self.path)
            return
        _Carry(self.given, self.command, ours, set(written), self.force).run(self.path, tmp)
        with deferred_signals():
            exchange(tmp, self.path)
            remove_quietly(tmp)  # the previous run (the user's files live on in the new one)

    # -- a resumable folder
    @contextlib.contextmanager
    def in_place(self, planned: Iterable[str] = ()) -> Iterator[Path]:
        """Write into the folder itself (a resumable study: each file atomic, a log only
        appended). The marker is written first, with `planned` names, and completed at the
        end with whatever the block created or changed (also when it fails)."""
        state = self.check()
        created = _make_parents(self.path)
        sweep(self.path.parent)
        sweep(self.path)
        marker = read_marker(self.path) if state == "ours" else None
        listed = set(marker["files"]) if marker else set()
        before = _snapshot(self.path)
        base = listed | set(planned) if state in ("new", "empty", "ours") else listed
        atomic_write_text(self.path / MARKER, marker_text(self.command, base))
        ok = False
        try:
            yield self.path
            ok = True
        finally:
            after = _snapshot(self.path)
            changed = {r for r, s in after.items() if before.get(r) != s}
            if not ok and not changed and created:
                remove_quietly(self.path / MARKER)
                _remove_empty(created)
            else:
                with contextlib.suppress(OSError):
                    atomic_write_text(self.path / MARKER,
                                      marker_text(self.command, base | changed))


def _snapshot(folder: Path) -> dict[str, tuple[int, int, int]]:
    out: dict[str, tuple[int, int, int]] = {}
    for r in tree(folder):
        if r.endswith("/"):
            continue
        try:
            st = os.lstat(folder / r)
        except OSError:
            continue
        out[r] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return out


# ---------------------------------------------------------------- single files

def check_output_file(path: str | os.PathLike[str], *, kind: str,
                      recognise: Callable[[Path], bool], force: bool = False,
                      inputs: Iterable[str | os.PathLike[str]] = (),
                      what: str = "--out") -> Path:
    """Check a single-file output before the work; return its resolved path.

    Refused (OutputError): an empty path, a folder, an input (always), and an existing
    non-empty file for which `recognise(path)` is False (`kind` names what it should be),
    unless `force`. Sweeps dead temporaries beside it.
    """
    p, given = _check_path(path, what)
    _check_inputs(p, given, inputs, what)
    if os.path.lexists(p):
        if p.is_dir():
            raise OutputError(f"{what} {given}: is a folder; give a file name")
        if not force and p.stat().st_size > 0 and not recognise(p):
            raise OutputError(f"{what} {given}: exists and is not {kind}; use --force to "
                              "overwrite it or give a new file name")
    else:
        _writable_ancestor(p)
    sweep(p.parent)
    return p
