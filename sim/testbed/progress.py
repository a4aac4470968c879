"""The progress bar over a run's phases on stderr, and each phase's wall and CPU clock."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO

from sim.progress import fmt_duration


class Progress:
    """A small progress bar over the loop's phases on stderr; also the per-phase wall clock
    (`wall_s`) and this process's CPU time per phase (`cpu_s`) [s].

    A phase that reports how far it is (`update(fraction)`: motion, reader, write) shows
    that phase's ETA. On a terminal the line is redrawn in place; otherwise a line is
    printed when a phase ends and every `every_s` seconds within a long one.
    """

    def __init__(self, phases: tuple[str, ...], enabled: bool = True,
                 stream: TextIO | None = None, every_s: float = 15.0):
        self.phases = phases
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self.wall_s: dict[str, float] = {}
        self.cpu_s: dict[str, float] = {}
        self._t0 = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = -float("inf")
        self._phase_t0 = self._t0

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[Callable[[float], None]]:
        """Time phase `name`; yields `update(fraction_done)` for a finer bar inside it."""
        t0, c0 = time.perf_counter(), time.process_time()
        self._phase_t0 = t0
        self._draw(name, 0.0, force=True)
        try:
            yield lambda frac: self._draw(name, frac)
        finally:
            self.wall_s[name] = self.wall_s.get(name, 0.0) + time.perf_counter() - t0
            self.cpu_s[name] = self.cpu_s.get(name, 0.0) + time.process_time() - c0
            self._draw(name, 1.0, done=True)

    def _draw(self, name: str, frac: float, done: bool = False, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not (done or force or now - self._last >= (0.2 if self._tty else self.every_s)):
            return
        self._last = now
        frac = min(max(frac, 0.0), 1.0)
        k = self.phases.index(name) if name in self.phases else len(self.phases) - 1
        total = (k + frac) / max(len(self.phases), 1)
        width = 30
        fill = int(round(total * width))
        bar = "#" * fill + "." * (width - fill)
        el = now - self._t0
        text = f"[{bar}] {total * 100:5.1f}% {name:<9} {fmt_duration(el):>6} elapsed"
        in_phase = now - self._phase_t0
        if not done and 0.0 < frac < 1.0 and in_phase > 1.0:
            text += f", {name} {100 * frac:3.0f}% ETA {fmt_duration(in_phase * (1 - frac) / frac)}"
        if self._tty:
            end = "\n" if done and name == self.phases[-1] else ""
            print("\r\033[K" + text, end=end, file=self.stream, flush=True)
        elif done or not force:
            print(text, file=self.stream, flush=True)
