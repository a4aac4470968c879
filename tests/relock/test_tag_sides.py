"""A known side per tag and antenna (``locate(tag_side={tag: {antenna: side}})``, the paper's
known half-space): exact on noise-free reads, the exact mirror with the wrong sides, the
tilt rule where the mapping is silent, one clear error for a bad mapping."""

from __future__ import annotations

import numpy as np
import pytest

import relock
from relock import LocateError, synth

#: antenna 1 at 0.63 m, antenna 2 at 1.07 m, both tilted 20 deg up (the tilt rule: every tag
#: above both); tag A at 0.9 m lies above antenna 1 and below antenna 2, tag B below both
HEIGHTS_M = {"1": 0.63, "2": 1.07}
TAGS = np.array([[1.2, 1.1, 0.90], [1.8, 1.3, 0.35]])
TRUE = {"A": {"1": "above", "2": "below"}, "B": "below"}
WRONG = {"A": {"1": "below", "2": "above"}, "B": "above"}


def _table() -> relock.ReadTable:
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tabs = []
    for a, h in HEIGHTS_M.items():
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(20.0))
        tabs.append(synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(4),
                                         sigma_rad=0.0, antenna_id=a, tag_ids=["A", "B"]))
    return synth.concat(tabs)


def _per_antenna(est: relock.EstimateTable) -> dict[tuple[str, str], np.ndarray]:
    return {(str(t), str(a)): np.array([x, y, z]) for t, a, x, y, z in
            zip(est.tag, est.antenna, est.x, est.y, est.z, strict=True) if a != "fused"}


def _truth(tag: str) -> np.ndarray:
    return TAGS[0] if tag == "A" else TAGS[1]


def _mirror(tag: str, ant: str) -> np.ndarray:
    p = _truth(tag).copy()
    p[2] = 2.0 * HEIGHTS_M[ant] - p[2]
    return p


def test_paper_method_true_sides_exact_wrong_sides_the_mirror():
    """Noise-free: the paper's method with each (tag, antenna) side from the truth puts
    every per-antenna row on the tag; with every side swapped, on its mirror about that
    antenna's height; the tilt rule (no mapping) mirrors the three rows below an antenna."""
    tb = _table()
    known = _per_antenna(relock.locate(tb, method="paper", tag_side=TRUE))
    assert len(known) == 4
    for (t, _a), p in known.items():
        assert np.abs(p - _truth(t)).max() < 1e-3, (t, _a, p)
    for (t, a), p in _per_antenna(relock.locate(tb, method="paper", tag_side=WRONG)).items():
        assert np.abs(p - _mirror(t, a)).max() < 1e-3, (t, a, p)
    tilt = _per_antenna(relock.locate(tb, method="paper"))
    assert np.abs(tilt["A", "1"] - _truth("A")).max() < 1e-3
    for t, a in (("A", "2"), ("B", "1"), ("B", "2")):
        assert np.abs(tilt[t, a] - _mirror(t, a)).max() < 1e-3, (t, a, tilt[t, a])


def test_mapping_is_per_pair_and_silent_pairs_keep_the_tilt_rule():
    """A tag the mapping does not name, or an antenna a tag's mapping does not name, keeps
    the tilt rule: naming only (B, 1) fixes that row alone. The fused k-means row of the
    true sides is exact too, and the same mapping works for "ours" per-antenna fits."""
    tb = _table()
    rows = _per_antenna(relock.locate(tb, method="paper", tag_side={"B": {"1": "below"}}))
    assert np.abs(rows["B", "1"] - _truth("B")).max() < 1e-3
    assert np.abs(rows["B", "2"] - _mirror("B", "2")).max() < 1e-3
    assert np.abs(rows["A", "2"] - _mirror("A", "2")).max() < 1e-3
    est = relock.locate(tb, method="paper", tag_side=TRUE)
    f = np.asarray(est.antenna) == "fused"
    fused = np.stack([est.x, est.y, est.z], 1)[f]
    assert np.abs(fused - TAGS).max() < 1e-3, fused - TAGS
    ours = relock.locate(tb, fuse="kmeans", tag_side=TRUE)
    for (t, a), p in _per_antenna(ours).items():
        assert np.abs(p - _truth(t)).max() < 1e-3, (t, a, p)
        assert ours.status[(ours.tag == t) & (ours.antenna == a)][0] != "z_side_assumed"


@pytest.mark.parametrize(("sides", "kw", "match"), [
    ({"C": "below"}, {}, "tag 'C' is not in the read table"),
    ({"A": {"3": "below"}}, {}, "antenna '3' is not in the read table"),
    ({"A": "left"}, {}, r"tag_side\['A'\]='left'"),
    ({"A": {"1": 1.0}}, {}, r"tag_side\['A'\]\['1'\]=1.0"),
    ({"A": "below"}, {"fuse": "joint"}, "per-antenna"),
    ({"A": "below"}, {"method": "ours"}, "per-antenna"),   # ours fuses jointly by default
])
def test_bad_side_mappings_raise_one_clear_value_error(sides, kw, match):
    kw = {"method": "paper", **kw}
    with pytest.raises(ValueError, match=match) as exc:
        relock.locate(_table(), tag_side=sides, **kw)
    assert isinstance(exc.value, LocateError) and "\n" not in str(exc.value)



def test_every_tag_named_below_is_tag_side_below():
    """Noisy reads: a mapping that names every tag "below" gives the per-antenna rows of
    ``tag_side="below"`` (the same start, the same half-space rule), to rounding."""
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tabs = []
    for a, h in HEIGHTS_M.items():
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(20.0))
        tabs.append(synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(9),
                                         sigma_rad=0.1, antenna_id=a, tag_ids=["A", "B"]))
    tb = synth.concat(tabs)
    one = relock.locate(tb, method="paper", fuse="none", tag_side="below")
    per = relock.locate(tb, method="paper", fuse="none", tag_side={"A": "below", "B": "below"})
    for f in ("x", "y", "z", "ci_x", "ci_y", "ci_z"):
        np.testing.assert_allclose(getattr(per, f), getattr(one, f), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(per.status, one.status)
