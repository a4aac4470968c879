"""One Levenberg-Marquardt iteration for a batch of problems, shared by every batching layout.

``relock.solver.lm_solve`` lays its problems out in one of the ways of ``relock.layouts``
(padded blocks with the offsets projected out or kept as unknowns, or the flat ragged reads).
A layout forms, at a trial point, the cost and the position's normal equations with the
offsets eliminated (Schur complement). Everything else happens here, once:

- ``judge``: accept or reject each trial, the convergence tests, the Marquardt damping
  (mu, nu) and the trust radius from the gain ratio (actual / predicted decrease);
- ``propose``: the damped step from the accepted point, in cylindrical coordinates about the
  problem's aperture axis (the valley of a nearly straight aperture is a circle about that
  axis, straight in these coordinates), clipped to the trust radius, its predicted decrease,
  and the z box bounds (an x-y step where a bound is active);
- ``iterate``: the loop, with converged problems leaving the working set.

``judge`` and ``propose`` take and return plain arrays with the problems along the first
axis: a compiled kernel (one loop over problems) can replace them behind the same
signatures, with this numpy version as its reference.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from relock.config import SolverConfig

_add = np.add.reduce   # ndarray.sum's reduction without its Python wrapper


class Verdict(NamedTuple):
    """``judge``'s decisions for g problems."""

    better: np.ndarray     # (g,) bool: the trial is accepted
    newly: np.ndarray      # (g,) bool: converged by this trial
    mu: np.ndarray         # (g,) Marquardt damping for the next step
    nu: np.ndarray         # (g,) its growth factor
    rad: np.ndarray        # (g,) trust radius for the next step [m]


class Step(NamedTuple):
    """``propose``'s step for g problems."""

    p_new: np.ndarray      # (g, 3) end point [m]
    dp: np.ndarray         # (g, 3) the step's linear displacement (before any bound) [m]
    pred: np.ndarray       # (g,) predicted cost decrease [rad^2]
    nrm: np.ndarray        # (g,) step length [m]


def judge(cost_t: np.ndarray, cost_a: np.ndarray, p_t: np.ndarray, p_a: np.ndarray,
          conv: np.ndarray, mu: np.ndarray, nu: np.ndarray, rad: np.ndarray,
          pred: np.ndarray, cfg: SolverConfig) -> Verdict:
    """Trial costs cost_t (g,) at p_t (g, 3) against the accepted cost_a (g,) at p_a (g, 3);
    ``conv`` (g,) problems already converged (never accepted again); mu, nu, rad (g,) the
    damping and trust radius of the step that led to the trial, ``pred`` (g,) its predicted
    decrease. A rejected trial (worse) converges when its step was below ``xtol_m``, the
    cost did not rise or the damping is huge; an accepted one when its step was below
    ``xtol_m`` or the relative decrease below ``ftol``."""
    live = ~conv
    better = live & (cost_t < cost_a)
    worse = live ^ better
    dpt = p_t - p_a
    step = np.sqrt(_add(dpt * dpt, axis=1))
    dcost = cost_a - cost_t
    rel = dcost / np.maximum(cost_a, 1e-300)
    small = step < cfg.xtol_m
    fin_old = np.isfinite(cost_a)
    newly = (better & fin_old & (small | (rel < cfg.ftol))) | \
        (worse & (small | (rel >= -1e-12) | (mu > 1e10)))
    mu = np.where(better, np.maximum(mu / 3.0, 1e-12), np.where(worse, mu * nu, mu))
    nu = np.where(better, 2.0, np.where(worse, nu * 2.0, nu))
    rho = np.where(pred > 0, dcost / pred, -1.0)
    rho = np.where(fin_old & live, rho, 0.5)                 # first look: keep the radius
    rad = np.where(rho < 0.25, 0.5 * np.maximum(step, 1e-9),
                   np.where(rho > 0.75, np.minimum(cfg.max_step_m, np.maximum(rad, 2.0 * step)),
                            rad))
    return Verdict(better=better, newly=newly, mu=mu, nu=nu, rad=rad)


