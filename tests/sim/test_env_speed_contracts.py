"""Contracts behind the env's fast paths: each short cut gives exactly what the long way gives."""

import numpy as np
import pytest

from relock import Z95
from scenarios import reader_faults
from sim.envs import ENV_SPECS, LAB_ID, WAREHOUSE_ID
from sim.envs.geometry import BatchTrack, arc
from sim.envs.relock_env import RelockEnv
from sim.radio.reader import RawReads, Reader, ReaderBatch, ReaderError
from sim.seeding import rngs

FIELDS = ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz")


@pytest.fixture(scope="module")
def lab():
    env = RelockEnv(**{**ENV_SPECS[LAB_ID], "time_budget_s": 20.0})
    env.reset(seed=0)
    return env


def _same(a: RawReads, b: RawReads) -> bool:
    return len(a) == len(b) and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def test_reader_output_does_not_depend_on_time_slicing(lab):
    p0 = lab.pose0.copy()

    def poses(t):
        return lab.mount_poses(arc(p0, 0.03, 0.01, np.asarray(t, float)))

    def run(edges):
        rd = Reader(lab.world, lab.reader_cfg, rngs(7)["reader"],
                    faults=reader_faults(lab.scenario))
        return RawReads.concat([rd.advance(float(e), poses) for e in edges])

    T = 12.0
    ref = run([T])
    assert len(ref) > 100
    cuts = np.sort(np.append(np.random.default_rng(0).uniform(0.0, T, 300), T))
    for edges in (np.arange(1, 13) * 1.0, np.arange(1, 241) * 0.05, cuts):
        assert _same(run(edges), ref)


def test_reader_at_columns_poses_equal_the_full_pose_function(lab):
    p0 = lab.pose0.copy()

    class WithColumns:
        def __call__(self, t):
            return lab.mount_poses(arc(p0, 0.03, -0.02, np.asarray(t, float)))

        def at_columns(self, t, col):
            return lab.scene.mounts.poses_at(arc(p0, 0.03, -0.02, np.asarray(t, float)), col)

    def run(fn):
        rd = Reader(lab.world, lab.reader_cfg, rngs(3)["reader"],
                    faults=reader_faults(lab.scenario))
        parts = [rd.advance(t, fn) for t in (2.0, 4.0, 6.0)]
        return RawReads.concat(parts), parts[-1], rd, rd.last_rows, rd.last_antenna_poses

    fn = WithColumns()
    a, _, _, rows_a, poses_a = run(fn)
    b, last, rd, rows_b, poses_b = run(fn.__call__)  # a plain function: the generic path
    assert len(a) > 0 and _same(a, b)
    for x, y in zip(rows_a + poses_a, rows_b + poses_b):
        assert np.array_equal(x, y)
    # last_rows / last_antenna_poses describe the reads the last call reported
    ti, col = rows_b
    assert np.array_equal(rd.tag_ids[ti], last.tag)
    assert np.array_equal(np.asarray(rd.antenna_ids)[col], last.antenna)
    pos, R = fn(last.t_s)
    k = np.arange(len(last))
    assert np.array_equal(poses_b[0], pos[k, col]) and np.array_equal(poses_b[1], R[k, col])


