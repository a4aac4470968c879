"""Incremental Phase ReLock (relock.tracker): exact recovery, warm updates agree with a
batch solve (plain and calibrated CI), the verdict's aperture rule, the cold confirmation."""

import numpy as np
import pytest

import relock
from relock import TrackerConfig, synth
from relock.backend import numba_available
from relock.tracker import IncrementalLocator

#: the settings these tests were written for: a 1 m threshold, reliable tags frozen, no
#: aperture rule and no heading sectors (the gym env's are 0.5 m, not frozen, 0.3 m, 30 deg)
BASE = {"ci_threshold_m": 1.0, "freeze_reliable": True, "min_aperture_m": 0.0,
        "turn_sector_deg": None}


def _tracker(tags: list[str], ants: list[str], **kw) -> IncrementalLocator:
    return IncrementalLocator(tags, ants, TrackerConfig(**{**BASE, **kw}))


def _reads(rng: np.random.Generator, sigma_rad: float):
    tags = np.array([[1.0, 1.2, 1.4], [2.0, 1.0, 0.4], [1.5, 1.5, 1.0]])
    base, head = synth.s_path(600, length_m=3.0, amplitude_m=0.4, periods=1.0)
    t = np.arange(base.shape[0]) * 0.05
    parts = []
    for aid, (z, el) in {"1": (0.6, 30.0), "2": (1.5, -15.0)}.items():
        a, b = synth.mount(base, head, np.array([0.0, 0.05, z]), synth.tilted_boresight(el))
        parts.append(synth.simulate_reads(tags, a, b, rng=rng, sigma_rad=sigma_rad, t_s=t,
                                          antenna_id=aid, tag_ids=["A", "B", "C"],
                                          fov_deg=80.0))
    return tags, synth.sort_by_time(synth.concat(parts))


def _feed(tr: IncrementalLocator, table, upto_s: float, from_s: float) -> None:
    m = (table.t_s >= from_s) & (table.t_s < upto_s)
    tr.add_reads(table.tag[m], table.antenna[m], table.t_s[m], table.phase_rad[m],
                 table.freq_hz[m], table.antenna_pos_m[m], table.boresight[m])


def test_incremental_recovers_noise_free_tags_exactly():
    tags, table = _reads(np.random.default_rng(1), sigma_rad=1e-4)
    tr = _tracker(["A", "B", "C"], ["1", "2"], ci_threshold_m=0.05, resolve_growth=0.0,
                            freeze_reliable=False, ci_method="paper")
    edges = [0.0, 10.0, 20.0, 30.0]
    for a, b in zip(edges[:-1], edges[1:]):
        _feed(tr, table, b, a)
        tr.update()
    assert tr.solves == 9  # every tag solved at each of the three updates (cold, then warm)
    np.testing.assert_allclose(tr.pos_m, tags, atol=1e-3)
    assert tr.reliable.all()
    assert np.all(tr.ci_m < 0.01)


@pytest.mark.parametrize("ci_method", ["paper", "calibrated"])
def test_warm_update_matches_batch_locate(ci_method):
    """The warm incremental solve lands where the batch solve does, with the same CI: with
    the calibrated CI that includes the basin check's widening (relock.basin), which the
    tracker applies to the rows it would call reliable, as ``locate`` does."""
    tags, table = _reads(np.random.default_rng(2), sigma_rad=0.05)
    tr = _tracker(["A", "B", "C"], ["1", "2"], ci_threshold_m=0.5, resolve_growth=0.0,
                            freeze_reliable=False, max_iter=60, ci_method=ci_method,
                            floor_z_m=None)
    _feed(tr, table, 15.0, 0.0)
    tr.update()
    _feed(tr, table, 31.0, 15.0)
    tr.update()
    assert tr.solves == 6 and tr.status.tolist() == ["ok"] * 3
    est = relock.locate(table, fuse="joint", ci_threshold_m=0.5, ci_method=ci_method,
                        config=tr.locate_cfg)
    f = est.antenna == "fused"
    order = np.argsort(est.tag[f])
    batch = np.column_stack([est.x[f], est.y[f], est.z[f]])[order]
    np.testing.assert_allclose(tr.pos_m, batch, atol=2e-3)
    ci_b = np.column_stack([est.ci_x[f], est.ci_y[f], est.ci_z[f]])[order]
    np.testing.assert_allclose(tr.ci_m, ci_b, rtol=0.05)
    np.testing.assert_allclose(tr.pos_m, tags, atol=0.05)