def propose(A: np.ndarray, gr: np.ndarray, p_a: np.ndarray, centre: np.ndarray,
            axes: np.ndarray, mu: np.ndarray, rad: np.ndarray, z_bounds: np.ndarray | None,
            cylindrical: bool = True, axes_t: np.ndarray | None = None) -> Step:
    """The damped step of g problems from p_a (g, 3) [m]: A (g, 3, 3) the reduced J^T J,
    gr (g, 3) the reduced gradient (offsets eliminated); centre (g, 3) and axes (g, 3, 3)
    (rows u, v, w) the aperture frames (``aperture_frames``), ``axes_t`` their transposes
    if kept; mu (g,) Marquardt damping on the diagonal of the (cylindrical) 3x3 system, so
    the weak directions are not slowed down by the offsets' share of A; rad (g,) trust
    radius [m]; z_bounds (g, 2) [m] or None."""
    n = p_a.shape[0]
    UVWt = axes.transpose(0, 2, 1) if axes_t is None else axes_t
    pr3 = np.matmul(axes, (p_a - centre)[:, :, None])[:, :, 0]   # (x along, s_v, s_w)
    sv, sw = pr3[:, 1], pr3[:, 2]
    rr = np.maximum(np.hypot(sv, sw), 1e-3)
    cph, sph = sv / rr, sw / rr
    if cylindrical:
        R = np.zeros((n, 3, 3))                                  # (x, r, phi) -> linear step
        R[:, 0, 0] = 1.0
        R[:, 1, 1] = cph
        R[:, 2, 1] = sph
        R[:, 1, 2] = -rr * sph
        R[:, 2, 2] = rr * cph
        Cm = np.matmul(UVWt, R)                                  # columns: d p / d (x, r, phi)
    else:
        Cm = np.broadcast_to(np.eye(3), (n, 3, 3))
    CmT = Cm.transpose(0, 2, 1)
    q = np.matmul(CmT, np.matmul(A, Cm))                         # (g, 3, 3)
    gq = np.matmul(CmT, gr[:, :, None])                          # (g, 3, 1)
    qd = q.copy()
    qd.reshape(n, 9)[:, ::4] *= (1.0 + mu)[:, None]              # the diagonal
    dq = solve3(qd, -gq)                                         # (g, 3, 1)
    dp = np.matmul(Cm, dq)[:, :, 0]                              # linear displacement
    nrm = np.sqrt(_add(dp * dp, axis=1))
    scale = np.minimum(1.0, rad / np.maximum(nrm, 1e-300))       # trust radius
    dq *= scale[:, None, None]
    dp *= scale[:, None]
    # predicted decrease of the linearised (undamped, reduced) model
    pred = -(2.0 * gq + np.matmul(q, dq))
    pred = _add(pred * dq, axis=(1, 2))
    if cylindrical:
        r1 = np.maximum(rr + dq[:, 1, 0], 1e-3)
        ph1 = np.arctan2(sph, cph) + dq[:, 2, 0]
        loc = np.empty((n, 3, 1))
        loc[:, 0, 0] = pr3[:, 0] + dq[:, 0, 0]
        loc[:, 1, 0] = r1 * np.cos(ph1)
        loc[:, 2, 0] = r1 * np.sin(ph1)
        p_new = centre + np.matmul(UVWt, loc)[:, :, 0]
    else:
        p_new = p_a + dp
    if z_bounds is not None:
        p_new, pred, nrm = bounded_step(p_a, p_new, pred, nrm, A, gr, mu, rad, z_bounds,
                                        own=True)
    return Step(p_new=p_new, dp=dp, pred=pred, nrm=nrm)


