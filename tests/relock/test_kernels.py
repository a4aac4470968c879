"""The compiled kernels (numba) give what the numpy reference gives, through public entry
points; relock runs without numba."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import TAGS

from relock import RELIABLE_STATUSES, LocateConfig, locate, synth
from relock.backend import numba_available, use_numba
from relock.config import BatchConfig, SolverConfig
from relock.demo import make_scene
from relock.fit import solve_problems
from relock.initial import initial_frames
from relock.problems import prepare
from relock.solver import lm_solve

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba is not installed")
ROOT = Path(__file__).resolve().parents[2]


def _cfg(backend: str, **solver) -> LocateConfig:
    return LocateConfig(solver=SolverConfig(backend=backend, **solver))


def _same_estimates(a, b, pos_m: float, rel: float) -> None:
    """Two estimate tables: same rows and statuses, positions within pos_m [m], CIs and
    offsets within rel (relative)."""
    assert list(a.tag) == list(b.tag) and list(a.antenna) == list(b.antenna)
    assert list(a.status) == list(b.status)
    np.testing.assert_array_equal(a.n_reads, b.n_reads)
    np.testing.assert_array_equal(a.reliable, b.reliable)
    for f in ("x", "y", "z"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=pos_m)
    for f in ("ci_x", "ci_y", "ci_z", "rms_residual"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=rel, atol=1e-12)


@needs_numba
@pytest.mark.parametrize("fuse, ci_method", [("none", "paper"), ("joint", "calibrated"),
                                             ("kmeans", "paper")])
def test_locate_numba_equals_numpy(fuse, ci_method):
    """Four antennas, hopping channels, outliers trimmed by the refinement: every estimate
    (per antenna: variable projection; joint: offsets as unknowns, a floor bound) agrees to
    1e-9 m and 1e-7 relative (summation order only)."""
    scene = make_scene(seed=4, n_tags=10, hop=True)
    out = {be: locate(scene.table, fuse=fuse, ci_method=ci_method,
                      config=dataclasses.replace(_cfg(be), floor_z_m=0.0))
           for be in ("numpy", "numba")}
    _same_estimates(out["numba"], out["numpy"], pos_m=1e-9, rel=1e-7)
    assert np.isin(out["numba"].status, list(RELIABLE_STATUSES)).mean() > 0.8


@needs_numba
@pytest.mark.parametrize("batch", [BatchConfig(projection_max_segments=4), BatchConfig(),
                                   BatchConfig(projection_max_segments=0, layout="ragged")])
def test_lm_solve_numba_equals_every_numpy_layout(s_aperture, batch):
    """The LM alone from the same starts, with z bounds: the compiled loop against the
    padded projection, the padded general and the ragged layouts."""
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(5), sigma_rad=0.1)
    probs = prepare(tb, LocateConfig()).probs
    st = initial_frames(probs, SolverConfig())
    zb = np.column_stack([np.full(probs.G, 1.3), np.full(probs.G, np.inf)])   # one binds
    res = {}
    for be in ("numpy", "numba"):
        cfg = SolverConfig(backend=be, batch=batch)
        res[be] = lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, st.p0 + 0.1,
                           cfg=cfg, frames=st.frames, z_bounds=zb)
    a, b = res["numba"], res["numpy"]
    assert a.n_iter == b.n_iter and a.converged.all() and b.converged.all()
    np.testing.assert_allclose(a.p, b.p, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=1e-8)
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-8)
    assert (a.p[:, 2] >= 1.3).all() and np.isclose(a.p[:, 2], 1.3).any()
    if b.jtj is not None:
        np.testing.assert_allclose(a.jtj, b.jtj, rtol=1e-8, atol=1e-6)


@needs_numba
def test_lm_solve_numba_equals_numpy_with_z_fixed(s_aperture):
    """Zero-width z bounds (z known, e.g. ``tag_z_m``): the compiled loop takes the x-y step
    as ``relock.lm.bounded_step`` does, from the same starts."""
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(6), sigma_rad=0.1)
    probs = prepare(tb, LocateConfig()).probs
    st = initial_frames(probs, SolverConfig())
    zb = np.full((probs.G, 2), 1.2)
    res = {be: lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, st.p0 + 0.05,
                        cfg=SolverConfig(backend=be), frames=st.frames, z_bounds=zb)
           for be in ("numpy", "numba")}
    a, b = res["numba"], res["numpy"]
    assert a.n_iter == b.n_iter and np.array_equal(a.converged, b.converged)
    np.testing.assert_allclose(a.p, b.p, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-8)
    assert (a.p[:, 2] == 1.2).all()


@needs_numba
def test_numba_recovers_noise_free_tags_exactly(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.0)
    est = locate(tb, fuse="none", config=_cfg("numba"))
    xyz = np.column_stack([est.x, est.y, est.z])[np.argsort(est.tag)]
    np.testing.assert_allclose(xyz, TAGS, atol=1e-6)


@needs_numba
def test_solver_numba_equals_numpy_on_many_tags():
    """The benchmark's shelf (S path, 40 tags x 200 reads): solutions and covariances."""
    table, truth = synth.shelf_scene(40, 200, np.random.default_rng(2))
    probs = prepare(table, LocateConfig()).probs
    a = solve_problems(probs, SolverConfig(backend="numba"))
    b = solve_problems(probs, SolverConfig(backend="numpy"))
    np.testing.assert_allclose(a.lm.p, b.lm.p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.cov.cov_p, b.cov.cov_p, rtol=1e-7, atol=1e-15)
    np.testing.assert_array_equal(a.n_reads, b.n_reads)
    np.testing.assert_array_equal(a.behind, b.behind)
    assert np.linalg.norm(a.lm.p - truth, axis=1).max() < 0.3


