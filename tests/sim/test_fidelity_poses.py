"""The pose-track check of the fidelity study on a synthetic two-antenna drive whose antenna
"1" file carries a lateral pose step that antenna "2"'s does not: the offsets show the step,
antenna 1 re-tracked on antenna 2's poses recovers its true positions exactly, and the phase
follows the true poses."""

import numpy as np
import pytest

from relock.datasets import missing_reason, real_data_root
from relock.io import ReadTable
from relock.primitives import C0_M_S
from sim.studies.fidelity_poses import (
    drive_offsets,
    lateral_wiggle_m,
    path_offsets_m,
    phase_rms_to_truth,
    retracked,
)

F_HZ = 866e6
K = 4 * np.pi * F_HZ / C0_M_S
TAGS = {"a": np.array([0.4, 0.7, 0.3]), "b": np.array([1.1, 0.65, 0.5])}
MOUNT = {"1": np.array([0.0, 0.0, 0.63]), "2": np.array([0.07, -0.1, 1.07])}
STEP_M = 0.03


def _drive(step_m: float = STEP_M) -> tuple[ReadTable, dict[str, np.ndarray]]:
    """The robot drives along +x at 2 cm/s (boresight +y, to its left); antenna 1's logged
    positions are STEP_M too far left between 40 and 60 s; reads every 0.1 s per tag;
    returns the table and antenna 1's true positions per tag."""
    t = np.arange(0.0, 90.0, 0.1)
    base = np.stack([-0.3 + 0.02 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    rows: dict[str, list[np.ndarray]] = {f: [] for f in ("tag", "ant", "t", "ph", "pos")}
    true_1: dict[str, np.ndarray] = {}
    for a, mount in MOUNT.items():
        true = base + mount
        logged = true.copy()
        if a == "1":
            logged[(t >= 40) & (t < 60), 1] += step_m
        for tg, p in TAGS.items():
            rows["tag"].append(np.full(t.size, tg))
            rows["ant"].append(np.full(t.size, a))
            rows["t"].append(t + (0.003 if a == "2" else 0.0))  # the two ports interleave
            rows["ph"].append((K * np.linalg.norm(true - p, axis=1) + 0.5) % (2 * np.pi))
            rows["pos"].append(logged)
            if a == "1":
                true_1[tg] = true
    n = sum(x.size for x in rows["t"])
    table = ReadTable(tag=np.concatenate(rows["tag"]), antenna=np.concatenate(rows["ant"]),
                      t_s=np.concatenate(rows["t"]), phase_rad=np.concatenate(rows["ph"]),
                      freq_hz=np.full(n, F_HZ), antenna_pos_m=np.concatenate(rows["pos"]),
                      boresight=np.tile([0.0, 1.0, 0.0], (n, 1)))
    return table, true_1


def test_offsets_show_a_pose_step_one_file_has():
    table, _ = _drive()
    off = drive_offsets(table, "1", "2")
    # b − a in a's frame: 10 cm to the right, 7 cm ahead; the step moves a 3 cm left
    assert off.left_spread_m == pytest.approx(STEP_M, abs=2e-3)
    assert np.median(off.left_m) == pytest.approx(-0.1, abs=1e-3)
    np.testing.assert_allclose(off.forward_m, 0.07, atol=1e-3)
    rigid = drive_offsets(_drive(step_m=0.0)[0], "1", "2")
    assert rigid.left_spread_m < 1e-3


def test_retracked_antenna_gets_its_true_positions_and_the_phase_follows_them():
    table, true_1 = _drive()
    fixed = retracked(table, "1", "2")
    tag = np.asarray(fixed.tag).astype(str)
    ant = np.asarray(fixed.antenna).astype(str)
    for tg, true in true_1.items():
        m = (tag == tg) & (ant == "1")
        # antenna 2's reads start 3 ms later: antenna 1's first read falls outside and goes
        assert m.sum() == true.shape[0] - 1
        np.testing.assert_allclose(fixed.antenna_pos_m[m], true[1:], atol=2e-4)
    b1 = fixed.boresight[ant == "1"]
    np.testing.assert_allclose(b1, np.broadcast_to([0.0, 1.0, 0.0], b1.shape), atol=1e-12)
    logged = phase_rms_to_truth(table, TAGS, "1")
    on_2 = phase_rms_to_truth(fixed, TAGS, "1")
    for tg in TAGS:
        # 3 cm across for 20 of 90 s, seen at ~30–60° off the path's normal: ≳ 0.2 rad rms
        assert logged[tg] > 0.2
        assert on_2[tg] < 0.01
    # antenna 2's own reads are untouched
    np.testing.assert_array_equal(fixed.antenna_pos_m[ant == "2"],
                                  table.antenna_pos_m[np.asarray(table.antenna) == "2"])


def test_wiggle_and_path_offsets_of_a_straight_track():
    table, _ = _drive(step_m=0.0)
    # a straight logged track: no wiggle; a 3 cm step for 20 of 90 s: std 1.25 cm about a
    # quadratic (the step's own std, sqrt(p (1 − p)) × 3 cm with p = 2/9, less the fit's)
    assert max(lateral_wiggle_m(table, TAGS, "1").values()) < 1e-9
    stepped = lateral_wiggle_m(_drive()[0], TAGS, "1")
    assert all(0.008 < v < STEP_M * np.sqrt(2 / 9 * 7 / 9) + 1e-9 for v in stepped.values())
    # antenna 1 drives along y = 0: a point's offset is its y; the mirror about the path's
    # vertical plane is on the other side, one on the circle above the path has 0
    pts = {"a": TAGS["a"], "b": np.array([1.1, 0.0, 1.3])}
    off = path_offsets_m(table, pts, TAGS, "1")
    assert off["a"] == pytest.approx(0.7, abs=1e-9) and off["b"] == pytest.approx(0.0, abs=1e-9)
    neg = path_offsets_m(table, {"a": TAGS["a"] * [1, -1, 1]}, TAGS, "1")
    assert neg["a"] == pytest.approx(-0.7, abs=1e-9)


REAL_ROOT = real_data_root()


@pytest.mark.skipif(REAL_ROOT is None or not (REAL_ROOT / "SBH_straight").is_dir(),
                    reason=missing_reason())
@pytest.mark.slow
def test_real_straight_drive_antenna_1_carries_a_pose_error_antenna_2_does_not():
    """SBH_straight's antennas 1 and 2 are one drive on one mast, yet their logged lateral
    offset moves by ≈ 3 cm (p5–p95); the phase of antenna 1 follows antenna 2's track
    better than its own, and not the other way round (docs/fidelity.md)."""
    from relock.datasets import load_dataset

    assert REAL_ROOT is not None
    real, truth = load_dataset(REAL_ROOT / "SBH_straight")
    off = drive_offsets(real, "1", "2")
    p5, p95 = np.percentile(off.left_m, [5, 95])
    assert 0.025 < p95 - p5 < 0.045
    for a, b, want in (("1", "2", True), ("2", "1", False)):
        own = phase_rms_to_truth(real, truth, a)
        other = phase_rms_to_truth(retracked(real, a, b), truth, a)
        lower = sum(other[t] < own[t] for t in own)
        assert (lower >= 8) if want else (lower <= 3), (a, lower)