def test_calibrated_ci_is_wider_than_the_plain_one_and_bad_method_fails():
    _, table = _reads(np.random.default_rng(4), sigma_rad=0.05)
    cis = {}
    for m in ("paper", "calibrated"):
        tr = _tracker(["A", "B", "C"], ["1", "2"], ci_method=m, resolve_growth=0.0)
        _feed(tr, table, 31.0, 0.0)
        tr.update()
        cis[m] = tr.ci_m.copy()
    # the calibrated CI adds the antenna-pose floor (5 cm, 1 sigma) and the correlation
    # of the residuals: never narrower than the plain sigma^2 (J^T J)^-1
    assert np.all(cis["calibrated"] >= cis["paper"])
    assert np.all(cis["calibrated"][:, :2] >= 1.96 * 0.05)
    with pytest.raises(ValueError, match="ci_method"):
        TrackerConfig(ci_method="magic")


def test_translation_aperture_counts_driving_not_turning():
    """Antennas 0.25 m off the robot's axis: turning 90 deg in place sweeps them over a 0.35 m
    chord (the bounding-box aperture), but only driving at a fixed heading counts (a 1 m
    straight pass: ~1 m; the turn: at most the lever times a heading bin)."""
    tr = _tracker(["turn", "drive"], ["1"], ci_method="paper")
    n = 200
    yaw = np.linspace(0.0, np.pi / 2, n)
    lever = 0.25
    bore_t = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)])   # looking left
    pos_t = np.column_stack([lever * -np.sin(yaw), lever * np.cos(yaw), np.full(n, 1.0)])
    x = np.linspace(0.0, 1.0, n)
    pos_d = np.column_stack([x, np.full(n, lever), np.full(n, 1.0)])
    bore_d = np.broadcast_to([0.0, 1.0, 0.0], (n, 3))
    for tag, pos, bore in (("turn", pos_t, bore_t), ("drive", pos_d, bore_d)):
        tr.add_reads(np.full(n, tag), np.full(n, "1"), np.arange(n) * 0.1, np.zeros(n),
                     np.full(n, 866.9e6), pos, bore)
    assert np.hypot(*np.ptp(pos_t[:, :2], axis=0)) > 0.3   # the turn's xy bounding box
    ap = tr.translation_aperture_m(np.array([0, 1]))
    assert ap[0] < lever * np.deg2rad(2 * 10.0) and abs(ap[1] - 1.0) < 1e-9


def _straight_reads(tag_x_m: float, seed: int):
    """Two antennas (0.6 m, 30 deg up; 1.5 m, 15 deg down) on a straight 2 m pass along x;
    one tag at (tag_x_m, 1.0, 1.0) m."""
    base, head = synth.straight_path(600, length_m=2.0)
    t = np.arange(base.shape[0]) * 0.05
    tag = np.array([[tag_x_m, 1.0, 1.0]])
    parts = []
    for aid, (z, el) in {"1": (0.6, 30.0), "2": (1.5, -15.0)}.items():
        a, b = synth.mount(base, head, np.array([0.0, 0.05, z]), synth.tilted_boresight(el))
        parts.append(synth.simulate_reads(tag, a, b, rng=np.random.default_rng(seed),
                                          sigma_rad=0.05, t_s=t, antenna_id=aid,
                                          tag_ids=["A"], fov_deg=80.0))
    return synth.sort_by_time(synth.concat(parts))


def test_path_scale_prior_widens_the_calibrated_ci_and_is_validated():
    """The tracker's path_scale_sigma (tags read through packaging) reaches the calibrated
    CI: same estimates, no half-width narrower, some wider on a pass past the tag's
    broadside; with independent 0.05 rad noise and two antenna heights the reads pin the
    scale down (< 10 % wider) there and on a pass ending 0.5 m before the tag."""
    for tag_x in (1.0, 2.5):
        table = _straight_reads(tag_x, seed=5)
        cis, pos = [], []
        for s in (0.0, 0.2):
            tr = _tracker(["A"], ["1", "2"], ci_threshold_m=0.5,
                                    freeze_reliable=False, max_iter=60, floor_z_m=None,
                                    path_scale_sigma=s)
            _feed(tr, table, 31.0, 0.0)
            tr.update()
            cis.append(tr.ci_m.copy())
            pos.append(tr.pos_m.copy())
        np.testing.assert_allclose(pos[0], pos[1], atol=1e-9)
        assert np.all(np.isfinite(cis[0])) and np.all(cis[1] >= cis[0] - 1e-12)
        ratio = cis[1] / cis[0]
        # past the broadside the prior widens some half-width; on the pass that ends 0.5 m
        # short of the tag the basin check's profiles (height, along the path) set every
        # half-width, and they do not depend on the prior (relock.basin)
        assert (1.0 + 1e-6 if tag_x < 2.0 else 1.0 - 1e-12) < ratio.max() < 1.1, (tag_x, ratio)
    with pytest.raises(ValueError, match="path_scale_sigma"):
        TrackerConfig(path_scale_sigma=-0.1)