@pytest.mark.parametrize("stack", [False, True], ids=["own-macs", "stacked-macs"])
@pytest.mark.parametrize("clutter", [False, True], ids=["shared-channel", "own-clutter"])
def test_reader_batch_gives_each_reader_its_own_reads(lab, clutter, stack):
    """Three readers (own generators, own paths; without diffuse clutter sharing one
    channel, with it each its own scatterers and channel) advanced together, to different
    end times, report exactly what each reports alone (the clock's offset and jitter drawn
    per reader); with their MAC states stacked (one compiled walk for all), too, and a
    reader moved out of the batch goes on as it would have."""
    ch = lab.reader_cfg.channel
    cfg = lab.reader_cfg.model_copy(update={
        "clock_offset_s": 0.01, "timestamp_jitter_s": 0.002,
        "channel": ch if clutter else ch.model_copy(
            update={"scatterer_density_m3": 0.0, "diffuse_scatterers": 0,
                    "tag_coupling_radius_m": 0.0})})
    p0 = lab.pose0.copy()
    starts = [p0, p0 + [0.3, -0.2, 0.4], p0 + [-0.2, 0.1, -0.3]]
    turns = [0.01, -0.02, 0.03]

    def poses_of(i):
        def f(t):
            return lab.mount_poses(arc(starts[i], 0.03, turns[i], np.asarray(t, float)))
        return f

    def reader(i, share=None):
        return Reader(lab.world, cfg, rngs(20 + i)["reader"],
                      faults=reader_faults(lab.scenario), share=share)

    alone = [reader(i) for i in range(3)]
    first = reader(0)
    batch = ReaderBatch([first, reader(1, share=first), reader(2, share=first)],
                        stack_macs=stack)
    assert (batch.macs is not None) == (stack and first.compiled)
    assert (batch.readers[1].channel is first.channel) == (not clutter)
    assert (first.channel.scatterer_pos_m.shape[0] > 0) == clutter

    def poses(row, t, col):
        out_p, out_R = np.zeros((t.size, 3)), np.zeros((t.size, 3, 3))
        for i in range(3):
            m = row == i
            if m.any():
                pos, R = poses_of(i)(t[m])
                k = np.arange(int(m.sum()))
                out_p[m], out_R[m] = pos[k, col[m]], R[k, col[m]]
        return out_p, out_R

    rs = np.random.default_rng(5)
    ends = np.zeros(3)
    got: list[list[RawReads]] = [[], [], []]
    want: list[list[RawReads]] = [[], [], []]
    for _ in range(40):
        ends = ends + rs.uniform(0.02, 0.4, 3)
        rows = np.flatnonzero(rs.random(3) < 0.8)
        if rows.size == 0:
            continue
        reads = batch.advance(ends[rows], poses, rows)
        for i in rows.tolist():
            got[i].append(reads.raw(i, batch.readers[i]))
            want[i].append(alone[i].advance(float(ends[i]), poses_of(i)))
    # reader 2 leaves the batch (a new one takes its row) and goes on alone
    gone = batch.readers[2]
    batch.set(2, reader(5, share=first))
    assert gone.mac.rows is None
    for _ in range(5):
        ends = ends + 0.3
        reads = batch.advance(ends[:2], poses, np.array([0, 1]))
        for i in (0, 1):
            got[i].append(reads.raw(i, batch.readers[i]))
            want[i].append(alone[i].advance(float(ends[i]), poses_of(i)))
        got[2].append(gone.advance(float(ends[2]), poses_of(2)))
        want[2].append(alone[2].advance(float(ends[2]), poses_of(2)))
    for i in range(3):
        a, b = RawReads.concat(got[i]), RawReads.concat(want[i])
        assert len(b) > 50 and _same(a, b)


