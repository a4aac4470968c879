"""Speed of the batched Phase ReLock solver vs a per-tag scipy loop and the grid baseline.

The solver runs on ``SolverConfig.backend`` "auto" (the compiled kernels when numba is
installed) and, for comparison, on "numpy"; with numba the compute limit is measured in the
same process: the LM's passes over the reads (distance, Jacobian and residual sums) and
nothing else, as many passes over each tag's reads as the batched LM took iterations on
that tag (``LMResult.iters``; the batch's largest count, ``n_iter``, is one slow tag's)
(``--no-limit``: skip).

450 tags x 200 reads on a curved (S) path, Gaussian phase noise 0.1 rad, one core. Prints
amortised ms per tag for: the batched solver (initial point, LM, half-space check,
refinement, covariance) and, separately, the whole ``locate`` (with unwrapping and table
assembly); per-tag ``scipy.optimize.least_squares`` loops on the same unwrapped data, from
the same initial points, analytic Jacobian: method "lm" (MINPACK, the headline baseline:
the faster of the two) and scipy's default "trf" (same tolerances); the grid baseline
(wrapped cost, on a subset of tags, box +-0.3 m around the truth: favourable to the grid).
Then the ratios and the largest position
difference between batched and scipy estimates. CPU (process) times decide the targets.

    .venv/bin/python benchmarks/relock_speed.py [--tags 450] [--reads 200] [--grid-tags 8]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"  # one core (set before numpy loads BLAS)

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from relock import LocateConfig, locate, synth  # noqa: E402
from relock.backend import use_numba  # noqa: E402
from relock.config import SolverConfig  # noqa: E402
from relock.extras.grid import grid_search  # noqa: E402
from relock.fit import solve_problems  # noqa: E402
from relock.initial import initial_frames  # noqa: E402
from relock.problems import ProblemSet, prepare  # noqa: E402
from relock.solver import lm_solve  # noqa: E402

CPU_S: dict[str, float] = {}


def _best_of(fn, repeat: int, name: str = "") -> tuple[float, float, object]:
    """(min, median) wall seconds over ``repeat`` runs, and the last result; the least CPU
    (process) time goes to CPU_S[name] (less sensitive to other processes on the machine)."""
    times, cpu = [], []
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU_S[name] = min(cpu)
    return min(times), float(np.median(times)), out


def _scipy_loop(probs: ProblemSet, p0: np.ndarray, method: str = "lm") -> np.ndarray:
    """One least_squares (analytic Jacobian; ``method`` "lm" = MINPACK, "trf" = scipy's
    default) per problem, same data, start and tolerances."""
    g = probs.pseg[probs.seg]
    out = np.empty((probs.G, 3))
    bounds = np.searchsorted(g, np.arange(probs.G + 1))
    for i in range(probs.G):  # the baseline: a Python loop over tags
        sl = slice(bounds[i], bounds[i + 1])
        pos, k, y = probs.pos[sl], probs.k[sl], probs.y[sl]
        seg = probs.seg[sl] - probs.seg[sl][0]
        S = int(seg[-1]) + 1
        d0 = np.linalg.norm(p0[i] - pos, axis=1)
        c0 = np.bincount(seg, y - k * d0, S) / np.bincount(seg, minlength=S)
        onehot = np.zeros((seg.size, S))
        onehot[np.arange(seg.size), seg] = 1.0

        def res(x, pos=pos, k=k, y=y, seg=seg):
            return k * np.linalg.norm(x[:3] - pos, axis=1) + x[3:][seg] - y

        def jac(x, pos=pos, k=k, onehot=onehot):
            diff = x[:3] - pos
            d = np.linalg.norm(diff, axis=1)
            return np.concatenate([diff * (k / d)[:, None], onehot], axis=1)

        r = least_squares(res, np.concatenate([p0[i], c0]), jac=jac, method=method,
                          xtol=1e-12, ftol=1e-12)
        out[i] = r.x[:3]
    return out


def _limit_kernel():
    """A numba loop of ``n_pass[g]`` passes over problem g's reads (its own LM iterations)
    forming what one LM evaluation needs (distance, Jacobian, residual and their sums),
    nothing else."""
    import math

    import numba

    @numba.njit(fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")
    def passes(n_pass, p, pos, k, y, start, cnt):  # pragma: no cover (compiled)
        tot = 0.0
        for g in range(p.shape[0]):
            for _ in range(n_pass[g]):
                px, py, pz = p[g, 0], p[g, 1], p[g, 2]
                a0 = a1 = a2 = a3 = a4 = a5 = b0 = b1 = b2 = j0 = j1 = j2 = su = uu = 0.0
                for i in range(start[g], start[g] + cnt[g]):
                    dx, dy, dz = px - pos[i, 0], py - pos[i, 1], pz - pos[i, 2]
                    d = math.sqrt(dx * dx + dy * dy + dz * dz)
                    t = k[i] / d
                    u = k[i] * d - y[i]
                    jx, jy, jz = t * dx, t * dy, t * dz
                    a0 += jx * jx
                    a1 += jx * jy
                    a2 += jx * jz
                    a3 += jy * jy
                    a4 += jy * jz
                    a5 += jz * jz
                    b0 += jx * u
                    b1 += jy * u
                    b2 += jz * u
                    j0 += jx
                    j1 += jy
                    j2 += jz
                    su += u
                    uu += u * u
                tot += a0 + a1 + a2 + a3 + a4 + a5 + b0 + b1 + b2 + j0 + j1 + j2 + su + uu
        return tot

    return passes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tags", type=int, default=450)
    ap.add_argument("--reads", type=int, default=200)
    ap.add_argument("--grid-tags", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--no-limit", action="store_true", help="skip the compute limit")
    a = ap.parse_args()

    rng = np.random.default_rng(a.seed)
    table, truth = synth.shelf_scene(a.tags, a.reads, rng)
    T = a.tags
    cfg = LocateConfig()
    prep = prepare(table, cfg)
    probs = prep.probs
    assert probs.G == T, "every tag should be solvable"

    compiled = use_numba(cfg.solver.backend)
    np_cfg = SolverConfig(backend="numpy")
    solve_problems(probs, cfg.solver)                # warm-up: loads (or compiles) kernels
    t_solve, t_solve_med, sol = _best_of(lambda: solve_problems(probs, cfg.solver),
                                         a.repeat, "solver")
    t_np, _, _ = _best_of(lambda: solve_problems(probs, np_cfg), a.repeat, "solver_numpy")
    t_loc, t_loc_med, est = _best_of(lambda: locate(table, fuse="none"), a.repeat,
                                     "locate")
    p_batch = sol.lm.p                               # problems in tag order (sorted ids)
    p0 = initial_frames(probs, cfg.solver).p0
    # like for like: plain batched LM vs plain scipy LM, same data, same initial points
    used = sol.probs
    t_lm, t_lm_med, lm = _best_of(lambda: lm_solve(used.pseg, used.seg, used.pos, used.k,
                                                   used.y, p0), a.repeat, "lm")
    _best_of(lambda: lm_solve(used.pseg, used.seg, used.pos, used.k, used.y, p0,
                              cfg=np_cfg), a.repeat, "lm_numpy")
    limit = None
    if compiled and not a.no_limit:
        g_of = used.pseg[used.seg]
        cnt = np.bincount(g_of, minlength=T)
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        kern = _limit_kernel()
        n_pass = (np.asarray(lm.iters, np.int64) if lm.iters is not None
                  else np.full(T, int(lm.n_iter), np.int64))
        args = (n_pass, np.ascontiguousarray(lm.p), used.pos, used.k, used.y, start, cnt)
        kern(*args)
        _best_of(lambda: kern(*args), a.repeat, "limit")
        limit = CPU_S["limit"] / T * 1e6               # us per tag
    t_scipy, _, p_scipy = _best_of(lambda: _scipy_loop(used, p0), 1, "scipy")
    t_trf, _, p_trf = _best_of(lambda: _scipy_loop(used, p0, "trf"), 1, "trf")

    # grid baseline on a few tags
    n_g = min(a.grid_tags, T)
    g = used.pseg[used.seg]
    bounds = np.searchsorted(g, np.arange(T + 1))
    t0 = time.perf_counter()
    p_grid = np.empty((n_g, 3))
    for i in range(n_g):
        sl = slice(bounds[i], bounds[i + 1])
        trk = used.seg[sl]
        p_grid[i], _ = grid_search(used.pos[sl], used.phase_w[sl], used.k[sl], trk,
                                   truth[i] - 0.3, truth[i] + 0.3, step_m=0.02,
                                   refine_step_m=0.002)
    t_grid = time.perf_counter() - t0

    ms = 1e3 / T
    e_b = np.linalg.norm(p_batch - truth, axis=1)
    e_s = np.linalg.norm(p_scipy - truth, axis=1)
    e_g = np.linalg.norm(p_grid - truth[:n_g], axis=1)
    diff_lm = np.linalg.norm(lm.p - p_scipy, axis=1)
    diff = np.linalg.norm(p_batch - p_scipy, axis=1)
    print(f"relock speed: {T} tags x {a.reads} reads, S path, sigma 0.1 rad, one core "
          f"(best of {a.repeat}; median in brackets)")
    print(f"  batched LM           {t_lm * ms:8.4f} ms/tag  [{t_lm_med * ms:.4f}]  "
          f"total {t_lm * 1e3:7.1f} ms   converged {int(lm.converged.sum())}/{T}")
    print(f"  batched solver       {t_solve * ms:8.4f} ms/tag  [{t_solve_med * ms:.4f}]  "
          f"total {t_solve * 1e3:7.1f} ms   (init + LM + half-space + refine + covariance)")
    print(f"  locate end-to-end    {t_loc * ms:8.4f} ms/tag  [{t_loc_med * ms:.4f}]  "
          f"total {t_loc * 1e3:7.1f} ms   (+ unwrap + table)")
    print(f"  scipy LM per tag     {t_scipy * ms:8.4f} ms/tag            "
          f"total {t_scipy * 1e3:7.1f} ms   (least_squares 'lm', analytic Jacobian)")
    print(f"  scipy TRF per tag    {t_trf * ms:8.4f} ms/tag            "
          f"total {t_trf * 1e3:7.1f} ms   (least_squares 'trf' = scipy's default method, "
          f"analytic Jacobian, same xtol = ftol = 1e-12 as the LM loop)")
    print(f"  grid ML ({n_g} tags)     {t_grid / n_g * 1e3:8.1f} ms/tag            "
          f"2 cm grid in a 0.6 m box around the truth + 2 mm refinement")
    print(f"  ratio scipy / batched LM     : {t_scipy / t_lm:7.1f}x   "
          f"scipy / batched solver: {t_scipy / t_solve:.1f}x   "
          f"scipy / locate: {t_scipy / t_loc:.1f}x")
    print(f"  ratio grid / batched solver  : {t_grid / n_g / (t_solve / T):7.0f}x")
    print(f"  max |batched solver - scipy LM| position: {diff.max() * 1e3:.2e} mm; "
          f"tags > 1 mm apart: {int((diff > 1e-3).sum())}/{T}")
    print(f"  plain batched LM vs scipy LM (same data, same start): median "
          f"{np.median(diff_lm) * 1e3:.1e} mm, {int((diff_lm > 1e-3).sum())}/{T} tags > 1 mm "
          f"apart (different local minima, e.g. the mirror; the solver's half-space check "
          f"removes them)")
    print(f"  3D error vs truth [cm]: solver mean {e_b.mean() * 100:.2f} / max "
          f"{e_b.max() * 100:.2f}; scipy mean {e_s.mean() * 100:.2f} / max "
          f"{e_s.max() * 100:.2f}; grid ({n_g} tags) mean {e_g.mean() * 100:.2f} vs solver "
          f"on them {e_b[:n_g].mean() * 100:.2f}")
    diff_trf = np.linalg.norm(p_batch - p_trf, axis=1)
    print(f"  max |batched solver - scipy TRF| position: {diff_trf.max() * 1e3:.2e} mm; "
          f"tags > 1 mm apart: {int((diff_trf > 1e-3).sum())}/{T}")
    c = {k: v * ms for k, v in CPU_S.items()}
    print(f"  CPU (process) time, ms/tag: batched LM {c['lm']:.4f}, solver {c['solver']:.4f}, "
          f"locate {c['locate']:.4f}, scipy LM {c['scipy']:.4f}, scipy TRF {c['trf']:.4f}")
    print(f"  CPU ratios: scipy LM / batched LM {c['scipy'] / c['lm']:.1f}x, scipy LM / solver "
          f"{c['scipy'] / c['solver']:.1f}x, scipy LM / locate {c['scipy'] / c['locate']:.1f}x")
    print(f"  CPU ratios: scipy TRF / batched LM {c['trf'] / c['lm']:.1f}x, scipy TRF / solver "
          f"{c['trf'] / c['solver']:.1f}x, scipy TRF / locate {c['trf'] / c['locate']:.1f}x")
    # targets on CPU time (one core; wall time on a shared machine includes waiting); the
    # headline baseline is the MINPACK 'lm' loop, the faster of the two scipy loops
    us = {k: v * 1e3 for k, v in c.items()}
    print(f"  backend: {'numba (relock.kernels)' if compiled else 'numpy'}; numpy backend in "
          f"this run: solver {us['solver_numpy']:.2f} us/tag "
          f"({us['solver_numpy'] / us['solver']:.1f}x slower), batched LM "
          f"{us['lm_numpy']:.2f} us/tag; CPU ratio scipy LM / numpy solver "
          f"{c['scipy'] / c['solver_numpy']:.1f}x")
    if limit is not None:
        it = args[0]
        print(f"  compute limit (measured here: each tag's own LM iterations, mean "
              f"{it.mean():.2f}, median {np.median(it):.0f}, max {it.max()} (n_iter), passes of "
              f"the LM's sums over its reads, nothing else): {limit:.2f} us/tag; batched LM "
              f"{us['lm'] / limit:.1f}x, "
              f"solver {us['solver'] / limit:.1f}x the limit; against issue 20's nominal "
              f"0.7 us/tag: solver {us['solver'] / 0.7:.1f}x (target: within 10x)")
    ok = (c["solver"] <= 0.05, c["scipy"] / c["solver"] >= 30, diff.max() <= 1e-3)
    print(f"  targets (CPU): solver <= 0.05 ms/tag {'met' if ok[0] else 'NOT met'}; >= 30x "
          f"scipy LM {'met' if ok[1] else 'NOT met'} ({c['scipy'] / c['solver']:.1f}x; vs "
          f"TRF {c['trf'] / c['solver']:.1f}x); within 1 mm of scipy LM "
          f"{'met' if ok[2] else 'NOT met'}  (load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores)")
    del est


if __name__ == "__main__":
    main()
