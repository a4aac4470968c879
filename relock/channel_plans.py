"""Channel plans: a reader's channel index -> carrier frequency [Hz].

A reader that reports only a channel index (LLRP's ``ChannelIndex``, sllurp's
``ChannelIndex``) reports a 1-based index into its own frequency table: the
``FrequencyHopTable`` (hopping regions) or ``FixedFrequencyTable`` of the
``FrequencyInformation`` in its LLRP capabilities (GET_READER_CAPABILITIES), in kHz.

- ``etsi``: ETSI EN 302 208 lower band, 4 channels: 1..4 -> 865.7, 866.3, 866.9, 867.5 MHz
  (600 kHz apart), the table of an ETSI reader using all four.
- ``fcc``: FCC part 15.247, 50 channels of 500 kHz: 1..50 -> 902.75 ... 927.25 MHz, in
  ascending order. An FCC reader's hop table is usually in its pseudo-random hop order
  (Impinj readers shuffle it at start-up), so index k is then *not* 902.75 + 0.5 (k - 1) MHz:
  write the reader's own table to a FILE.
- FILE: a CSV with the header ``index,frequency_hz`` and one row per channel (whole
  non-negative indices, each once; frequencies in Hz).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import relock.tabular as tabular
from relock.io import ReadTableError, check_frequency
from relock.tabular import Where

#: ETSI EN 302 208 (865–868 MHz) 4-channel plan, ChannelIndex 1..4 [Hz].
ETSI_CHANNELS_HZ: dict[int, float] = {1: 865.7e6, 2: 866.3e6, 3: 866.9e6, 4: 867.5e6}
#: FCC part 15.247 (902–928 MHz) 50-channel plan in ascending order, index 1..50 [Hz].
FCC_CHANNELS_HZ: dict[int, float] = {i: 902.75e6 + 0.5e6 * (i - 1) for i in range(1, 51)}
#: The named plans of ``--channel-plan``.
NAMED_PLANS: dict[str, dict[int, float]] = {"etsi": ETSI_CHANNELS_HZ, "fcc": FCC_CHANNELS_HZ}
#: Columns of a channel-plan file.
PLAN_COLUMNS = ("index", "frequency_hz")
#: Most channels a plan file may hold.
MAX_PLAN_CHANNELS = 10_000


class ChannelPlanError(ReadTableError):
    """A bad channel plan (name or file); one line naming the file, row and what is allowed."""


def channel_plan(spec: str) -> dict[int, float]:
    """``"etsi"``, ``"fcc"`` (any case) or the path of a plan CSV -> {index: frequency_hz}."""
    key = spec.strip().lower()
    if key in NAMED_PLANS:
        return dict(NAMED_PLANS[key])
    if not os.path.exists(spec):
        raise ChannelPlanError(f"--channel-plan {tabular.short(spec)}: neither a plan name nor a "
                               "file; allowed: etsi, fcc, or a CSV file 'index,frequency_hz'")
    return read_channel_plan(spec)


def read_channel_plan(path: str | os.PathLike[str]) -> dict[int, float]:
    """A plan CSV (header ``index,frequency_hz``) -> {index: frequency_hz}, checked."""
    p = Path(path)
    try:
        tbl = tabular.read_csv(p, what="channel plan")
    except ChannelPlanError:
        raise
    except ReadTableError as exc:
        raise ChannelPlanError(str(exc)) from None
    names = [h.strip().lower() for h in tbl.names]
    if names != list(PLAN_COLUMNS):
        raise ChannelPlanError(f"{p}: columns {', '.join(tabular.short(n) for n in tbl.names)}; "
                               "allowed: exactly 'index,frequency_hz' (one row per channel, "
                               "frequencies in Hz)")
    if tbl.n_rows == 0:
        raise ChannelPlanError(f"{p}: no channels (a header only); allowed: at least one row")
    if tbl.n_rows > MAX_PLAN_CHANNELS:
        raise ChannelPlanError(f"{p}: {tbl.n_rows} channels; allowed: at most "
                               f"{MAX_PLAN_CHANNELS}")
    where = Where(str(p), "line", 2)
    try:
        idx = tabular.float_column(tbl.columns[tbl.names[0]], "index", where)
        tabular.finite_or_raise(idx, "index", where)
        f = tabular.float_column(tbl.columns[tbl.names[1]], "frequency_hz", where)
        tabular.finite_or_raise(f, "frequency_hz", where)
    except ReadTableError as exc:
        raise ChannelPlanError(str(exc)) from None
    bad = ~(tabular.is_whole(idx) & (idx >= 0) & (idx <= 2**31))
    if bad.any():
        i = int(np.argmax(bad))
        raise ChannelPlanError(f"{where.at(i)}: index is {float(idx[i])!r}; allowed: a whole "
                               "number >= 0 (LLRP's ChannelIndex counts from 1)")
    try:
        check_frequency(f, where, "frequency_hz")
    except ReadTableError as exc:
        raise ChannelPlanError(str(exc)) from None
    order = np.argsort(idx, kind="stable")
    rep = np.flatnonzero(np.diff(idx[order]) == 0)
    if rep.size:
        i, j = sorted((int(order[rep[0]]), int(order[rep[0] + 1])))
        raise ChannelPlanError(f"{where.at(j)}: index {int(idx[j])} repeats line {i + 2}; "
                               "allowed: each index once")
    return {int(k): float(v) for k, v in zip(idx, f)}


def describe(plan: dict[int, float]) -> str:
    """A short text of a plan: its index range and frequency span."""
    lo, hi = min(plan), max(plan)
    f = sorted(plan.values())
    return (f"{len(plan)} channels, indices {lo}..{hi}, {f[0] / 1e6:.6g}–{f[-1] / 1e6:.6g} MHz")