def test_culled_lidar_casts_the_same_rays(lab):
    from sim.sensors.lidar import Lidar

    cfg = lab.observer.lidar_cfg
    full = Lidar(lab.world, cfg, np.random.default_rng(0))
    cull = Lidar(lab.world, cfg, np.random.default_rng(0))
    assert cull.cull_to_plane(float(lab.world.T_base_lidar[2, 3])) > 0
    rs = np.random.default_rng(1)
    for _ in range(200):
        x, y = rs.uniform(0.0, lab.room_m[0]), rs.uniform(0.0, lab.room_m[1])
        th = rs.uniform(-np.pi, np.pi)
        T = np.eye(4)
        T[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
        T[:2, 3] = x, y
        T = T @ lab.world.T_base_lidar
        r1, g1 = full.cast(T)
        r2, g2 = cull.cast(T)
        assert np.array_equal(r1, r2) and np.array_equal(g1, g2)


def _reference_track(t0, p0, chunks):
    """The plain version: concatenate, unwrap yaw against the last stored sample."""
    t, p = [np.array([t0])], [np.asarray(p0, float).reshape(1, 3)]
    for tc, pc in chunks:
        pc = pc.copy()
        last = p[-1][-1, 2]
        pc[:, 2] = last + np.unwrap(np.concatenate([[last], pc[:, 2]]))[1:] - last
        t.append(tc)
        p.append(pc)
    return np.concatenate(t), np.concatenate(p)


def test_batch_track_rows_match_the_plain_version():
    """Each robot's row: its own samples, unwrapped against its own last one, trimmed on its
    own clock, interpolated exactly as np.interp (samples, between them, clamped outside)."""
    rs = np.random.default_rng(2)
    n = 4
    tr = BatchTrack(n)
    rows = np.arange(n)
    p0 = np.column_stack([rs.normal(size=n), rs.normal(size=n), rs.uniform(-3, 3, n)])
    tr.start(rows, np.zeros(n), p0)
    chunks: list[list] = [[] for _ in range(n)]
    t = np.zeros(n)
    kept = np.zeros(n)
    for it in range(300):
        m = int(rs.integers(1, 5))
        tc = t[:, None] + np.cumsum(rs.uniform(0.01, 0.1, (n, m)), axis=1)
        pc = np.dstack([rs.normal(size=(n, m)), rs.normal(size=(n, m)),
                        rs.uniform(-np.pi, np.pi, (n, m))])
        t = tc[:, -1].copy()
        for i in range(n):
            chunks[i].append((tc[i], pc[i]))
        tr.append(rows, tc, pc)
        if it % 7 == 3:
            kept = t - rs.uniform(0.1, 0.6, n)
            tr.trim_before(rows, kept)
    for i in range(n):
        tref, pref = _reference_track(0.0, p0[i], chunks[i])
        k = max(int(np.searchsorted(tref, kept[i], side="right")) - 1, 0)
        c = tr.cnt[i]
        assert np.array_equal(tr.t[i, :c], tref[k:]) and np.array_equal(tr.p[i, :c], pref[k:])
        q = rs.uniform(t[i] - 1.5, t[i] + 0.5, 50)  # also outside the kept range (clamped)
        q[:3] = tref[k:k + 3]  # exactly at samples
        want = np.column_stack([np.interp(q, tref[k:], pref[k:, j]) for j in range(3)])
        assert np.array_equal(tr.at(np.full(q.size, i), q), want)
        assert np.array_equal(tr.last(np.array([i]))[0], pref[-1])


def _fresh_guess(tr) -> np.ndarray:
    """`guess_pos_m` from the tracker's public state: the ok estimate, else the last finite
    solution, else 1.2 m along the mean boresight from the mean antenna position."""
    g = np.full((tr.n_tags, 3), np.nan)
    ok = np.all(np.isfinite(tr.pos_m), axis=1)
    raw = ~ok & np.all(np.isfinite(tr.raw_pos_m), axis=1)
    bore = ~ok & ~raw & tr.heard
    g[ok], g[raw] = tr.pos_m[ok], tr.raw_pos_m[raw]
    b = tr.mean_bore[bore]
    g[bore] = tr.mean_pos_m[bore] + 1.2 * b / np.linalg.norm(b, axis=1, keepdims=True)
    return g


def _fresh_logdet(tr, floor_std_m: float) -> np.ndarray:
    """`logdet_terms` from the covariances: log det between the floor and the prior."""
    sign, ld = np.linalg.slogdet(tr.cov_m2)
    lo, hi = 3 * np.log(floor_std_m**2), 3 * np.log(tr.prior_std_m**2)
    u = np.clip((np.where(sign > 0, ld, hi) - lo) / (hi - lo), 0.0, 1.0)
    return np.where(tr.reliable, 0.0, u)


def _fresh_sectors(env) -> np.ndarray:
    """The observation's sector block from public state (see the env's docstring): per
    sector of 360/S degrees from the estimated heading, the heard and reliable tags whose
    guess lies within sector_range_m, n / (n + 5) each, and the median max-axis CI95 /
    (4 threshold) clipped to 1 (1 when none)."""
    cfg, tr, est = env.cfg, env.tracker, env.pose_estimate()
    S = cfg.sectors
    out = np.zeros((S, 3))
    out[:, 2] = 1.0
    g = tr.guess_pos_m()
    use = tr.heard & np.all(np.isfinite(g), axis=1)
    d = g[use, :2] - est[:2]
    near = np.hypot(d[:, 0], d[:, 1]) <= cfg.sector_range_m
    ang = np.mod(np.arctan2(d[near, 1], d[near, 0]) - est[2], 2 * np.pi)
    k = np.minimum((ang / (2 * np.pi / S)).astype(int), S - 1)
    ci = np.minimum(np.max(tr.ci_m[use][near], axis=1) / (4 * cfg.ci_threshold_m), 1.0)
    rel = tr.reliable[use][near]
    for j in range(S):
        out[j, 0] = np.sum(k == j) / (np.sum(k == j) + 5.0)
        out[j, 1] = np.sum(rel[k == j]) / (np.sum(rel[k == j]) + 5.0)
        if np.any(k == j):
            out[j, 2] = np.median(ci[k == j])
    return out.ravel()


def test_tracker_caches_equal_fresh_computations():
    """The tracker's cached guesses and log-det terms, and the observation's cached sector
    block, equal the same quantities computed afresh from public state."""
    env = RelockEnv(**{**ENV_SPECS[WAREHOUSE_ID], "time_budget_s": 30.0})
    env.reset(seed=0)
    tr = env.tracker
    floor = env.cfg.ci_threshold_m / Z95
    for k in range(30):
        obs, *_ = env.step(np.array([1.0, 0.1 if k > 15 else 0.0], np.float32))
        np.testing.assert_allclose(tr.guess_pos_m(), _fresh_guess(tr), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tr.logdet_terms(floor), _fresh_logdet(tr, floor),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(obs[env.obs_layout["sectors"]], _fresh_sectors(env),
                                   rtol=0, atol=1e-6)             # float32 observation
        n_rel, n_heard = tr.group_counts()
        assert n_rel.tolist() == [int(tr.reliable.sum())]
        assert n_heard.tolist() == [int(np.count_nonzero(tr.n_reads))]
    assert tr.heard.any() and np.isfinite(tr.pos_m).any()
    env.reset(seed=1)                                             # forgotten with the episode
    assert tr.group_counts()[1].tolist() == [int(np.count_nonzero(tr.n_reads))] == [0]


def test_free_disc_collision_short_cut_agrees_with_the_footprint(lab):
    from sim.envs.motion import KinematicMotion

    motion = KinematicMotion(lab.scene, lab.cfg, 1)  # no point proved free yet
    rs = np.random.default_rng(4)
    xy = np.array([lab.pose0[:2]])
    for _ in range(2000):
        xy = xy + rs.normal(0.0, 0.05, (1, 2))
        if rs.random() < 0.05:
            xy = rs.uniform(0.0, lab.room_m, (1, 2))
        pts = xy + rs.normal(0.0, 0.01, (3, 2))
        assert np.array_equal(motion.hits(np.zeros(1, np.int64), pts[None])[0],
                              lab.footprint.hits(pts))


def test_sector_block_equals_a_fresh_computation_along_a_slow_drive():
    """At the 0.05 s control period (the sector assignment rarely changes between steps,
    so the env reuses its last sector block) the observation's sectors still equal a
    computation from public state, along drives and turns."""
    env = RelockEnv(**{**ENV_SPECS[LAB_ID], "time_budget_s": 40.0,
                       "decision_period_s": 0.05})
    env.reset(seed=2)
    seen = 0
    for k in range(600):
        obs, *_ = env.step(np.array([1.0, 0.3 if k % 200 > 150 else 0.0], np.float32))
        np.testing.assert_allclose(obs[env.obs_layout["sectors"]], _fresh_sectors(env),
                                   rtol=0, atol=1e-6)
        seen += int(np.any(obs[env.obs_layout["sectors"]][0::3] > 0))
    assert seen > 100                                  # sectors with tags were compared


def test_slab_reflection_equals_the_slab_coefficients():
    from sim.radio.materials import permittivity, slab, slab_reflection

    rs = np.random.default_rng(6)
    n = 400
    eps = np.stack([permittivity(m, rs.uniform(0.86e9, 0.93e9, n))
                    for m in ("concrete", "metal", "wood", "cardboard")]).ravel()
    cos_i = rs.uniform(1e-9, 1.0, eps.size)
    d = rs.choice([0.01, 0.2, 0.6, np.inf], eps.size)
    f = rs.uniform(0.86e9, 0.93e9, eps.size)
    R_s, R_p, _, _ = slab(eps, cos_i, d, f)
    r_s, r_p = slab_reflection(eps, cos_i, d, f)
    assert np.array_equal(R_s, r_s) and np.array_equal(R_p, r_p)


def test_one_carrier_reflection_equals_the_per_frequency_table(lab):
    from sim.radio.channel import reflect_geometry, reflection_dyad_apply

    sc = lab.reader.channel.scene
    rs = np.random.default_rng(7)
    P = 60
    face = rs.integers(0, sc.face_center.shape[0], P)
    a = rs.uniform(0.5, 3.0, (P, 3))
    t = rs.uniform(0.5, 3.0, (P, 3))
    geo = reflect_geometry(sc, face, a, t, 0.0)
    e = rs.normal(size=(P, 3)) + 1j * rs.normal(size=(P, 3))
    f1 = np.full(P, 915.25e6)
    one = reflection_dyad_apply(sc, face, geo.k_dep, geo.k_arr, e, f1)   # one carrier
    # an extra link on another carrier takes the np.unique path; the first P rows are the same
    f2 = np.append(f1, 902.75e6)
    k_dep = np.vstack([geo.k_dep, geo.k_dep[:1]])
    k_arr = np.vstack([geo.k_arr, geo.k_arr[:1]])
    two = reflection_dyad_apply(sc, np.append(face, face[:1]), k_dep, k_arr,
                                np.vstack([e, e[:1]]), f2)
    assert np.array_equal(one, two[:P])


def test_tracker_running_means_equal_a_fresh_mean():
    env = RelockEnv(**{**ENV_SPECS[LAB_ID], "time_budget_s": 20.0,
                       "decision_period_s": 0.05})
    env.reset(seed=0)
    tr = env.tracker
    for _ in range(200):
        env.step(np.array([1.0, 0.05], np.float32))
    b = tr.buf
    n = b.n
    assert n > 100
    T = tr.n_tags
    cnt = np.bincount(b.tag[:n], minlength=T)
    assert np.array_equal(cnt, tr.n_reads)
    heard = cnt > 0
    for mean, col in ((tr.mean_pos_m, b.pos), (tr.mean_bore, b.bore)):
        s = np.stack([np.bincount(b.tag[:n], col[:n, j], T) for j in range(3)], 1)
        fresh = (s / np.maximum(cnt, 1)[:, None])[heard]
        np.testing.assert_allclose(mean[heard], fresh, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def layouts():
    from sim.envs.procgen import ProcgenEnv

    out = []
    for k in (3, 4, 11):  # Procgen-v1's reader: no tag coupling, fixed port dwells
        env = ProcgenEnv(time_budget_s=20.0, tag_coupling_radius_m=0.0, port_switch="dwell")
        env.reset(seed=k)
        out.append(env)
    return out


@pytest.fixture(scope="module")
def coupled_layouts():
    """The `layouts` with Procgen-v4's reader: tag-to-tag coupling within 1 m, the port
    switched at round ends."""
    from sim.envs.procgen import ProcgenEnv

    out = []
    for k in (3, 4, 11):
        env = ProcgenEnv(time_budget_s=20.0, tag_coupling_radius_m=1.0,
                         port_switch="round_end")
        env.reset(seed=k)
        out.append(env)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("worlds", ["layouts", "coupled_layouts"])
@pytest.mark.parametrize("stack", [False, True], ids=["own-macs", "stacked-macs"])
def test_mixed_reader_batch_gives_each_world_its_own_reads(request, worlds, stack):
    """Readers of different worlds (procedural layouts: their own tags, walls and clutter,
    different tag counts; with tag coupling, each its own tags' neighbours) in one mixed
    batch (one channel call for all their reads, their MAC states in one stack of rows
    sized for the most tags) report exactly what each reports alone; a reader of a world
    with more tags moved into a row regrows the stack and every reader goes on as it would
    have."""
    envs = request.getfixturevalue(worlds)
    if worlds == "coupled_layouts":
        assert envs[0].reader_cfg.channel.tag_coupling_radius_m == 1.0
    n_tags = [len(e.core.scene.tag_ids) for e in envs]
    assert len(set(n_tags)) == 3
    small = int(np.argmin(n_tags[:2]))
    big = 2 if n_tags[2] > max(n_tags[:2]) else None

    def reader(e, seed):
        return Reader(e.world, e.reader_cfg, rngs(seed)["reader"],
                      faults=reader_faults(e.scenario))

    def poses_of(e, turn):
        p0 = e.pose0.copy()

        def f(t):
            return e.mount_poses(arc(p0, 0.3, turn, np.asarray(t, float)))
        return f

    fns = [poses_of(envs[0], 0.02), poses_of(envs[1], -0.03), poses_of(envs[2], 0.01)]
    alone = [reader(envs[0], 30), reader(envs[1], 31)]
    batch = ReaderBatch([reader(envs[0], 30), reader(envs[1], 31)], stack_macs=stack,
                        mixed=True)
    assert batch.readers[0].channel.scatterer_pos_m.shape[0] > 0
    assert batch.readers[0].channel.coupling.active == (worlds == "coupled_layouts")
    with pytest.raises(ReaderError, match="unless mixed"):
        ReaderBatch([reader(envs[0], 1), reader(envs[1], 2)])
    which = [0, 1]  # the poses function of each row

    def poses(row, t, col):
        out_p, out_R = np.zeros((t.size, 3)), np.zeros((t.size, 3, 3))
        for i in range(2):
            m = row == i
            if m.any():
                pos, R = fns[which[i]](t[m])
                k = np.arange(int(m.sum()))
                out_p[m], out_R[m] = pos[k, col[m]], R[k, col[m]]
        return out_p, out_R

    rs = np.random.default_rng(6)
    ends = np.zeros(2)
    got: list[list[RawReads]] = [[], []]
    want: list[list[RawReads]] = [[], []]

    def run(k):
        nonlocal ends
        for _ in range(k):
            ends = ends + rs.uniform(0.02, 0.4, 2)
            rows = np.flatnonzero(rs.random(2) < 0.8)
            if rows.size == 0:
                continue
            reads = batch.advance(ends[rows], poses, rows)
            for i in rows.tolist():
                got[i].append(reads.raw(i, batch.readers[i]))
                want[i].append(alone[i].advance(float(ends[i]), fns[which[i]]))

    run(30)
    if big is not None:  # the smaller world's row gets the biggest world's reader
        batch.set(small, reader(envs[2], 32))
        alone[small] = reader(envs[2], 32)
        which[small] = 2
        ends[small] = 0.0
        got[small], want[small] = [], []
        if stack and batch.readers[0].compiled:
            assert batch.macs is not None and batch.macs.n_tags == n_tags[2]
    run(30)
    for i in range(2):
        a, b = RawReads.concat(got[i]), RawReads.concat(want[i])
        assert len(b) > 50 and _same(a, b)


@pytest.mark.slow
def test_reader_rows_in_arrays_equal_the_per_reader_path(monkeypatch):
    """The procedural vector env's mixed reader batch advanced in array operations over its
    rows (`ReaderBatch._advance_rows`: one schedule, segment entries, MAC rounds and report
    for all robots) gives exactly the reads of the per-reader path (`fast = False`), robot
    by robot, over varied actions, collisions and autoresets onto new layouts; a batch with
    dead antenna windows keeps the per-reader path."""
    import gymnasium as gym

    from scenarios.reader import DeadAntennaWindow
    from sim.envs import PROCGEN_ID

    kw = dict(time_budget_s=6.0, decision_period_s=0.2, max_speed_mps=0.4,
              max_turn_rad_s=1.0, layout_seeds=(1000, 1006))
    n = 4
    envs = [gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                         **kw).unwrapped for _ in range(2)]
    logs: dict[bool, list] = {True: [], False: []}
    served = [0]
    real = ReaderBatch.advance

    def advance(self, *a, **k):
        out = real(self, *a, **k)
        logs[self.fast].append(out)
        served[0] += self.fast and self._fast_ok()
        return out

    monkeypatch.setattr(ReaderBatch, "advance", advance)
    for env in envs:
        env.reset(seed=2)
    rng = np.random.default_rng(4)
    ends = 0
    for _ in range(45):
        act = np.column_stack([rng.uniform(0.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
        for k, env in enumerate(envs):
            env.core.reader_batch().fast = k == 0
            out = env.step(act)
        ends += int((out[2] | out[3]).sum())
    assert len(logs[True]) == len(logs[False]) == served[0] > 30 and ends >= n
    total = 0
    for a, b in zip(logs[True], logs[False]):
        total += len(a)
        for f in ("row", "tag", "col", "t_s", "phase_rad", "rssi_dbm", "channel", "freq_hz",
                  "a_pos", "a_R"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert total > 1000
    # dead antenna windows: the per-reader path
    batch = envs[0].core.reader_batch()
    r0 = batch.readers[0]
    assert batch._fast_ok()
    dead = r0.faults.model_copy(update={"dead_antennas": (DeadAntennaWindow(
        antenna=r0.antenna_ids[0], start_s=1.0, end_s=2.0),)})
    world = envs[0].core.where(0)[0].scene_of(envs[0].core.where(0)[1]).world
    assert not ReaderBatch([Reader(world, r0.cfg, rngs(1)["reader"], faults=dead)],
                           stack_macs=True)._fast_ok()


@pytest.mark.slow
def test_round_end_port_rounds_compiled_equal_the_per_reader_loop(monkeypatch):
    """Procgen-v4's readers (the port switched at each round's end, tag coupling) advanced
    one field-refresh interval at a time in one compiled call per interval
    (`ReaderBatch._run_ports`: rounds, port switches, segment entries) give exactly the reads
    and the MAC and port state of the per-reader loop (`fast = False`), robot by robot, over
    varied actions and autoresets onto new layouts, at 0.05 s and 1 s steps."""
    import gymnasium as gym

    from sim.envs import PROCGEN_V4_ID

    served = [0]
    real, real_advance = ReaderBatch._run_ports, ReaderBatch.advance
    reads: dict[bool, list] = {True: [], False: []}

    def run_ports(self, *a, **k):
        served[0] += 1
        return real(self, *a, **k)

    def advance(self, *a, **k):
        out = real_advance(self, *a, **k)
        reads[self.fast].append(out)
        return out

    monkeypatch.setattr(ReaderBatch, "_run_ports", run_ports)
    monkeypatch.setattr(ReaderBatch, "advance", advance)
    total = 0
    for dt, steps in ((0.05, 160), (1.0, 14)):
        kw = dict(time_budget_s=6.0, decision_period_s=dt, max_speed_mps=0.4,
                  max_turn_rad_s=1.0, layout_seeds=(1000, 1006))
        n = 3
        envs = [gym.make_vec(PROCGEN_V4_ID, num_envs=n, vectorization_mode="vector_entry_point",
                             **kw).unwrapped for _ in range(2)]
        logs: list[list] = [[], []]
        for env in envs:
            env.reset(seed=2)
        rng = np.random.default_rng(4)
        ends = 0
        for _ in range(steps):
            act = np.column_stack([rng.uniform(0.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
            for k, env in enumerate(envs):
                batch = env.core.reader_batch()
                batch.fast = k == 0
                out = env.step(act)
                logs[k].append([(r.mac.t_s, r.mac.qfp, r.mac.target_b, r._port_k,
                                 r.n_segments, r.n_powered_sum, r.n_port_switches,
                                 r.mac.slots.tolist()) for r in batch.readers])
            ends += int((out[2] | out[3]).sum())
            a, b = envs[0].core.reader_batch(), envs[1].core.reader_batch()
            for ra, rb in zip(a.readers, b.readers):
                assert np.array_equal(ra.mac.flag_b, rb.mac.flag_b)
        assert logs[0] == logs[1] and ends >= n
    assert len(reads[True]) == len(reads[False]) > 100 and served[0] > 100
    for a, b in zip(reads[True], reads[False]):
        total += len(a)
        for f in BATCH_FIELDS:
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert total > 1000


def test_buffered_draws_are_the_generators_own_values():
    """A reader's four draw streams taken together from one buffer (`_Streams`) give each
    generator's values as calling it at every take would, across buffer refills."""
    from sim.radio.reader import _Streams

    st = _Streams([np.random.default_rng(k) for k in range(4)], [True, False, False, True],
                  chunk=64)
    ref = [np.random.default_rng(k) for k in range(4)]
    for n in (0, 5, 60, 1, 200, 64, 3):
        got = st.take(n)
        assert got.shape == (4, n)
        for g, (r, normal) in enumerate(zip(ref, [True, False, False, True])):
            assert np.array_equal(got[g], r.standard_normal(n) if normal else r.random(n))


BATCH_FIELDS = ("row", "tag", "col", "t_s", "phase_rad", "rssi_dbm", "channel", "freq_hz",
                "a_pos", "a_R")


@pytest.mark.parametrize("stack", [False, True], ids=["per-reader-path", "rows-path"])
def test_kept_scatterer_legs_give_the_same_reads(lab, stack):
    """Readers with their own diffuse clutter in one batch: keeping each tag's
    scatterer-to-tag legs across channel calls (`ReaderBatch.leg_pairs_max`, the default
    room, and room for a few tags so that the table runs full and is refilled) gives every
    read's field bit for bit as computing the legs afresh (`leg_pairs_max = 0`), across a
    reader replaced in its row (`set`)."""
    pytest.importorskip("numba")
    cfg = lab.reader_cfg
    assert cfg.channel.scatterer_density_m3 > 0
    if stack:  # the rows path serves channels without specular reflections
        cfg = cfg.model_copy(update={"channel": cfg.channel.model_copy(
            update={"reflections": False})})
    p0 = lab.pose0.copy()
    starts = [p0, p0 + [0.3, -0.2, 0.4], p0 + [-0.2, 0.1, -0.3]]
    turns = [0.01, -0.02, 0.03]

    def poses(row, t, col):
        out_p, out_R = np.zeros((t.size, 3)), np.zeros((t.size, 3, 3))
        for i in range(3):
            m = row == i
            if m.any():
                pos, R = lab.mount_poses(arc(starts[i], 0.03, turns[i], t[m]))
                k = np.arange(int(m.sum()))
                out_p[m], out_R[m] = pos[k, col[m]], R[k, col[m]]
        return out_p, out_R

    def run(max_pairs):
        rd: list[Reader] = []
        for i in range(4):  # one radio scene and tags, each its own clutter
            rd.append(Reader(lab.world, cfg, rngs(30 + i)["reader"],
                             faults=reader_faults(lab.scenario), share=rd[0] if rd else None))
        assert rd[0].compiled and rd[0].channel.scatterer_pos_m.shape[0] > 0
        assert rd[1].channel is not rd[0].channel
        batch = ReaderBatch(rd[:3], stack_macs=stack)
        batch.leg_pairs_max = max_pairs
        assert batch._fast_ok() == stack
        out, ends = [], np.zeros(3)
        for k in range(16):
            if k == 8:
                batch.set(1, rd[3])
            ends = ends + 0.25
            out.append(batch.advance(ends, poses))
        return out, batch

    ref, plain = run(0)
    assert plain._legs is None
    n = sum(len(b) for b in ref)
    assert n > 300
    for max_pairs in (ReaderBatch.leg_pairs_max, 600):
        got, batch = run(max_pairs)
        tab = batch._legs
        assert tab is not None and int(tab.state[0]) > 0
        assert (tab.n_resets > 0) == (max_pairs == 600)
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            for f in BATCH_FIELDS:
                assert np.array_equal(getattr(a, f), getattr(b, f)), f
