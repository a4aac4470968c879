"""One progress line on stderr for every long command: a bar, done/total, rate and an ETA.

`Bar` draws it: redrawn in place on a terminal (at most every 0.2 s), a line every
`every_s` seconds otherwise (logs stay short), and always at the end. The caller says how
far it is (`update(done)`) and, when it knows better than a constant rate, how long is left
(`eta_s`). The studies' engine (trials), `testbed run`/`simulate` (phases) and training
loops (timesteps) use it:

    bar = Bar("train", total=100_000, unit="steps")
    for ...:
        bar.update(n_steps_done)
    bar.close()
"""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO


def fmt_duration(s: float | None) -> str:
    """Seconds as "42s", "3m05s", "1h02m"; "?" when unknown."""
    if s is None or not math.isfinite(s) or s < 0:
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class Bar:
    """A progress line: `[label] |####....| done/total unit  rate/s  elapsed  ETA`.

    `enabled=False` draws nothing (the object still counts). The ETA is `eta_s` when the
    caller passes one, else the remaining work at the average rate so far.
    """

    def __init__(self, label: str, total: float, unit: str = "", *, enabled: bool = True,
                 stream: TextIO | None = None, every_s: float = 10.0, start: float = 0.0,
                 width: int = 24) -> None:
        self.label, self.total, self.unit = label, float(total), unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.every_s, self.width = every_s, width
        self.done = self.start = float(start)
        self.t0 = time.monotonic()
        self._last = -math.inf
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._open = False  # a line drawn in place and not yet ended

    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0

    def rate_eta_s(self) -> float | None:
        """Remaining work at the average rate since the start (None before any)."""
        ran, dt = self.done - self.start, self.elapsed_s()
        if ran <= 0 or dt <= 0:
            return None
        return max(self.total - self.done, 0.0) * dt / ran

    def update(self, done: float, *, eta_s: float | None = None, note: str = "",
               force: bool = False) -> None:
        """Now `done` of `total`; redraw if it is time (or `force`, or at the end)."""
        self.done = float(done)
        now = time.monotonic()
        gap = 0.2 if self._tty else self.every_s
        finished = self.done >= self.total
        if not self.enabled or not (force or finished or now - self._last >= gap):
            return
        self._last = now
        self.draw(eta_s if eta_s is not None else self.rate_eta_s(), note, final=finished)

    def draw(self, eta_s: float | None, note: str = "", *, final: bool = False) -> None:
        frac = min(max(self.done / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        fill = int(round(frac * self.width))
        bar = "#" * fill + "." * (self.width - fill)
        count = (f"{self.done:.0f}/{self.total:.0f}" + (f" {self.unit}" if self.unit else "")
                 if self.unit != "%" else f"{100 * frac:5.1f}%")
        el = self.elapsed_s()
        ran = self.done - self.start
        rate = f"  {ran / el:.3g} {self.unit or 'it'}/s" if self.unit not in ("", "%") \
            and el > 0 and ran > 0 else ""
        tail = f"  {fmt_duration(el)} elapsed" + ("" if final else f", ETA {fmt_duration(eta_s)}")
        text = f"[{self.label}] |{bar}| {count}{rate}{tail}" + (f"  {note}" if note else "")
        if self._tty:
            print("\r\033[K" + text, end="\n" if final else "", file=self.stream, flush=True)
            self._open = not final
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """End a line left open on a terminal (an interrupted or unfinished bar)."""
        if self.enabled and self._tty and self._open:
            print(file=self.stream, flush=True)
            self._open = False