def test_backend_choice_is_validated():
    assert not use_numba("numpy")
    assert use_numba("auto") == numba_available()
    with pytest.raises(ValueError, match="backend"):
        SolverConfig(backend="fortran")  # type: ignore[arg-type]


BLOCK = """
import importlib.abc, sys
class _NoNumba(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ImportError("numba blocked for this test")
        return None
sys.meta_path.insert(0, _NoNumba())
"""


def test_relock_runs_without_numba():
    """numba made unimportable: "auto" falls back to numpy, "numba" says what is missing,
    and the estimator localises."""
    code = BLOCK + """
import numpy as np
from relock import LocateConfig, locate
from relock.backend import numba_available, use_numba
from relock.config import SolverConfig
from relock.demo import make_scene
assert not use_numba("auto")
try:
    use_numba("numba")
except ImportError as e:
    print("refused:", e)
scene = make_scene(seed=1, n_tags=4)
est = locate(scene.table, fuse="joint", ci_method="calibrated")
assert "numba" not in sys.modules
print("fused finite:", int(np.isfinite(est.x[est.antenna == "fused"]).all()))
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "refused: backend='numba' needs numba installed" in r.stdout
    assert "fused finite: 1" in r.stdout


@needs_numba
def test_track_tau_and_chain_sums_numba_equal_numpy():
    """AR(1) residual tracks from white to nearly a random walk (the long sequences go past
    the direct lag sums to the FFT), lengths 1 to 3000: the same tau and the same
    exponential-kernel sums."""
    from relock.autocorrelation import chain_sums, track_tau

    rng = np.random.default_rng(7)
    n_k = np.array([1, 2, 3, 5, 40, 200, 201, 1000, 3000, 64, 500, 900])
    phi = np.array([0.0, 0.5, 0.9, 0.0, 0.3, 0.95, 0.99, 0.999, 0.7, 0.0, 0.995, 0.2])
    parts = []
    for n, f in zip(n_k, phi):
        e = rng.standard_normal(n)
        x = np.empty(n)
        x[0] = e[0]
        for i in range(1, n):
            x[i] = f * x[i - 1] + e[i]
        parts.append(x)
    r = np.concatenate(parts)
    start = np.concatenate([[0], np.cumsum(n_k)[:-1]])
    p_k = np.full(n_k.size, 4.0)
    a = track_tau(r, start, n_k, p_k, backend="numba")
    b = track_tau(r, start, n_k, p_k, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-9)
    assert a[0] == 1.0 and a[7] > a[5] > a[9] >= 1.0     # white to strongly correlated
    X = rng.standard_normal((r.size, 6))
    rho_in = np.where(np.isin(np.arange(r.size), start), 0.0, rng.uniform(0.5, 1.0, r.size))
    np.testing.assert_allclose(chain_sums(X, rho_in, start, n_k, backend="numba"),
                               chain_sums(X, rho_in, start, n_k, backend="numpy"),
                               rtol=1e-10, atol=1e-9)


@needs_numba
def test_incremental_tracker_numba_equals_numpy():
    """The tracker fed in chunks (cold solves, warm updates, calibrated CI, heading sectors,
    the floor bound): the same estimates, CIs, verdicts and bookkeeping either way."""
    from relock import TrackerConfig
    from relock.tracker import IncrementalLocator

    scene = make_scene(seed=3, n_tags=8, hop=True)
    tb = scene.table
    out = {}
    for be in ("numpy", "numba"):
        tr = IncrementalLocator(scene.tag_ids, sorted(set(tb.antenna)),
                                TrackerConfig(backend=be, min_aperture_m=0.1))
        for a, b in ((0.0, 4.0), (4.0, 7.0), (7.0, 9.0), (9.0, 13.0)):
            m = (tb.t_s >= a) & (tb.t_s < b)
            tr.add_reads(tb.tag[m], tb.antenna[m], tb.t_s[m], tb.phase_rad[m], tb.freq_hz[m],
                         tb.antenna_pos_m[m], tb.boresight[m])
            tr.update()
        out[be] = tr
    a, b = out["numba"], out["numpy"]
    assert a.solves == b.solves and list(a.status) == list(b.status)
    np.testing.assert_array_equal(a.reliable, b.reliable)
    np.testing.assert_array_equal(a.n_reads, b.n_reads)
    np.testing.assert_allclose(a.pos_m, b.pos_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.ci_m, b.ci_m, rtol=1e-7)
    np.testing.assert_allclose(a.mean_pos_m, b.mean_pos_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.guess_pos_m(), b.guess_pos_m(), rtol=0, atol=1e-9)
    assert a.reliable.sum() >= 2


def test_environment_variable_decides_auto(monkeypatch):
    monkeypatch.setenv("RELOCK_BACKEND", "numpy")
    assert not use_numba("auto") and use_numba("numba") == numba_available()
    monkeypatch.setenv("RELOCK_BACKEND", "fortran")
    with pytest.raises(ValueError, match="RELOCK_BACKEND"):
        use_numba("auto")


@needs_numba
def test_refinement_trims_the_same_outliers(s_aperture):
    """Reads pushed 1-2 rad off (6 %) and a few pi / 2 pi branch jumps: the compiled
    re-unwrap and robust trim (short cut or median) keep exactly the reads numpy keeps."""
    pos, bore = s_aperture
    rng = np.random.default_rng(9)
    tb = synth.simulate_reads(TAGS, pos, bore, rng=rng, sigma_rad=0.05)
    bad = rng.random(tb.t_s.size) < 0.06
    ph = tb.phase_rad + np.where(bad, rng.uniform(1.0, 2.0, tb.t_s.size), 0.0)
    tb = dataclasses.replace(tb, phase_rad=np.mod(ph, 2 * np.pi))
    out = {be: locate(tb, fuse="none", config=_cfg(be)) for be in ("numpy", "numba")}
    _same_estimates(out["numba"], out["numpy"], pos_m=1e-9, rel=1e-7)
    assert (out["numba"].n_reads < np.bincount(np.unique(tb.tag, return_inverse=True)[1])).all()


@needs_numba
@pytest.mark.parametrize("scene", ["one_height", "four_heights"])
def test_basin_check_numba_equals_numpy(scene):
    """The basin check's profile compiled (no copies of the reads) against the numpy
    reference (stacked copies in one lm_solve): the same widened CIs and better-fitting
    points on every row with a finite CI (both profile the same solve)."""
    from relock.basin import basin_check
    from relock.reliability import ci_and_cov

    rng = np.random.default_rng(8)
    if scene == "one_height":
        base, hd = synth.s_path(200, 3.0, 0.05, 1.0)          # a nearly straight pass
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]),
                                synth.tilted_boresight(20.0))
        tags = np.column_stack([rng.uniform(0.5, 2.5, 12), rng.uniform(0.8, 1.6, 12),
                                rng.uniform(0.3, 1.8, 12)])
        tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.1)
    else:
        tb = make_scene(seed=5, n_tags=12, hop=True).table
    out = {}
    for be in ("numpy", "numba"):
        cfg = dataclasses.replace(_cfg(be), floor_z_m=0.0)
        pr = prepare(tb, cfg)
        sol = solve_problems(pr.probs, SolverConfig(backend="numpy"))
        ci, cov = ci_and_cov(sol, cfg, "calibrated")
        cand = np.all(np.isfinite(ci), axis=1)
        out[be] = basin_check(sol, cov, ci, cfg, np.ones(pr.probs.G, bool), None, cand)
        assert cand.sum() >= 6
        ci0 = ci
    a, b = out["numba"], out["numpy"]
    np.testing.assert_allclose(a.ci, b.ci, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(np.isnan(a.better), np.isnan(b.better))
    np.testing.assert_allclose(a.better, b.better, rtol=0, atol=1e-6)
    assert np.any(a.ci > ci0 + 1e-6)                       # a CI the profile widened


@needs_numba
def test_in_front_numba_equals_numpy():
    """Reads from two opposite sides (boresights along and against the main one) and a
    side holding fewer than a quarter of the reads, estimates on both sides of the antennas:
    the compiled in-front test equals the numpy one, problem by problem."""
    from relock.problems import in_front

    rng = np.random.default_rng(11)
    tb = make_scene(seed=2, n_tags=30, hop=False).table
    probs = prepare(tb, LocateConfig()).probs
    g = probs.pseg[probs.seg]
    flip = (g % 3 == 0) & (rng.uniform(size=g.size) < 0.5) | (g % 3 == 1) & \
        (rng.uniform(size=g.size) < 0.15)
    bore = np.where(flip[:, None], -probs.bore, probs.bore)
    pr = dataclasses.replace(probs, bore=bore)
    mean = np.stack([np.bincount(g, probs.pos[:, j], probs.G) / np.bincount(g) for j in range(3)],
                    axis=1)
    for p in (mean + rng.normal(0, 1.0, (probs.G, 3)), mean + 2.0 * bore[np.searchsorted(g,
              np.arange(probs.G))], mean - 2.0 * bore[np.searchsorted(g, np.arange(probs.G))]):
        a = in_front(pr, p, backend="numba")
        b = in_front(pr, p, backend="numpy")
        np.testing.assert_array_equal(a, b)
    assert a.any() and (~b).any()


@needs_numba
def test_aperture_frames_numba_equals_numpy():
    """The aperture frames (centre, principal axes) from the compiled moments equal the
    numpy ones to 1e-9; reads not grouped by problem are refused by both."""
    from relock.initial import aperture_frames

    probs = prepare(make_scene(seed=3, n_tags=20, hop=True).table, LocateConfig()).probs
    a = aperture_frames(probs.pseg, probs.seg, probs.pos, probs.G, backend="numba")
    b = aperture_frames(probs.pseg, probs.seg, probs.pos, probs.G, backend="numpy")
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    for be in ("numba", "numpy"):
        with pytest.raises(ValueError, match="grouped by problem"):
            aperture_frames(probs.pseg[::-1].copy(), probs.seg, probs.pos, probs.G, backend=be)


COLD_OR_CACHED = """
import sys
import numpy as np
from relock import LocateConfig, locate, synth
from relock.config import SolverConfig
from relock.demo import make_scene
from relock.initial import initial_frames
from relock.problems import prepare
from relock.solver import lm_solve

