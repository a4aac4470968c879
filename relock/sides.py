"""A known side of the antenna's height per tag (and per antenna): ``locate(tag_side={...})``.

One antenna moving at one height cannot tell a tag from its mirror about that height; the
paper resolves it by knowing whether each tag lies above or below the antenna (its
experiments took that half-space as known). ``locate(tag_side=...)`` takes it three ways:

- ``"below"`` / ``"above"``: every tag, every antenna (``SolverConfig.tag_side``);
- ``{tag: "below" | "above"}``: that tag, for every antenna;
- ``{tag: {antenna: "below" | "above"}}``: that tag as seen by that antenna (a tag 1.0 m
  high is above an antenna at 0.63 m and below one at 1.07 m).

A (tag, antenna) pair the mapping does not name keeps the default: the tilt's half-space
rule. A named pair's per-antenna fit is what one side for all tags gives it: the initial
point on that side of the antenna's mean height [m], and the half-space rule with that side
instead of the tilt's (a fit that crosses the height is solved again from its mirror; one
that stays across is "wrong_half_space"); the side counts as given (no "z_side_assumed").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, TypeAlias

import numpy as np

from relock.config import LocateError
from relock.initial import Start

Side: TypeAlias = Literal["below", "above"]
#: ``locate(tag_side=...)``'s per-tag form: tag id -> side, or tag id -> {antenna id -> side}
TagSides: TypeAlias = Mapping[str, Side | Mapping[str, Side]]

_SIGN = {"below": -1.0, "above": 1.0}


def pair_sides(tag_side: Mapping[Any, Any], tags: np.ndarray, ants: np.ndarray
               ) -> np.ndarray:
    """(nT * nA,) side of each (tag, antenna) pair id ``tag * nA + antenna`` of the sorted
    ``tags`` (nT,) and ``ants`` (nA,) ids: +1 above, -1 below, 0 not given. Raises
    ``LocateError`` (a ValueError) naming the first tag id or antenna id the table does not
    have, or the first value that is not a side."""
    t_ix = {str(t): i for i, t in enumerate(np.asarray(tags).tolist())}
    a_ix = {str(a): i for i, a in enumerate(np.asarray(ants).tolist())}
    out = np.zeros(len(t_ix) * len(a_ix))
    allowed = "'below', 'above', or a mapping antenna id -> 'below' | 'above'"
    for tag, v in tag_side.items():
        if str(tag) not in t_ix:
            raise LocateError(f"tag_side: tag {tag!r} is not in the read table; allowed: "
                              "the table's tag ids")
        row = t_ix[str(tag)] * len(a_ix)
        if isinstance(v, str) and v in _SIGN:
            out[row:row + len(a_ix)] = _SIGN[v]
        elif isinstance(v, Mapping):
            for ant, s in v.items():
                if str(ant) not in a_ix:
                    raise LocateError(f"tag_side[{tag!r}]: antenna {ant!r} is not in the read "
                                      f"table; allowed: {', '.join(a_ix)}")
                if not (isinstance(s, str) and s in _SIGN):
                    raise LocateError(f"tag_side[{tag!r}][{ant!r}]={s!r}; allowed: 'below', "
                                      "'above'")
                out[row + a_ix[str(ant)]] = _SIGN[s]
        else:
            raise LocateError(f"tag_side[{tag!r}]={v!r}; allowed: {allowed}")
    return out


def problem_sides(pair_side: np.ndarray, prob_of_pair: np.ndarray, G: int) -> np.ndarray:
    """(G,) side of each per-antenna problem (+1 / -1 / 0 not given) from ``pair_side``
    (nT * nA,) and ``prob_of_pair`` (nT * nA,) (the problem of each pair, -1 none)."""
    out = np.zeros(G)
    has = prob_of_pair >= 0
    out[prob_of_pair[has]] = pair_side[has]
    return out


def known_side_start(st: Start, side: np.ndarray, halfspace: np.ndarray | None
                     ) -> tuple[Start, np.ndarray]:
    """The per-antenna solve's (start, half-space rule mask (G,)) where ``side`` (G,)
    (+1 / -1 / 0) gives a problem's side of its antenna height: the initial point mirrored
    about that height onto it, the half-space rule on with that side. Problems with side 0
    keep ``st`` and ``halfspace`` (None: the rule everywhere)."""
    known = side != 0
    h = st.height_m
    hs = np.ones(side.size, bool) if halfspace is None else np.asarray(halfspace, bool).copy()
    p0 = st.p0.copy()
    flip = known & (np.sign(p0[:, 2] - h) != side)
    p0[flip, 2] = 2.0 * h[flip] - p0[flip, 2]
    hs[known] = True
    return st._replace(p0=p0, side=np.where(known, side, st.side)), hs
