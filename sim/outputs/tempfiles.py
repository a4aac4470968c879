"""Crash-safe file primitives under every `sim` output (`sim.outputs.outdir` builds on them).

Signals: `handle_signals` turns SIGTERM and SIGINT into exceptions, which `deferred_signals`
holds back while a run is being put in place. Temporaries: `.NAME.tmp-PID-TOKEN` and
`.NAME.old-PID-TOKEN` beside their target, carrying the owning PID, so that `sweep` can
remove those of processes that no longer run. Atomic files: written to a temporary sibling,
then renamed. Renames: `exchange` and `rename_noreplace` use `renameat2` where the C library
and the file system have it, and two plain renames (or a checked one) where not.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import secrets
import shutil
import signal
import string
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Literal

#: Exit status of a command stopped by SIGTERM (128 + 15) and by SIGINT (128 + 2).
EXIT_TERMINATED = 143
EXIT_INTERRUPTED = 130

#: Our temporaries: `.NAME.tmp-PID-TOKEN[.ext]` (being written, or after an exchange the
#: replaced run) and `.NAME.old-PID-TOKEN` (a previous run between the two renames).
TEMP_RE = re.compile(
    r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>[0-9]+)-(?P<token>[0-9a-z]{8})"
    r"(?:\.[0-9A-Za-z]{1,12})?$")
_TOKEN_CHARS = string.digits + string.ascii_lowercase


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that the same clean-up runs."""


def exit_status(exc: BaseException) -> int:
    """The exit status for an interrupted command: 143 after SIGTERM, 130 after SIGINT."""
    return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED


# ---------------------------------------------------------------- signals

@dataclass
class _Deferred:
    depth: int = 0  # nesting of deferred_signals sections
    pending: int | None = None  # a signal received inside one, raised when it ends


_deferred = _Deferred()


def _raise_for(signum: int) -> None:
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


def _on_signal(signum: int, frame: FrameType | None) -> None:
    if _deferred.depth:
        _deferred.pending = signum  # raised when the critical section ends
        return
    _raise_for(signum)


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """Within the block, SIGTERM raises `Terminated` and SIGINT KeyboardInterrupt (both
    deferred while a run is being put in place); the previous handlers come back after.

    For command-line entry points only (never installed at import). A no-op outside the
    main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = (signal.SIGTERM, signal.SIGINT)
    previous = {s: signal.getsignal(s) for s in sigs}
    for s in sigs:
        signal.signal(s, _on_signal)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """A section that `handle_signals`' handlers do not interrupt (they raise after it)."""
    _deferred.depth += 1
    try:
        yield
    finally:
        _deferred.depth -= 1
        if not _deferred.depth and _deferred.pending is not None:
            signum, _deferred.pending = _deferred.pending, None
            _raise_for(signum)


# ---------------------------------------------------------------- temporaries and sweeping

def temp_name(name: str, kind: str = "tmp", suffix: str = "") -> str:
    """`.NAME.KIND-PID-TOKEN[SUFFIX]`: a temporary of this process beside NAME."""
    token = "".join(secrets.choice(_TOKEN_CHARS) for _ in range(8))
    return f".{name}.{kind}-{os.getpid()}-{token}{suffix}"


def is_stale_temporary(name: str) -> bool:
    m = TEMP_RE.match(name)
    return m is not None and not pid_alive(int(m["pid"]))


def pid_alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie does not)."""
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
        return state not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


def sweep(folder: str | os.PathLike[str]) -> list[str]:
    """Remove the temporaries in `folder` whose owning process no longer runs.

    Only names of our own pattern (`TEMP_RE`) are touched. A `.NAME.old-*` whose NAME is
    missing is the previous complete run of an interrupted two-rename swap: it is put back
    as NAME. Returns the names handled. Never raises.
    """
    done: list[str] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return done
    for e in sorted(entries, key=lambda e: e.name):
        m = TEMP_RE.match(e.name)
        if m is None or pid_alive(int(m["pid"])):
            continue
        try:
            target = os.path.join(folder, m["name"])
            if m["kind"] == "old" and not os.path.lexists(target):
                os.rename(e.path, target)
            else:
                remove_temporary(e.path)
            done.append(e.name)
        except OSError:
            pass
    return done


def remove_temporary(path: str | os.PathLike[str]) -> None:
    """Remove a temporary of ours, also where a user's read-only folder was carried into it."""
    p = os.fspath(path)

    def retry(fn: object, q: str, _exc: object) -> None:  # make q and its folder ours to change
        for d in (os.path.dirname(q), q):
            if os.path.isdir(d) and not os.path.islink(d):
                with contextlib.suppress(OSError):
                    os.chmod(d, os.stat(d).st_mode | 0o700)
        if os.path.isdir(q) and not os.path.islink(q):
            shutil.rmtree(q)
        elif os.path.lexists(q):
            os.unlink(q)

    if os.path.isdir(p) and not os.path.islink(p):
        if sys.version_info >= (3, 12):
            shutil.rmtree(p, onexc=retry)
        else:
            shutil.rmtree(p, onerror=retry)
    elif os.path.lexists(p):
        os.unlink(p)


def remove_quietly(path: str | os.PathLike[str]) -> None:
    with contextlib.suppress(OSError):
        remove_temporary(path)


# ---------------------------------------------------------------- atomic files

@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[str]:
    """Yield a fresh temporary path beside `path` (created empty, mode 0666 minus the umask);
    on success it is renamed onto `path`, on any exception removed."""
    path = Path(path)
    tmp = path.parent / temp_name(path.name, "tmp", suffix)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    os.close(fd)
    try:
        yield os.fspath(tmp)
        os.replace(tmp, path)
    except BaseException:
        remove_quietly(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` through a temporary sibling and a rename."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write `text` (UTF-8, newlines as given) to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


# ---------------------------------------------------------------- renames

_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
_libc_renameat2: Callable[..., int] | Literal[False] | None = None


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """renameat2(src, dst, flags); False where the C library or file system lacks it."""
    global _libc_renameat2
    if _libc_renameat2 is None:
        try:
            fn = ctypes.CDLL(None, use_errno=True).renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                           ctypes.c_uint]
            fn.restype = ctypes.c_int
            _libc_renameat2 = fn
        except (AttributeError, OSError):
            _libc_renameat2 = False
    if _libc_renameat2 is False:
        return False
    if _libc_renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    e = ctypes.get_errno()
    if e in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(e, os.strerror(e), os.fspath(src), None, os.fspath(dst))


def exchange(new: Path, target: Path) -> None:
    """Swap `new` and the existing `target`: afterwards `target` is the new run and the
    previous one is at `new`'s name."""
    if _renameat2(new, target, _RENAME_EXCHANGE):
        return
    old = target.parent / temp_name(target.name, "old")
    os.rename(target, old)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old, target)
        raise
    os.rename(old, new)


def rename_noreplace(src: Path, dst: Path) -> None:
    if _renameat2(src, dst, _RENAME_NOREPLACE):
        return
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, "appeared while the run was written", str(dst))
    os.rename(src, dst)
