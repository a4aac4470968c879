"""``python -m relock``: locate, demo, and one-line errors with exit code 2 for bad files."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import TAGS

from relock import synth
from relock.cli import main
from relock.io import READ_COLUMNS, read_estimates, write_read_table


def test_locate_writes_estimates(tmp_path, s_aperture, capsys):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.1)
    write_read_table(tmp_path / "reads.parquet", tb)
    for fuse in ("none", "kmeans", "joint"):     # the paper's plain CI: every row reliable
        out = tmp_path / f"est_{fuse}.csv"
        rc = main(["locate", str(tmp_path / "reads.parquet"), "--out", str(out), "--fuse", fuse,
                   "--ci-threshold", "0.5", "--method", "paper"])
        assert rc == 0
        est = read_estimates(out)
        assert len(est) == len(TAGS) * (1 if fuse == "none" else 2)
        assert (est.status == "ok").all() and est.reliable.all()
    assert "reliable" in capsys.readouterr().out
    # ours (the default): one antenna height, no side given: the z CI reaches the mirror,
    # and the output says so (a count per status and a hint)
    out = tmp_path / "est_ours.csv"
    assert main(["locate", str(tmp_path / "reads.parquet"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "status, per-antenna:" in text and "status, fused:" in text
    est = read_estimates(out)
    assert len(est) == 2 * len(TAGS) and not est.reliable[est.antenna != "fused"].any()


@pytest.mark.parametrize("content,needle", [
    ("tag,antenna,t\nA,1,0\n", "missing column"),
    (",".join(READ_COLUMNS) + "\nA,1,0,nan,866e6,0,0,0,0,1,0\n", "'phase' is nan"),
    (",".join(READ_COLUMNS) + "\nA,1,0,1,866,0,0,0,0,1,0\n", "MHz"),
    (",".join(READ_COLUMNS) + "\nA,1,x,1,866e6,0,0,0,0,1,0\n", "'t' is 'x'"),
    (",".join(READ_COLUMNS) + "\nA,1,1,1,866e6,0,0,0,0,1,0\nA,1,0,1,866e6,0,0,0,0,1,0\n",
     "backwards"),
])
def test_bad_file_one_line_exit_2_no_traceback(tmp_path, content, needle):
    p = tmp_path / "reads.csv"
    p.write_text(content)
    r = subprocess.run([sys.executable, "-m", "relock", "locate", str(p), "--out",
                        str(tmp_path / "e.csv")], capture_output=True, text=True)
    assert r.returncode == 2
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "e.csv").exists()


def test_missing_file_and_bad_args_exit_2(tmp_path, capsys):
    assert main(["locate", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "e.csv")]) == 2
    assert "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ei:
        main(["locate", "x.csv", "--out", "e.csv", "--fuse", "bogus"])
    assert ei.value.code == 2


def test_demo_runs_and_is_deterministic(capsys):
    assert main(["demo", "--seed", "3", "--tags", "4"]) == 0
    a = capsys.readouterr().out
    assert main(["demo", "--seed", "3", "--tags", "4"]) == 0
    b = capsys.readouterr().out
    assert "summary: 4/4 tags reliable" in a
    strip = [ln.split("localised in")[0] for ln in (a, b)]
    assert strip[0] == strip[1]


def test_import_command_round_trip(tmp_path, capsys):
    from test_importer import _write

    _write(tmp_path)
    out = tmp_path / "reads.csv"
    rc = main(["import", str(tmp_path / "log.csv"), "--trajectory", str(tmp_path / "traj.tum"),
               "--mounts", str(tmp_path / "mounts.json"), "--out", str(out),
               "--channel-plan", "fcc"])
    assert rc == 0 and "400 reads" in capsys.readouterr().out
    assert main(["locate", str(out), "--out", str(tmp_path / "est.parquet"),
                 "--fuse", "none"]) == 0
    assert read_estimates(tmp_path / "est.parquet").status.tolist() == ["ok"]
    rc = main(["import", str(tmp_path / "log.csv"), "--trajectory", str(tmp_path / "nope.tum"),
               "--mounts", str(tmp_path / "mounts.json"), "--out", str(out),
               "--channel-plan", "fcc"])
    assert rc == 2 and "not found" in capsys.readouterr().err


def test_path_scale_prior_only_widens_the_calibrated_ci(tmp_path, s_aperture, capsys):
    """--path-scale-sigma adds a positive semi-definite term: no CI95 gets narrower, the
    estimates do not move; with the plain CI it is refused on one line (exit 2)."""
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(3), sigma_rad=0.1)
    write_read_table(tmp_path / "reads.csv", tb)
    est = {}
    for sig in ("0", "0.2"):
        out = tmp_path / f"est_{sig}.csv"
        assert main(["locate", str(tmp_path / "reads.csv"), "--out", str(out),
                     "--ci-method", "calibrated", "--path-scale-sigma", sig]) == 0
        est[sig] = read_estimates(out)
    a, b = est["0"], est["0.2"]
    np.testing.assert_allclose(np.c_[a.x, a.y, a.z], np.c_[b.x, b.y, b.z], atol=1e-12)
    ca, cb = np.c_[a.ci_x, a.ci_y, a.ci_z], np.c_[b.ci_x, b.ci_y, b.ci_z]
    assert np.all(cb >= ca * (1 - 1e-9)) and np.any(cb > ca * (1 + 1e-4))
    capsys.readouterr()
    assert main(["locate", str(tmp_path / "reads.csv"), "--out", str(tmp_path / "e.csv"),
                 "--path-scale-sigma", "0.2", "--method", "paper"]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs the calibrated CI" in err and "\n" not in err


def test_turn_sector_flag_keeps_exact_recovery_and_costs_information(tmp_path, s_aperture,
                                                                     capsys):
    """--turn-sector-deg 30 (the default) on an S path (heading swings +-40 deg) against 360
    (one offset per track): noise-free reads are still recovered to < 1 mm (a new offset per
    sector loses no consistency); with noise the extra offsets widen the CIs; a width
    outside (0, 360] is refused on one line (exit 2)."""
    pos, bore = s_aperture
    clean = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(4), sigma_rad=0.0)
    noisy = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(4), sigma_rad=0.1)
    ci = {}
    for name, tb in (("clean", clean), ("noisy", noisy)):
        write_read_table(tmp_path / f"{name}.csv", tb)
        for sector in ("360", None):
            out = tmp_path / f"est_{name}_{sector}.csv"
            extra = [] if sector is None else ["--turn-sector-deg", sector]
            assert main(["locate", str(tmp_path / f"{name}.csv"), "--out", str(out)]
                        + extra) == 0
            est = read_estimates(out)
            f = est.antenna == "fused"
            truth = TAGS[[int(t[1:]) for t in est.tag[f]]]  # simulate_reads names tags T000..
            if name == "clean":
                err = np.linalg.norm(np.c_[est.x, est.y, est.z][f] - truth, axis=1)
                assert err.max() < 1e-3, (sector, err)
            ci[name, sector] = np.c_[est.ci_x, est.ci_y, est.ci_z][f]
    assert np.mean(ci["noisy", None]) > 1.05 * np.mean(ci["noisy", "360"])
    capsys.readouterr()
    assert main(["locate", str(tmp_path / "clean.csv"), "--out", str(tmp_path / "e.csv"),
                 "--turn-sector-deg", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--turn-sector-deg" in err and "\n" not in err


def test_locate_refuses_no_reads_and_an_infinite_threshold(tmp_path, s_aperture, capsys):
    p = tmp_path / "reads.csv"
    p.write_text(",".join(READ_COLUMNS) + "\n")
    assert main(["locate", str(p), "--out", str(tmp_path / "e.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"relock: {p}: no reads (a header only); allowed: at least one read"
    assert not (tmp_path / "e.csv").exists()
    pos, bore = s_aperture
    write_read_table(p, synth.simulate_reads(TAGS[:1], pos, bore, rng=np.random.default_rng(0)))
    assert main(["locate", str(p), "--out", str(tmp_path / "e.csv"), "--ci-threshold",
                 "inf"]) == 2    # an infinite CI would count as reliable
    assert "ci_threshold_m=inf; allowed: a finite number > 0" in capsys.readouterr().err
