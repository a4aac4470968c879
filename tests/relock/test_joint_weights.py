"""The joint fit's per-antenna weights (``JointConfig.track_weights``), through ``locate``."""

import dataclasses

import numpy as np
import pytest

import relock
from relock import synth
from relock.config import JointConfig, LocateConfig, LocateError
from relock.primitives import C0_M_S, TWO_PI

HEIGHTS_M = (0.6, 1.0, 1.4, 1.8)
N_READS = 300


def _scene(seed: int, bias_m: float, sigma_rad: float, n_tags: int = 8):
    """Tags (T, 3) [m] and reads of four antennas (heights 0.6-1.8 m, facing left) on a
    3 m S path; antenna 3's phase carries a smooth range bias of amplitude ``bias_m`` (a
    sine of 0.8 m period along the path, its own phase per tag)."""
    rng = np.random.default_rng(seed)
    base, hd = synth.s_path(N_READS, 3.0, 0.3, 1.0)
    tags = np.column_stack([rng.uniform(0.8, 2.2, n_tags), rng.uniform(0.8, 1.2, n_tags),
                            rng.uniform(0.5, 1.9, n_tags)])
    phase0 = rng.uniform(0.0, TWO_PI, n_tags)
    tables = []
    for j, h in enumerate(HEIGHTS_M):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(0.0))
        tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=sigma_rad,
                                  antenna_id=str(j + 1), t_s=np.arange(N_READS) * 0.02)
        if j == 2 and bias_m:
            sample = np.arange(tb.tag.size) % N_READS       # every tag read at every sample
            tag_i = np.searchsorted(np.unique(tb.tag), tb.tag)
            k = 4.0 * np.pi * tb.freq_hz / C0_M_S
            bias = bias_m * np.sin(TWO_PI * base[sample, 0] / 0.8 + phase0[tag_i])
            tb = dataclasses.replace(tb, phase_rad=(tb.phase_rad + k * bias) % TWO_PI)
        tables.append(tb)
    return tags, synth.concat(tables)


def _locate(table, weights: str):
    cfg = LocateConfig()
    cfg = dataclasses.replace(cfg, joint=dataclasses.replace(cfg.joint, track_weights=weights))
    est = relock.locate(table, config=cfg)
    f = est.antenna == "fused"
    o = np.argsort(est.tag[f])
    p = np.column_stack([est.x[f], est.y[f], est.z[f]])[o]
    ci = np.column_stack([est.ci_x[f], est.ci_y[f], est.ci_z[f]])[o]
    return p, ci, est.reliable[f][o]


@pytest.mark.slow
@pytest.mark.parametrize("weights", ["none", "variance", "info"])
def test_noise_free_joint_fit_is_exact_with_any_weights(weights):
    """No noise: every antenna's residuals are at the floor, the weights equal, and the
    weighted joint fit lands on the tags."""
    tags, table = _scene(0, 0.0, 0.0)
    p, _, rel = _locate(table, weights)
    np.testing.assert_allclose(p, tags, atol=1e-5)
    assert rel.all()


@pytest.mark.slow
def test_weights_shrink_the_error_a_smoothly_biased_antenna_causes():
    """One antenna of four with a smooth range bias (4 cm amplitude, larger than its noise):
    down-weighting it by its own residual level at the joint fit cuts the fused error
    (measured 0.8-1.4 cm mean unweighted, 0.35-0.45 cm weighted on these seeds), and the
    weighted CI still covers the tags."""
    errs = {"none": [], "info": []}
    covered = []
    for seed in range(3):
        tags, table = _scene(seed, 0.04, 0.1)
        for w in errs:
            p, ci, rel = _locate(table, w)
            errs[w].append(np.linalg.norm(p - tags, axis=1))
            if w == "info":
                assert rel.all()
                covered.append(np.all(np.abs(p - tags) <= ci, axis=1))
    e_none, e_info = (np.concatenate(errs[w]) for w in ("none", "info"))
    assert np.mean(e_info) < 0.6 * np.mean(e_none)
    assert np.mean(np.concatenate(covered)) >= 0.9


def test_joint_weight_settings_are_checked():
    with pytest.raises(LocateError, match="track_weights"):
        JointConfig(track_weights="magic")
    with pytest.raises(LocateError, match="weight_unit"):
        JointConfig(weight_unit="tag")
    with pytest.raises(LocateError, match="weight_iter"):
        JointConfig(weight_iter=0)
    with pytest.raises(LocateError, match="weight_floor_rad"):
        JointConfig(weight_floor_rad=0.0)