def test_cold_confirmation_keeps_a_good_warm_minimum_and_counts_its_checks():
    """Before a first reliable verdict the tracker re-solves from `relock.locate`'s own cold
    start; where the warm start already sits in the only basin (an S pass), estimates and
    CIs are those of the unconfirmed tracker, and no verdict was checked twice."""
    tags, table = _reads(np.random.default_rng(6), sigma_rad=0.05)
    res = []
    for conf in (False, True):   # 0.6 m: tag B's z CI is 0.51 m with the polarisation term
        tr = _tracker(["A", "B", "C"], ["1", "2"], ci_threshold_m=0.6,
                                resolve_growth=0.0, freeze_reliable=False, max_iter=60,
                                floor_z_m=None, confirm_cold=conf)
        for a, b in ((0.0, 12.0), (12.0, 31.0)):
            _feed(tr, table, b, a)
            tr.update()
        res.append((tr.pos_m.copy(), tr.ci_m.copy(), tr.reliable.copy(), tr.confirmations))
    (p0, c0, r0, n0), (p1, c1, r1, n1) = res
    assert r0.all() and (r1 == r0).all() and n0 == 0 and 1 <= n1 <= 3
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    np.testing.assert_allclose(c1, c0, rtol=1e-6)
    np.testing.assert_allclose(p1, tags, atol=0.05)


def test_state_is_a_snapshot_and_unknown_reads_are_dropped():
    """`state()` copies the per-tag arrays (later updates do not change a snapshot); reads of
    tags or antennas the tracker does not know are dropped, not an error."""
    from relock.tracker import index_of

    _, table = _reads(np.random.default_rng(7), sigma_rad=0.05)
    tr = _tracker(["A", "B", "C"], ["1", "2"], ci_method="paper", resolve_growth=0.0)
    _feed(tr, table, 10.0, 0.0)
    n = tr.n_reads.copy()
    tr.add_reads(np.array(["Q", "A"]), np.array(["1", "9"]), np.zeros(2), np.zeros(2),
                 np.full(2, 866.9e6), np.zeros((2, 3)), np.tile([0.0, 1.0, 0.0], (2, 1)))
    assert np.array_equal(tr.n_reads, n)                    # both rows had an unknown id
    tr.update()
    snap = tr.state()
    assert snap.status.tolist() == tr.status.astype(str).tolist()
    np.testing.assert_array_equal(snap.pos_m, tr.pos_m)
    _feed(tr, table, 31.0, 10.0)
    tr.update()
    assert not np.array_equal(snap.n_reads, tr.n_reads)     # the snapshot did not move
    assert np.array_equal(index_of(np.array(["C", "Z", "A"]), tr.tag_ids), [2, -1, 0])