rng = np.random.default_rng(7)
out = {}
for path in ("straight", "s"):
    base, hd = (synth.straight_path(120, 2.0) if path == "straight"
                else synth.s_path(120, 2.0, 0.3, 1.0))
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(30.0))
    tags = np.column_stack([rng.uniform(0, 2, 40), rng.uniform(0.5, 2.0, 40),
                            rng.uniform(0.3, 2.0, 40)])
    tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.2)
    probs = prepare(tb, LocateConfig()).probs
    st = initial_frames(probs, SolverConfig())
    p0 = st.p0 + rng.normal(0.0, 0.5, st.p0.shape)        # far-off starts
    r = lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, p0,
                 cfg=SolverConfig(backend="numba"), frames=st.frames)
    out[path + "_p"], out[path + "_conv"] = r.p, r.converged
est = locate(make_scene(seed=5, n_tags=8, hop=True).table, fuse="joint",
             ci_method="calibrated", config=LocateConfig(solver=SolverConfig(backend="numba")))
for f in ("x", "y", "z", "ci_x", "ci_y", "ci_z", "reliable"):
    out["locate_" + f] = np.asarray(getattr(est, f))
np.savez(sys.argv[1], **out)
"""


@needs_numba
@pytest.mark.slow
def test_a_cold_compile_gives_what_the_cache_gives(tmp_path):
    """Same machine, same inputs: a process that compiles the estimator's kernels (an empty
    ``NUMBA_CACHE_DIR``) and one that loads them from that cache give the same solves. The
    LM from far-off starts on a straight pass (near-singular: a change of 1e-15 grows to
    metres) and the whole of ``locate`` with the calibrated CI and its basin check."""
    cache = tmp_path / "numba_cache"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(cache),
           "RELOCK_BACKEND": "numba"}
    runs = []
    for name in ("cold", "cached"):
        r = subprocess.run([sys.executable, "-c", COLD_OR_CACHED, str(tmp_path / name)],
                           capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
        assert r.returncode == 0, r.stderr
        runs.append(np.load(tmp_path / f"{name}.npz"))
        if name == "cold":
            assert any(cache.rglob("*.nbi"))               # the first run filled the cache
    cold, cached = runs
    assert sorted(cold.files) == sorted(cached.files)
    for key in cold.files:
        np.testing.assert_allclose(cached[key], cold[key], rtol=0, atol=1e-12, err_msg=key)
    assert cold["s_conv"].mean() > 0.9 and np.isfinite(cold["locate_x"]).all()
