"""Route policies: scripted heading references, the planner's information model, the CLI."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from relock import Z95
from sim.envs import ENV_SPECS, LAB_ID, LAB_V1_TILTS_DEG, WAREHOUSE_ID
from sim.envs.relock_env import RelockEnv
from sim.policies import cli_main
from sim.policies.planner import InfoPlanner
from sim.policies.scripted import Lawnmower, Slalom, VRoute

LAB = ENV_SPECS[LAB_ID]


def _setup(policy, path_m):
    policy.path_m = path_m
    policy.setup()
    return policy


def test_v_turns_once_by_the_swing_angle():
    p = _setup(VRoute(width_m=1.0), path_m=6.0)
    assert p.alpha == pytest.approx(np.arcsin(1.0 / 3.0))
    assert p.psi_ref(1.0) == pytest.approx(p.alpha) and p.psi_ref(4.0) == pytest.approx(-p.alpha)


def test_lawnmower_alternates_half_turns_to_the_left():
    p = _setup(Lawnmower(leg_m=2.0, spacing_m=0.6), path_m=10.0)
    assert p.spacing == 0.6
    turn = np.pi * 0.3
    assert p.psi_ref(1.0) == 0.0
    assert p.psi_ref(2.0 + turn / 2) == pytest.approx(np.pi / 2)  # left (CCW) half-turn
    assert p.psi_ref(2.0 + turn + 1.0) == pytest.approx(np.pi)
    assert p.psi_ref(2 * (2.0 + turn) - turn / 2) == pytest.approx(np.pi / 2)  # right (CW)
    assert p.psi_ref(2 * (2.0 + turn) + 0.5) == pytest.approx(0.0)


def test_slalom_lateral_amplitude():
    p = _setup(Slalom(width_m=0.6, turns=4), path_m=6.0)
    s = np.linspace(0.0, 6.0, 6001)
    y = np.cumsum(np.sin([p.psi_ref(x) for x in s])) * (s[1] - s[0])
    assert np.ptp(y) == pytest.approx(0.6, rel=0.05)  # peak-to-peak swing = width
    signs = np.sign([p.psi_ref(x) for x in s])
    assert np.count_nonzero(np.diff(signs[signs != 0])) == 4  # four direction changes


def test_v_policy_drives_the_swing_in_the_env():
    env = RelockEnv(**{**LAB, "time_budget_s": 20.0, "max_speed_mps": 0.1, "max_turn_rad_s": 0.5})
    pol = VRoute(width_m=0.4)
    obs, info = env.reset(seed=0)
    pol.reset(env, info)
    ys = []
    for _ in range(20):
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        ys.append(info["pose_gt"][1] - env.pose0[1])
    assert trunc and not info["collided"]
    assert info["distance_m"] == pytest.approx(2.0, rel=0.02)
    assert max(ys) == pytest.approx(0.4, abs=0.06)  # the apex, half-way
    assert int(np.argmax(ys)) in (9, 10, 11)
    assert abs(ys[-1]) < 0.08  # back on the start line at the end


def test_straight_aperture_information_is_rank_deficient_a_turn_fixes_it():
    planner = InfoPlanner(sigma_rad=0.1)
    planner.k_rad_m = 36.0
    tag = np.array([[1.5, 1.0, 1.6]])  # above the aperture plane (z = 1 m)
    x = np.linspace(0.0, 3.0, 200)

    def info(pos):
        J = planner.k_rad_m * (tag - pos) / np.linalg.norm(tag - pos, axis=1, keepdims=True)
        return planner._schur(J, np.zeros(len(pos), int), np.zeros(1, int), 1,
                              np.ones(len(pos)))[0]

    straight = np.column_stack([x, np.zeros_like(x), np.full_like(x, 1.0)])
    bent = straight.copy()
    bent[100:, 1] = (x[100:] - x[100]) * 0.6  # a turn half-way
    ev_s = np.linalg.eigvalsh(info(straight))
    ev_b = np.linalg.eigvalsh(info(bent))
    assert ev_s[0] / ev_s[2] < 1e-9  # the circle about the path is unobservable
    assert ev_b[0] / ev_b[2] > 1e-4


def test_planner_predicts_the_unwrapping_break_of_sparse_reads():
    """λ/4 rule: when the antenna moves more than λ/4 (8.7 cm at 866 MHz) between two reads of
    a tag, every read gets its own offset and carries no position information; below it,
    the longer aperture of the faster path carries more."""
    from sim.envs.geometry import arc

    env = RelockEnv(**LAB)
    _, info = env.reset(seed=0)
    planner = InfoPlanner(horizon_s=10.0, samples=10)  # the poses below span 10 s
    planner.reset(env, info)
    tag = np.array([[3.0, 3.4, 1.2]])
    tau = np.linspace(1.0, 10.0, 10)

    def info_at(v_mps, rate_hz):
        poses = arc(env.pose0, v_mps, 0.0, tau)
        return planner._predicted_info(np.array([0]), tag, poses, rate_hz, np.array([0.01]))[0]

    # a read every 4 s: 12 cm apart at 0.03 m/s (broken), 6 cm at 0.015 m/s (linked)
    fast, slow = info_at(0.03, 0.25), info_at(0.015, 0.25)
    assert np.trace(fast) < 1e-6 * np.trace(slow)
    # a read every cycle (1 s): linked at both speeds, the longer aperture wins
    fast, slow = info_at(0.03, 1.0), info_at(0.015, 1.0)
    assert np.linalg.det(fast) > np.linalg.det(slow) > 0


def test_cli_writes_the_comparison(tmp_path, capsys):
    rc = cli_main(["--scenario", "lab", "--seeds", "5", "--budget", "3",
                   "--policies", "straight,planner", "--out", str(tmp_path)])
    assert rc == 0
    data = json.loads((tmp_path / "policies.json").read_text())
    assert [e["policy"] for e in data["episodes"]] == ["straight", "planner"]
    assert all(e["time_s"] == 3.0 for e in data["episodes"])
    assert "reliable" in (tmp_path / "policies.txt").read_text()
    assert "planner" in capsys.readouterr().out
    assert (tmp_path / "policies.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from sim.outputs.recording import recorded_entities

    ents = recorded_entities(tmp_path / "policies.rrd")
    for e in ("/lab/tags/true", "/lab/straight/seed5/path", "/lab/planner/seed5/robot",
              "/plots/lab/straight/seed5/reliable_tags"):
        assert e in ents, (e, sorted(ents))


def test_episode_trace_follows_the_episode():
    """The trace starts at the reset pose, has one row per step, ends at the episode's
    distance, and its straight-route chords add up to that distance."""
    from sim.policies.evaluate import make_env, make_policy, run_episode

    traces: list = []
    res = run_episode(make_env("lab", time_budget_s=10.0), make_policy("straight"), 3, "lab",
                      traces=traces)
    (tr,) = traces
    assert tr.t_s.size == res.steps + 1 and tr.t_s[0] == 0.0 and tr.t_s[-1] == res.time_s
    assert tr.distance_m[-1] == pytest.approx(res.distance_m, rel=1e-12)
    chords = np.hypot(*np.diff(tr.pose_gt[:, :2], axis=0).T).sum()
    assert chords == pytest.approx(res.distance_m, rel=1e-3)
    assert tr.n_reliable[-1] == res.n_reliable and tr.reliable.sum() == res.n_reliable


def test_jobs_play_the_same_episodes_in_the_same_order():
    """`evaluate(jobs=2)`: the episodes of two spawned processes equal one process's, field
    for field (wall time aside), traces included, in the serial order."""
    from dataclasses import asdict

    from sim.policies.evaluate import evaluate

    runs = []
    for jobs in (1, 2):
        traces: list = []
        res = evaluate(["lab"], ["straight", "v"], [5, 6], {"time_budget_s": 3.0},
                       progress=False, traces=traces, repeats=2, jobs=jobs)
        runs.append(([{k: ("nan" if v != v else v) for k, v in asdict(r).items()
                       if k != "wall_s"} for r in res], traces))  # NaN != NaN
    (one, t1), (two, t2) = runs
    assert [(e["policy"], e["seed"], e["repeat"]) for e in one] == [
        (p, s, k) for p in ("straight", "v") for s in (5, 6) for k in (0, 1)]
    assert two == one
    assert [(t.policy, t.seed, t.repeat) for t in t2] == [(t.policy, t.seed, t.repeat)
                                                          for t in t1]
    for a, b in zip(t1, t2):
        np.testing.assert_allclose(b.pose_gt, a.pose_gt, rtol=0, atol=1e-12)


@pytest.mark.parametrize("argv", [["--policies", "teleport"], ["--seeds", "x"],
                                  ["--jobs", "0"],
                                  ["--repeats", "0"], ["--repeats", "101"],
                                  ["--policies", "ppo:/nonexistent/policy.zip"]])
def test_cli_bad_input_is_one_line_exit_2(argv, capsys):
    assert cli_main(["--scenario", "lab", "--budget", "2", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("testbed policies:") and "\n" not in err


def test_planner_uncertainty_counts_a_thin_ellipsoid_as_unresolved():
    """The reliability rule asks every axis's CI95 to be below the threshold: a covariance
    with a small determinant but one long axis (a low tag's height) still has something to
    gain under the per-axis measure, while the log-det measure calls it done."""
    tr = SimpleNamespace(ci_threshold_m=0.5, prior_std_m=2.0)
    std_m = np.array([0.05, 0.05, 0.4])  # CI95: 0.1, 0.1, 0.78 m (z above the threshold)
    thin = np.diag(1.0 / std_m**2)[None]
    small = np.diag(np.full(3, 1.0 / 0.1**2))[None]  # CI95 0.2 m on every axis: reliable
    axes, logdet = InfoPlanner(measure="axes"), InfoPlanner(measure="logdet")
    assert logdet._uncertainty(thin, tr)[0] == 0.0
    u = axes._uncertainty(thin, tr)[0]
    span = np.log(Z95 * 2.0 / 0.5)
    assert u == pytest.approx(np.log(Z95 * 0.4 / 0.5) / span / 3.0)
    assert axes._uncertainty(small, tr)[0] == 0.0
    prior = np.eye(3)[None] / 2.0**2
    assert axes._uncertainty(prior, tr)[0] == pytest.approx(1.0)


@pytest.mark.parametrize(("unheard", "t_s", "last_new_s", "turns"),
                         [(0.8, 90.0, 50.0, True), (0.8, 80.0, 40.0, False),
                          (0.3, 90.0, 50.0, False), (0.8, 90.0, 75.0, False)])
def test_planner_turns_back_once_for_the_other_side_of_the_aisle(unheard, t_s, last_new_s,
                                                                  turns):
    """Antennas on the left: with most of the inventory unheard at half the budget and no new
    tag for `turn_back_quiet_s` (30 s), the planner reverses its aisle axis once (the
    right-hand side comes into view); a way out still bringing new tags goes on."""
    planner = InfoPlanner(turn_back_at=0.5, turn_back_unheard=0.5, turn_back_quiet_s=30.0)
    planner.yaw0, planner._turned, planner._prev = 0.25, False, 3
    planner.free_m = (1.0, 0.4)  # free room left, right of the way out [m]
    planner._set_lanes()
    heard = np.arange(100) >= int(100 * unheard)
    planner._maybe_turn_back(SimpleNamespace(heard=heard & (np.arange(100) > 95)), 10.0, 180.0)
    tr = SimpleNamespace(heard=heard)
    planner._maybe_turn_back(tr, last_new_s, 180.0)  # the last new tag
    planner._maybe_turn_back(tr, t_s, 180.0)
    assert planner.yaw0 == pytest.approx(0.25 - np.pi if turns else 0.25)
    # the lanes of the way back span the room of the other side
    left = 0.4 if turns else 1.0
    assert np.max(planner.cands[:, 1]) == pytest.approx(left)
    if turns:
        planner._maybe_turn_back(tr, t_s + 10.0, 180.0)  # never a second time
        assert planner.yaw0 == pytest.approx(0.25 - np.pi)


def test_planner_headings_fit_the_lateral_room():
    """The widest heading swings the robot by at most the free room on the antennas' side
    over half the path (the V route's rule); without fit_room the configured headings stay.
    Lane candidates span the free room: from half the right-hand room to all the left."""
    from sim.policies.scripted import lateral_free_m

    env = RelockEnv(**LAB)
    _, info = env.reset(seed=0)
    path_m = env.cfg.max_speed_mps * env.cfg.time_budget_s
    free_m = lateral_free_m(env, env.pose0, path_m, +1.0)
    free_right_m = lateral_free_m(env, env.pose0, path_m, -1.0)
    fit, wide = InfoPlanner(lanes=0), InfoPlanner(lanes=0, fit_room=False)
    fit.reset(env, info)
    wide.reset(env, info)
    assert np.max(np.abs(wide.cands[:, 1])) == pytest.approx(np.deg2rad(30.0))
    psi_max = np.arcsin(free_m / (0.5 * path_m))
    assert np.deg2rad(5.0) < psi_max < np.deg2rad(30.0)
    assert np.max(np.abs(fit.cands[:, 1])) == pytest.approx(psi_max)
    assert np.allclose(fit.cands[:, 1] / psi_max, wide.cands[:, 1] / np.deg2rad(30.0))
    lanes = InfoPlanner(lanes=5)
    lanes.reset(env, info)
    assert lanes.psi_max == pytest.approx(psi_max)
    assert np.allclose(lanes.cands[:, 1], np.linspace(-0.5 * free_right_m, free_m, 5))


def test_planner_lane_steering_returns_to_its_line():
    """Lane candidates steer by the lateral offset error, clipped to the widest heading: the
    predicted path converges to the lane's line and then runs along the aisle axis."""
    env = RelockEnv(**LAB)
    _, info = env.reset(seed=0)
    planner = InfoPlanner(lanes=5)
    planner.reset(env, info)
    assert planner._psi_ref(0.0, env.pose0) == pytest.approx(0.0)
    assert planner._psi_ref(5.0, env.pose0) == pytest.approx(planner.psi_max)
    assert planner._psi_ref(-5.0, env.pose0) == pytest.approx(-planner.psi_max)
    tau = np.linspace(4.0, 120.0, 30)
    path = planner._path(env.pose0, env.cfg.max_speed_mps, 0.6, tau)
    lat = np.array([planner._lateral_m(p) for p in path])
    assert np.all(np.diff(lat) > -1e-6)  # no overshoot back and forth
    assert lat[-1] == pytest.approx(0.6, abs=0.05)
    assert abs(planner._psi_ref(0.6, path[-1])) < np.deg2rad(5.0)


@pytest.mark.parametrize(("n_heard_missing", "stands"), [(0, True), (1, False)])
def test_planner_stands_still_once_the_inventory_is_heard_and_nothing_is_in_reach(
        n_heard_missing, stands):
    """Every tag heard, none left in reach to learn about: driving on adds metres and no
    tag, so the planner stops; with one tag of the inventory unheard it drives on at full
    speed along the aisle axis to find it."""
    env = RelockEnv(**LAB)
    obs, info = env.reset(seed=0)
    planner = InfoPlanner()
    planner.reset(env, info)
    tr = env.tracker
    ids = np.asarray(env.tag_ids)[n_heard_missing:]
    far = np.tile([env.pose0[0] + 20.0, env.pose0[1], 1.0], (ids.size, 1))  # out of reach
    bore = np.tile([0.0, 1.0, 0.0], (ids.size, 1))
    tr.add_reads(ids, np.full(ids.size, env.antenna_ids[0]), np.zeros(ids.size),
                 np.zeros(ids.size), np.full(ids.size, 866e6), far, bore)
    assert bool(tr.heard.all()) == stands
    action = planner.act(obs, info)
    if stands:
        assert action.tolist() == [-1.0, 0.0]
    else:
        assert action[0] == pytest.approx(1.0)


def test_planner_path_scale_nuisance_widens_the_range_axis_of_a_one_sided_pass():
    """With the path-scale prior (σ = 0.2) as a nuisance, a one-sided straight pass at
    warehouse-like read correlation (τ = 3000) keeps a range-direction (y) CI95 several
    times the free-space one, the along-path axis (x) nearly unchanged; 150× more
    information (τ = 20) pins the scale down again. σ = 0: the plain position information."""
    planner = InfoPlanner()
    planner.k_rad_m = 36.0
    tag = np.array([1.5, 1.2, 1.0])
    x = np.linspace(0.0, 3.0, 300)
    pos = np.column_stack([x, np.zeros_like(x), np.ones_like(x)])

    def ci(sigma, tau):
        planner.scale_sigma = sigma
        d = tag - pos
        r = np.linalg.norm(d, axis=1)
        info = planner._schur(planner._jac(d, r), np.zeros(len(pos), int), np.zeros(1, int),
                              1, np.ones(len(pos))) / 0.01 / tau
        assert info.shape == ((1, 4, 4) if sigma > 0 else (1, 3, 3))
        info[:, :3, :3] += np.eye(3) / 2.0**2
        if sigma > 0:
            info[:, 3, 3] += 1.0 / sigma**2
        return planner._ci95(planner._pos_info(info))[0]

    free, scaled = ci(0.0, 3000.0), ci(0.2, 3000.0)
    assert scaled[1] > 3.0 * free[1] and scaled[1] > 0.5  # not reliable on y
    assert scaled[0] == pytest.approx(free[0], rel=0.05)
    assert ci(0.2, 20.0)[1] < 0.2


def test_planner_occlusion_blocks_reads_through_a_metal_box_and_leaves_clear_ones():
    """`occlusion=True`: a tag behind a metal shelf board (the segment crosses the box) gets
    read probability 0, where the free-space model gives it a read; a tag in the open aisle
    along the boresight keeps exactly the free-space probability."""
    env = RelockEnv(**ENV_SPECS[WAREHOUSE_ID])
    env.reset(seed=0)
    sc = env.reader.channel.scene
    metal = [b for b in range(sc.box_center.shape[0])
             if sc.materials[sc.box_material[b]] == "metal"
             and sc.box_half[b].max() > 0.3]  # a shelf board, not a post
    assert metal
    box = metal[0]
    centre = sc.box_center[box]
    free, occ = InfoPlanner(), InfoPlanner(occlusion=True)
    for p in (free, occ):
        p.reset(env, {"pose_est": np.asarray(env.pose0, float)})
    a = (centre - np.array([0.0, 0.0, 0.8]))[None, None]  # 0.8 m below the board's centre
    bore = np.array([0.0, 0.0, 1.0])[None, None]  # looking up at it
    behind = centre + np.array([0.0, 0.0, 0.3])  # 0.3 m above it: the board is in between
    p_free, _ = free._p_read(behind[None], a, bore)
    p_occ, _ = occ._p_read(behind[None], a, bore)
    assert p_free[0, 0, 0] > 0.5 and p_occ[0, 0, 0] == 0.0
    a_pos, R = env.mount_poses(np.asarray(env.pose0, float)[None])
    clear = a_pos[0, 0] + 0.5 * R[0, 0][:, 2]  # 0.5 m along antenna 1's boresight, in the aisle
    pf, _ = free._p_read(clear[None], a_pos, R[..., 2])
    po, _ = occ._p_read(clear[None], a_pos, R[..., 2])
    assert pf[0, 0, 0] > 0.5
    np.testing.assert_array_equal(po[0, 0, 0], pf[0, 0, 0])


def test_planner_horizon_caps_at_its_distance_and_a_blocked_start_takes_a_new_axis(
        tmp_path, monkeypatch):
    """At 0.1 m/s (from the scenario's own start, heading into the room's furniture) the
    60 s horizon would be 6 m, longer than any clear line: the planner caps it
    at 1.8 m of driving, turns until the path ahead is clear, takes that heading as its
    aisle axis and drives without a collision (it used to spin in place all episode). At the
    lab env's 0.03 m/s both horizons are 60 s. (The drive is checked on single_v without the
    diffuse clutter: with it the planner, steered by the phases, covers 0.7 m in the 60 s.
    The reader switches port at round ends, the scenario's default: the planner must not
    take the unused 4 × 0.25 s dwell cycle as the time between an antenna's reads, which at
    0.1 m/s predicts every read past the λ/4 unwrapping break and left it at 0.9 m.)

    Pinned to the estimator's numpy arithmetic: what the planner does here turns on the
    last bits of the tracker's solves (the LM's damping scaled by 1 + 1e-12, or the
    compiled kernels' summation order, leaves it at 0.7-0.8 m after 40 steps); so is the
    drive to the antennas it was tuned on, Lab-v1's tilted ones (level: 0.7 m)."""
    import scenarios

    monkeypatch.setenv("RELOCK_BACKEND", "numpy")
    sc = scenarios.load("single_v")
    clean = sc.reader.model_copy(update={"channel": sc.reader.channel.model_copy(
        update={"scatterer_density_m3": 0.0, "tag_coupling_radius_m": 0.0})})
    path = tmp_path / "single_v_clean.toml"
    path.write_text(scenarios.dump_toml(sc.model_copy(update={"reader": clean})))
    lab = InfoPlanner()
    lab_env = RelockEnv(**LAB)
    _, info = lab_env.reset(seed=0)
    lab.reset(lab_env, info)
    assert lab._h_s == 60.0
    env = RelockEnv(scenario=str(path), max_speed_mps=0.1, max_turn_rad_s=0.5,
                    time_budget_s=60.0, antenna_tilts_deg=LAB_V1_TILTS_DEG)
    planner = InfoPlanner()
    obs, info = env.reset(seed=1)
    planner.reset(env, info)
    assert planner._h_s == pytest.approx(18.0)
    yaw_start = planner.yaw0
    for _ in range(40):
        obs, _, term, trunc, info = env.step(planner.act(obs, info))
        assert not info["collided"]
        if term or trunc:
            break
    assert info["distance_m"] > 1.0
    assert planner.yaw0 != yaw_start


def test_paired_table_differences_interval_and_wins_by_seed():
    """planner − v per seed: +1, +2, +3 per metre (mean +2, sd 1, n 3: the 95 % Student-t
    half-width is t(0.975, 2)/√3 = 2.484); planner − straight: 0 on every seed (three ties,
    within TIE_PER_M); a policy without the reference's seeds gets no row."""
    from scipy.stats import t as student_t

    from sim.policies.evaluate import TIE_PER_M, EpisodeResult, paired_table

    def ep(pol, seed, per_m, env="lab"):
        return EpisodeResult(env, pol, seed, 10, 10.0, 1.0, 5, 5, 1, per_m, 0.1, 0.1, 0.1, 1,
                             0, 10, 0.0, 0.0)

    res = [ep("planner", s, 5.0 + s) for s in (1, 2, 3)]
    res += [ep("v", s, 5.0) for s in (1, 2, 3)]
    res += [ep("straight", s, 5.0 + s + 0.5 * TIE_PER_M) for s in (1, 2, 3)]
    res += [ep("s", 9, 1.0)]
    text = paired_table(res, "planner")
    import re

    rows = {}
    for line in text.splitlines()[2:]:
        f = line.split()
        rows[f[1] + "-" + f[3]] = ([float(x) for x in re.findall(r"[+-]\d+\.\d+", line)], f[-1])
    assert set(rows) == {"planner-v", "planner-straight"}
    (mean, lo, hi), wtl = rows["planner-v"]
    half = student_t.ppf(0.975, 2) * 1.0 / np.sqrt(3)
    assert mean == pytest.approx(2.0)
    assert lo == pytest.approx(2.0 - half, abs=0.01) and hi == pytest.approx(2.0 + half, abs=0.01)
    assert wtl == "3/0/0"
    assert rows["planner-straight"][1] == "0/3/0"
    assert paired_table(res, "lawnmower") == ""
    # the interval itself, public for scripts that pool runs: exact, and NaN below n = 2
    from sim.policies.evaluate import paired_interval

    assert paired_interval(np.array([1.0, 2.0, 3.0])) == pytest.approx(
        (2.0, 2.0 - half, 2.0 + half), rel=1e-12)
    m1, lo1, hi1 = paired_interval(np.array([4.0]))
    assert m1 == 4.0 and np.isnan(lo1) and np.isnan(hi1)
    # repeats: a seed's value is its mean over the repeats both played (seed 1: planner −
    # v = +1 and +3 → +2; seed 2: +2 and +4 → +3; seed 3 only repeat 0: +3); v's extra
    # repeat 2 of seed 1 has no planner episode and is left out
    from dataclasses import replace

    rep = [replace(ep("planner", 1, 8.0), repeat=1), replace(ep("planner", 2, 9.0), repeat=1),
           replace(ep("v", 1, 5.0), repeat=1), replace(ep("v", 2, 5.0), repeat=1),
           replace(ep("v", 1, -50.0), repeat=2)]
    f = paired_table([r for r in res if r.policy in ("planner", "v")] + rep, "planner")
    (line,) = f.splitlines()[2:]
    assert line.split()[4] == "3" and float(line.split()[5]) == pytest.approx(8.0 / 3.0, abs=0.01)


def test_repeats_replay_the_seeds_layout_under_other_noise(tmp_path):
    """`--repeats 3` on procgen-v4: repeat 0 is the seed's own episode; repeats 1 and 2 keep
    its layout (the same tags, the same places) under other noise (other reads); on a
    scenario env (lab) the seed picks only the noise, so repeats are other noise too."""
    from sim.outputs.recording import recorded_entities
    from sim.policies.evaluate import make_env, make_policy, repeat_seed, run_episode

    seeds = [repeat_seed(s, k) for s in range(50) for k in range(4)]
    assert len(set(seeds)) == len(seeds) and all(0 <= x < 2**32 for x in seeds)
    assert [repeat_seed(7, 0), repeat_seed(7, 1)] == [7, repeat_seed(7, 1)]

    out = tmp_path / "rep"
    assert cli_main(["--scenario", "procgen-v4", "--seeds", "2000", "--policies", "straight",
                     "--repeats", "3", "--budget", "10", "--fidelity", "fast",
                     "--out", str(out)]) == 0
    data = json.loads((out / "policies.json").read_text())
    assert data["repeats"] == 3
    eps = {e["repeat"]: e for e in data["episodes"]}
    assert sorted(eps) == [0, 1, 2] and {e["seed"] for e in eps.values()} == {2000}
    own = run_episode(make_env("procgen-v4", fidelity="fast", time_budget_s=10.0),
                      make_policy("straight"), 2000)
    assert (eps[0]["reads"], eps[0]["n_heard"]) == (own.reads, own.n_heard)
    assert len({e["n_tags"] for e in eps.values()}) == 1
    assert len({e["reads"] for e in eps.values()}) == 3
    ents = recorded_entities(out / "policies.rrd")
    assert {"/procgen-v4/straight/seed2000/path",
            "/procgen-v4/straight/seed2000/repeat2/path"} <= ents

    traces: list = []
    env = make_env("procgen-v4", fidelity="fast", time_budget_s=3.0)
    for k in (0, 1):
        run_episode(env, make_policy("straight"), 2000, traces=traces, repeat=k)
    run_episode(env, make_policy("straight"), repeat_seed(2000, 1), traces=traces)
    assert np.array_equal(traces[0].true_pos_m, traces[1].true_pos_m)
    assert traces[2].true_pos_m.shape != traces[0].true_pos_m.shape or \
        not np.array_equal(traces[2].true_pos_m, traces[0].true_pos_m)
    lab = make_env("lab", time_budget_s=3.0)
    a, b = (run_episode(lab, make_policy("straight"), 5, repeat=k) for k in (0, 1))
    assert a.n_tags == b.n_tags and a.reads != b.reads and b.repeat == 1


def test_planner_predicts_reads_only_from_the_antennas_in_the_port_cycle():
    """`real_sbh_s` cycles antennas 1 and 2 of four: the planner's expected information is
    exactly what an env exposing only those two antennas gives (it used to count reads from
    antennas 3 and 4, whose height baseline made far lanes look as good as near ones)."""
    env = RelockEnv(**{**LAB, "scenario": "real_sbh_s"})
    _, info = env.reset(seed=0)
    planner = InfoPlanner()
    planner.reset(env, info)
    assert planner.ports.tolist() == [0, 1]
    tags = np.array([0, 1])
    guess = np.array([[4.0, 3.48, 0.3], [4.5, 3.48, 0.5]])
    poses = np.column_stack([np.linspace(3.0, 5.0, 15), np.full(15, 2.6), np.zeros(15)])
    s2 = np.full(2, 0.02)
    got = planner._predicted_info(tags, guess, poses, 100.0, s2, guess)

    class TwoAntennas:
        def __init__(self, env):
            self.__dict__.update(env.__dict__)
            self._full = env

        def mount_poses(self, p):
            a, R = self._full.mount_poses(p)
            return a[:, :2], R[:, :2]

    ref = InfoPlanner()
    ref.reset(env, info)
    ref.env, ref.ports = TwoAntennas(env), None
    np.testing.assert_allclose(got, ref._predicted_info(tags, guess, poses, 100.0, s2, guess),
                               rtol=1e-12)
    planner.ports = None
    assert not np.allclose(planner._predicted_info(tags, guess, poses, 100.0, s2, guess), got)


@pytest.mark.parametrize("builtin", ["single_v", "warehouse"])
def test_a_scenario_file_gets_the_registered_envs_robot_settings_and_its_own_start(
        tmp_path, builtin):
    """`testbed policies --scenario FILE.toml`: a copy of a built-in runs at the registered
    env's budget, speed and turn rate (`EnvConfig`'s defaults, which every registered id
    keeps), from the start of its own route; a relock id of another version is refused."""
    import scenarios
    from sim.policies.evaluate import PolicyError, make_env

    path = tmp_path / f"my_{builtin}.toml"
    path.write_text((scenarios.loader.BUILTIN_DIR / f"{builtin}.toml").read_text())
    env = make_env(str(path))
    from sim.envs.config import EnvConfig

    registered = EnvConfig(**ENV_SPECS[WAREHOUSE_ID if builtin == "warehouse" else LAB_ID])
    for k in ("time_budget_s", "max_speed_mps", "max_turn_rad_s"):
        assert getattr(env.cfg, k) == getattr(registered, k)
    np.testing.assert_array_equal(env.pose0, RelockEnv(scenario=str(path)).pose0)
    assert make_env(str(path), time_budget_s=7.0).cfg.time_budget_s == 7.0
    with pytest.raises(PolicyError, match="relock/Lab-v1"):
        make_env("relock/Lab-v0")


@pytest.mark.slow
def test_aliases_keep_their_ids_port_timing_and_a_builtin_name_its_own_reader():
    """`lab` and `lab-v2` play the fixed port dwells their ids were registered with, `lab-v3`
    the scenario's round-end switching; a built-in scenario name takes `relock/Lab-v1`'s
    start pose and reward but its own reader, not the ids' pins."""
    from sim.envs import (
        LAB_V2_ID,
        LAB_V3_ID,
        LAB_V4_ID,
        PROCGEN_V3_ID,
        WAREHOUSE_V3_ID,
        WAREHOUSE_V4_ID,
    )
    from sim.policies.env_factory import ENV_ALIASES, make_env

    assert [ENV_ALIASES[a] for a in ("lab-v2", "lab-v3", "warehouse-v3", "procgen-v3",
                                     "lab-v4", "warehouse-v4")] == [
        LAB_V2_ID, LAB_V3_ID, WAREHOUSE_V3_ID, PROCGEN_V3_ID, LAB_V4_ID, WAREHOUSE_V4_ID]
    for alias, mode, radius_m in (("lab", "dwell", 0.0), ("lab-v2", "dwell", 0.0),
                                  ("lab-v3", "round_end", 0.0), ("lab-v4", "round_end", 1.0)):
        reader = make_env(alias).reader_cfg
        assert reader.port_switch == mode, alias
        assert reader.channel.tag_coupling_radius_m == radius_m, alias
    own = make_env("single_s")
    assert own.cfg.port_switch is None and own.reader_cfg.port_switch == "round_end"
    assert own.cfg.reward_version == 1
    np.testing.assert_array_equal(own.pose0, make_env("lab").pose0)


def _one_aisle(tmp_path, standoff_m: float) -> tuple[str, float]:
    """(scenario file, the left face's y [m]) of a one-aisle layout along +x: two rows of
    three 2 m racks, the start `standoff_m` right of the left row's face, no clutter."""
    from scenarios import procgen

    p = procgen.ProcgenParams(
        aisles=(1, 1), aisle_width_m=(2.6, 2.6), headings_deg=(0,), start_yaw_jitter_deg=0.0,
        racks_per_row=(3, 3), rack_length_m=(2.0, 2.0), rack_gap_prob=0.0,
        row_offset_m=(0.0, 0.0), clutter=(0, 0), outer_row_prob=1.0, empty_rack_prob=0.0,
        tagged_rack_prob=1.0, standoff_m=(standoff_m, standoff_m), start_before_m=(0.0, 0.0))
    sc = procgen.layout(3, p)
    left = [r for r in sc.space.racks if r.name.startswith("r1")]
    face_y = min(r.center_m[1] - r.depth_m / 2 for r in left)
    assert face_y - sc.route.start_m[1] == pytest.approx(standoff_m, abs=1e-3)
    path = tmp_path / "aisle.toml"
    path.write_text(procgen.toml_text(sc, p), encoding="utf-8")
    return str(path), face_y


@pytest.mark.slow
def test_face_policy_drives_into_the_lane_beside_the_left_face(tmp_path):
    """From 1.6 m off the left face, `face` moves into the lane 0.40 m (footprint) clear of
    it, from the lidar alone, and keeps it along the row: no collision, the whole drive at
    about full speed; the same seed gives the same episode."""
    from sim.policies.evaluate import make_env
    from sim.policies.scripted import FaceFollow

    path, face_y = _one_aisle(tmp_path, 1.6)

    def run() -> np.ndarray:
        env = make_env(path, time_budget_s=120.0)
        pol = FaceFollow()
        obs, info = env.reset(seed=4)
        pol.reset(env, info)
        poses = [info["pose_gt"]]
        while True:
            obs, _, term, trunc, info = env.step(pol.act(obs, info))
            poses.append(info["pose_gt"])
            assert not info["collided"]
            if term or trunc:
                break
        assert trunc and info["distance_m"] > 0.85 * 0.03 * 120.0
        return np.array(poses)

    poses = run()
    gap = face_y - poses[:, 1]  # the robot's centre to the face [m]
    want = 0.3 + 0.40  # footprint radius + clearance
    assert gap[0] == pytest.approx(1.6, abs=1e-3)  # positions rounded to 0.1 mm
    assert gap[-1] == pytest.approx(want, abs=0.08)  # in the lane
    assert gap.min() > want - 0.1  # never closer than the lane (less a little overshoot)
    assert np.all(np.diff(poses[:, 0]) > -1e-9)  # along the aisle, never back
    np.testing.assert_array_equal(run(), poses)
