"""Multi-antenna fusion: mirrored candidates + k-means / exhaustive, and the joint solve."""

import numpy as np

from relock import locate
from relock.demo import errors, make_scene
from relock.fusion import candidates, fuse_candidates, kmeans


def _case():
    truth = np.array([1.0, 2.0, 1.2])
    h = np.array([[0.35, 0.85, 1.85, 1.35]])
    rng = np.random.default_rng(0)
    p = truth + rng.normal(0, 0.01, (1, 4, 3))
    # antenna 3 (index 2) reports the mirror about its own height (wrong half-space)
    p[0, 2, 2] = 2 * h[0, 2] - p[0, 2, 2]
    cov = np.broadcast_to(np.eye(3) * 1e-4, (1, 4, 3, 3)).copy()
    return truth, p, h, cov


def test_candidates_are_mirrors_about_each_antenna_height():
    _, p, h, _ = _case()
    c = candidates(p, h)
    np.testing.assert_allclose(c[0, 4:, 2], 2 * h[0] - p[0, :, 2])
    np.testing.assert_allclose(c[0, 4:, :2], p[0, :, :2])


def test_kmeans_and_exhaustive_pick_the_consistent_cluster():
    truth, p, h, cov = _case()
    valid = np.ones((1, 4), bool)
    for method in ("kmeans", "exhaustive"):
        f = fuse_candidates(p, h, cov, valid, method=method)
        assert f.n_used[0] == 4
        assert np.abs(f.p[0] - truth).max() < 0.02
        assert f.members[0, 6] and not f.members[0, 2]       # antenna 3 via its mirror
        np.testing.assert_allclose(np.diag(f.cov[0]), 1e-4 / 4)
    # only some antennas valid; none valid -> NaN / inf
    valid = np.array([[True, False, True, False]])
    f = fuse_candidates(p, h, cov, valid, method="kmeans")
    assert f.n_used[0] == 2 and np.abs(f.p[0] - truth).max() < 0.02
    f = fuse_candidates(p, h, cov, np.zeros((1, 4), bool))
    assert np.isnan(f.p).all() and np.isinf(f.cov).all() and f.n_used[0] == 0


def test_kmeans_batched_matches_per_tag():
    rng = np.random.default_rng(1)
    X = rng.normal(0, 1, (5, 6, 3))
    X[:, :3] += 5.0
    valid = np.ones((5, 6), bool)
    valid[2, 4:] = False
    lab, cent = kmeans(X, valid, np.full(5, 2))
    for t in range(5):
        l1, c1 = kmeans(X[t:t + 1], valid[t:t + 1], np.array([2]))
        np.testing.assert_array_equal(lab[t], l1[0])
    assert (lab[:, :3] == lab[:, :1]).all()           # the shifted three stay together


def test_joint_and_kmeans_on_the_demo_scene():
    sc = make_scene(seed=5, n_tags=10, halfspace=False)
    res = {}
    for fuse in ("joint", "kmeans", "exhaustive"):
        # the paper's fusions with the paper's plain CI (their inputs: reliable antennas)
        est = locate(sc.table, fuse=fuse, method="ours" if fuse == "joint" else "paper")
        err, ci, rel = errors(est, sc)
        e = np.linalg.norm(err, axis=1)
        assert rel.all() and (e < 0.03).all(), (fuse, e)
        res[fuse] = e.mean()
    # measured over 20 scenes (relock.demo.fusion_study): joint about 3x smaller error
    assert res["joint"] < res["kmeans"]


def test_joint_start_reports_a_better_fitting_implausible_minimum():
    """joint_start(alternatives=True): when the least-cost minimum fails the plausibility
    prior (here: behind the antenna, where short-range back-lobe reads come from), the
    plausible start it keeps is returned with that minimum as the alternative."""
    from relock import LocateConfig, SolverConfig, synth
    from relock.joint import joint_start
    from relock.problems import prepare

    base, hd = synth.s_path(300, 3.0, 0.3, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 0.8]), synth.tilted_boresight(20.0))
    tag = np.array([[1.5, -0.9, 1.1]])           # right of the path; the antenna faces left
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(1), sigma_rad=0.05)
    cfg = LocateConfig(solver=SolverConfig(refine=False))
    probs = prepare(tb, cfg).probs
    hs = np.zeros(probs.G, bool)
    far = np.array([[[1.5, 8.0, 1.1]]])          # in front, far: 8 LM steps cannot leave it
    p_alone, no_alt = joint_start(probs, cfg, far, hs)
    p, alt = joint_start(probs, cfg, far, hs, alternatives=True)
    assert no_alt is None and alt is not None
    assert np.allclose(p, p_alone) and p[0, 1] > 2.0                 # the plausible start
    assert np.linalg.norm(alt[0] - tag[0]) < 0.02                    # the data's minimum
    # nothing better elsewhere: no alternative
    _, none = joint_start(probs, cfg, tag[None] + [[[0.0, 0.0, 0.001]]], hs,
                          alternatives=True)
    assert none is not None and np.isnan(none).all()