def _feed_group(tr: IncrementalLocator, g: int, table, upto_s: float, from_s: float) -> None:
    """Reads of one inventory into group g of a grouped locator (rows g*T + t)."""
    m = (table.t_s >= from_s) & (table.t_s < upto_s)
    T = tr.tags_per_group
    ti = relock.tracker.index_of(table.tag[m].astype(str), tr.group_tag_ids)
    ai = relock.tracker.index_of(table.antenna[m].astype(str), tr.antenna_ids)
    tr.add_read_rows(g * T + ti, ai, table.t_s[m], table.phase_rad[m], table.freq_hz[m],
                     table.antenna_pos_m[m], table.boresight[m])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_groups_are_independent_inventories_solved_in_one_batch(backend):
    """Three groups fed three noisy inventories, updated on different schedules, one of them
    reset halfway: each group equals its own locator (the solver's method chosen per group;
    only the shared blocks' rounding differs), and a reset group equals a fresh one; on the
    numpy reference path and the compiled one."""
    if backend == "numba" and not numba_available():
        pytest.skip("numba is not installed")
    names = ["A", "B", "C"]
    runs = [_reads(np.random.default_rng(10 + g), sigma_rad=0.05)[1] for g in range(3)]
    kw = dict(ci_threshold_m=0.5, freeze_reliable=False, ci_method="calibrated",
              backend=backend)
    grouped = IncrementalLocator(names, ["1", "2"], TrackerConfig(**{**BASE, **kw}), groups=3)
    alone = [_tracker(names, ["1", "2"], **kw) for _ in range(3)]
    assert grouped.tag_ids.size == 9 and grouped.group_of.tolist() == [0] * 3 + [1] * 3 + [2] * 3
    edges = np.arange(0.0, 31.0, 3.0)
    for step, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        if step == 5:  # group 1 starts afresh, from the start of its reads
            grouped.reset_groups(np.array([1]))
            alone[1] = _tracker(names, ["1", "2"], **kw)
        due = [g for g in range(3) if g != 2 or step % 2 == 0]  # group 2: every other update
        for g in range(3):
            lo = a if not (g == 1 and step >= 5) else a - 15.0
            hi = b if not (g == 1 and step >= 5) else b - 15.0
            _feed_group(grouped, g, runs[g], hi, lo)
            _feed(alone[g], runs[g], hi, lo)
        grouped.update(np.array(due))
        for g in due:
            alone[g].update()
    for g in range(3):
        rows = slice(3 * g, 3 * g + 3)
        ref = alone[g]
        assert np.array_equal(grouped.n_reads[rows], ref.n_reads)
        assert np.array_equal(grouped.reliable[rows], ref.reliable)
        assert list(grouped.status[rows]) == list(ref.status)
        np.testing.assert_allclose(grouped.pos_m[rows], ref.pos_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(grouped.ci_m[rows], ref.ci_m, rtol=1e-9, atol=1e-12)
    assert grouped.reliable.any()


def _feed_named(tr: IncrementalLocator, g: int, names: list[str], table, upto_s: float,
                from_s: float) -> None:
    """Reads of one inventory into group g whose tags are `names` (rows g*T + t; reads of
    other tags dropped)."""
    m = (table.t_s >= from_s) & (table.t_s < upto_s)
    T = tr.tags_per_group
    ti = relock.tracker.index_of(table.tag[m].astype(str), np.array(names))
    ai = relock.tracker.index_of(table.antenna[m].astype(str), tr.antenna_ids)
    tr.add_read_rows(np.where(ti >= 0, g * T + ti, -1), ai, table.t_s[m], table.phase_rad[m],
                     table.freq_hz[m], table.antenna_pos_m[m], table.boresight[m])


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_groups_with_their_own_tags_widen_and_stay_independent(backend):
    """Groups given their own tag lists (`set_group_tags`, e.g. one procedural layout per
    robot): a longer list widens every group's rows mid-run, keeping each group's reads,
    estimates and verdicts; each group equals a locator of its own tags, and its padding
    rows are never heard nor known."""
    if backend == "numba" and not numba_available():
        pytest.skip("numba is not installed")
    runs = [_reads(np.random.default_rng(20 + g), sigma_rad=0.05)[1] for g in range(3)]
    kw = dict(ci_threshold_m=0.5, freeze_reliable=False, ci_method="calibrated",
              backend=backend)
    cfg = TrackerConfig(**{**BASE, **kw})
    names = [["A", "B", "C"], ["C", "A"], ["X", "A", "B", "C"]]
    grouped = IncrementalLocator(names[0], ["1", "2"], cfg, groups=3)
    grouped.set_group_tags(np.array([1]), [names[1]])
    assert grouped.tags_per_group == 3 and grouped.group_n_tags.tolist() == [3, 2, 3]
    alone = [_tracker(names[0], ["1", "2"], **kw), _tracker(names[1], ["1", "2"], **kw),
             _tracker(names[0], ["1", "2"], **kw)]
    edges = np.arange(0.0, 31.0, 3.0)
    for step, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        if step == 4:  # group 2 starts afresh on four tags: every group's rows widen
            before = grouped.pos_m.reshape(3, 3, 3)[:2].copy()
            grouped.set_group_tags(np.array([2]), [names[2]])
            alone[2] = _tracker(names[2], ["1", "2"], **kw)
            assert grouped.tags_per_group == 4 and grouped.group_n_tags.tolist() == [3, 2, 4]
            np.testing.assert_array_equal(grouped.pos_m.reshape(3, 4, 3)[:2, :3], before)
        cur = names[:2] + [names[2] if step >= 4 else names[0]]
        for g in range(3):
            _feed_named(grouped, g, cur[g], runs[g], b, a)
            _feed(alone[g], runs[g], b, a)
        grouped.update()
        for g in range(3):
            alone[g].update()
    T = grouped.tags_per_group
    for g in range(3):
        k = len(names[g])
        rows = slice(T * g, T * g + k)
        ref = alone[g]
        assert np.array_equal(grouped.n_reads[rows], ref.n_reads)
        assert np.array_equal(grouped.reliable[rows], ref.reliable)
        assert list(grouped.status[rows]) == list(ref.status)
        np.testing.assert_allclose(grouped.pos_m[rows], ref.pos_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(grouped.ci_m[rows], ref.ci_m, rtol=1e-9, atol=1e-12)
        assert not grouped.heard[T * g + k:T * (g + 1)].any()
        assert grouped.tag_ids[T * g + 1] == f"{g}|{names[g][1]}"
    assert grouped.reliable.any()
    assert grouped.known.reshape(3, -1).sum(axis=1).tolist() == [3, 2, 4]