def bounded_step(pa: np.ndarray, p_new: np.ndarray, pred: np.ndarray, nrm: np.ndarray,
                 A: np.ndarray, gr: np.ndarray, mu: np.ndarray, rad: np.ndarray,
                 ZB: np.ndarray, own: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """z box bounds ZB (g, 2): where the accepted point is at a bound and the step pushes
    out, or z is fixed (lo = hi: then the 3D step may not even exist, e.g. on a straight
    pass), a damped Cartesian x-y step; then z is clipped. pa, p_new (g, 3) [m]; A (g, 3, 3)
    reduced J^T J; gr (g, 3) gradient. Returns the step's end point, its predicted decrease
    and its length [m]. ``own``: p_new is the caller's scratch array (clipped in place)."""
    lo, hi = ZB[:, 0], ZB[:, 1]
    za, zn = pa[:, 2], p_new[:, 2]
    act = ((za <= lo) & (zn < lo)) | ((za >= hi) & (zn > hi)) | (lo == hi)
    moved = bool(act.any())
    if moved:
        damp = 1.0 + mu
        a2, b2, e2 = A[:, 0, 0] * damp, A[:, 0, 1], A[:, 1, 1] * damp
        det2 = a2 * e2 - b2 * b2
        ok2 = act & (np.abs(det2) > 1e-300)
        inv2 = np.where(ok2, 1.0 / np.where(ok2, det2, 1.0), 0.0)
        dx = -(e2 * gr[:, 0] - b2 * gr[:, 1]) * inv2
        dy = -(a2 * gr[:, 1] - b2 * gr[:, 0]) * inv2
        sc2 = np.minimum(1.0, rad / np.maximum(np.hypot(dx, dy), 1e-300))
        dx, dy = dx * sc2, dy * sc2
        p_new = np.where(act[:, None], pa + np.stack([dx, dy, 0.0 * dx], axis=1), p_new)
        pred = np.where(act, -(2.0 * (gr[:, 0] * dx + gr[:, 1] * dy) + A[:, 0, 0] * dx * dx
                               + 2.0 * A[:, 0, 1] * dx * dy + A[:, 1, 1] * dy * dy), pred)
        nrm = np.where(act, np.hypot(dx, dy), nrm)
    if not (own or moved):
        p_new = p_new.copy()
    z = p_new[:, 2]
    np.minimum(np.maximum(z, lo, out=z), hi, out=z)                  # np.clip's values
    dp = p_new - pa
    return p_new, pred, np.minimum(nrm, np.sqrt(_add(dp * dp, axis=1)))


def solve3(Q: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched 3x3 solve by the adjugate, Q (g, 3, 3) symmetric, rhs (g, 3, 1) -> (g, 3, 1);
    zero where singular (|det| <= 1e-14 |q00 q11 q22|)."""
    Q9 = Q.reshape(-1, 9)
    f = Q9[:, _ADJ_IDX]                                        # (g, 4, 9)
    adj = (f[:, 0] * f[:, 1] - f[:, 2] * f[:, 3]).reshape(-1, 3, 3)
    det = _add(Q[:, 0, :] * adj[:, :, 0], axis=1)
    scale = np.abs(Q9[:, 0] * Q9[:, 4] * Q9[:, 8])
    ok = np.abs(det) > 1e-14 * np.maximum(scale, 1e-300)
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    return np.matmul(adj, rhs) * inv_det[:, None, None]


def _adj_index() -> np.ndarray:
    """Flat indices (4, 9): adj_ij = Q[a] Q[b] - Q[c] Q[d] (cofactor of (j, i))."""
    idx = np.empty((4, 9), np.intp)
    for i in range(3):
        for j in range(3):
            r1, r2 = (j + 1) % 3, (j + 2) % 3                 # rows/cols of the minor of (j, i)
            c1, c2 = (i + 1) % 3, (i + 2) % 3
            idx[:, 3 * i + j] = (3 * r1 + c1, 3 * r2 + c2, 3 * r1 + c2, 3 * r2 + c1)
    return idx


_ADJ_IDX = _adj_index()


class Layout(Protocol):
    """What ``iterate`` needs from a batching layout (``relock.layouts``), for the g
    problems of its working set; the trial offsets live in the layout."""

    #: compact the working set once more than half of it converged and it has more problems
    min_compact: int
    centre: np.ndarray                  # (g, 3) aperture centres [m]
    axes: np.ndarray                    # (g, 3, 3) aperture axes (rows u, v, w)
    axes_t: np.ndarray | None           # their transposes, if the layout keeps them
    z_bounds: np.ndarray | None         # (g, 2) [m]

    def evaluate(self, p_t: np.ndarray) -> np.ndarray:
        """Cost (g,) [rad^2] at trial positions p_t (g, 3) and the trial offsets."""
        ...

    def accepted_cost(self) -> np.ndarray:
        """A copy of the accepted cost (g,) [rad^2]."""
        ...

    def position(self) -> np.ndarray:
        """The accepted position (g, 3) [m]."""
        ...

    def accept(self, better: np.ndarray) -> None:
        """Make the last trial the accepted state where ``better`` (g,)."""
        ...

    def normal_equations(self) -> tuple[np.ndarray, np.ndarray]:
        """(A (g, 3, 3), gr (g, 3)): the position's normal equations at the accepted state,
        offsets eliminated."""
        ...

    def follow(self, dp: np.ndarray, conv: np.ndarray) -> None:
        """Trial offsets for a position step dp (g, 3) [m] (accepted ones where conv)."""
        ...

    def finish(self, rows: np.ndarray, conv: np.ndarray, A: np.ndarray) -> None:
        """Write the results of ``rows`` (g,) bool to the solver's outputs."""
        ...

    def take(self, keep: np.ndarray) -> None:
        """Keep only the problems ``keep`` (g,) bool in the working set."""
        ...


def iterate(lay: Layout, p_start: np.ndarray, cfg: SolverConfig) -> int:
    """LM from p_start (g, 3) [m] on a layout until every problem converged or
    ``cfg.max_iter`` iterations; the layout writes the results. Returns the iterations."""
    with np.errstate(invalid="ignore", divide="ignore"):     # NaN/inf problems stay NaN
        return _iterate(lay, p_start, cfg)


def _iterate(lay: Layout, p_start: np.ndarray, cfg: SolverConfig) -> int:
    n = p_start.shape[0]
    pt = np.array(p_start, dtype=np.float64)
    mu = np.full(n, cfg.mu0)
    nu = np.full(n, 2.0)
    rad = np.full(n, cfg.max_step_m)
    pred = np.zeros(n)
    conv = np.zeros(n, bool)
    it = 0
    n0 = n
    while it < cfg.max_iter:
        it += 1
        cost_t = lay.evaluate(pt)
        v = judge(cost_t, lay.accepted_cost(), pt, lay.position(), conv, mu, nu, rad, pred,
                  cfg)
        mu, nu, rad = v.mu, v.nu, v.rad
        lay.accept(v.better)
        A, gr = lay.normal_equations()
        p_a = lay.position()
        st = propose(A, gr, p_a, lay.centre, lay.axes, mu, rad, lay.z_bounds, cfg.cylindrical,
                     lay.axes_t)
        pred = st.pred
        # a just-accepted point whose next step is negligible is converged
        conv |= v.newly | (v.better & np.isfinite(cost_t) & (st.nrm < cfg.xtol_m))
        # the offsets follow the position step (as a linear step, unless a bound moved it)
        lay.follow(st.dp if lay.z_bounds is None else st.p_new - p_a, conv)
        pt = np.where(conv[:, None], p_a, st.p_new)
        stop = bool(conv.all()) or it >= cfg.max_iter
        if stop or (conv.sum() * 2 > n0 and n0 > lay.min_compact):
            lay.finish(np.ones(conv.size, bool) if stop else conv, conv, A)
            if stop:
                break
            keep = ~conv
            lay.take(keep)
            pt, mu, nu, rad, pred = pt[keep], mu[keep], nu[keep], rad[keep], pred[keep]
            n0 = int(keep.sum())
            conv = np.zeros(n0, bool)
    return it
