"""The progress bar over a run's phases on stderr, and each phase's wall and CPU clock."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO


class Progress:
    """A small progress bar over the loop's phases on stderr; also the per-phase wall clock
    (`wall_s`) and this process's CPU time per phase (`cpu_s`) [s]."""

    def __init__(self, phases: tuple[str, ...], enabled: bool = True,
                 stream: TextIO | None = None):
        self.phases = phases
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.wall_s: dict[str, float] = {}
        self.cpu_s: dict[str, float] = {}
        self._t0 = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[Callable[[float], None]]:
        """Time phase `name`; yields `update(fraction_done)` for a finer bar inside it."""
        t0, c0 = time.perf_counter(), time.process_time()
        self._draw(name, 0.0)
        try:
            yield lambda frac: self._draw(name, frac)
        finally:
            self.wall_s[name] = self.wall_s.get(name, 0.0) + time.perf_counter() - t0
            self.cpu_s[name] = self.cpu_s.get(name, 0.0) + time.process_time() - c0
            self._draw(name, 1.0, done=True)

    def _draw(self, name: str, frac: float, done: bool = False) -> None:
        if not self.enabled:
            return
        k = self.phases.index(name) if name in self.phases else len(self.phases) - 1
        total = (k + min(max(frac, 0.0), 1.0)) / max(len(self.phases), 1)
        width = 30
        fill = int(round(total * width))
        bar = "#" * fill + "." * (width - fill)
        el = time.perf_counter() - self._t0
        text = f"[{bar}] {total * 100:5.1f}% {name:<9} {el:7.1f}s"
        if self._tty:
            end = "\n" if done and name == self.phases[-1] else ""
            print("\r" + text, end=end, file=self.stream, flush=True)
        elif done:
            print(text, file=self.stream, flush=True)

