"""The example files of docs/real-logs.md (``docs/examples/``) do what the page says: the two
logs import to the same read table, the mounts are what the documented command writes, and
the reads localise the tags of ``truth.csv``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from relock import locate
from relock.cli import main
from relock.io import read_read_table

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
PAGE = EXAMPLES.parent / "real-logs.md"


def _import(tmp_path: Path, log: str, *extra: str) -> Path:
    out = tmp_path / f"{Path(log).stem}_reads.csv"
    assert main(["import", str(EXAMPLES / log), "--trajectory", str(EXAMPLES / "base.tum"),
                 "--mounts", str(EXAMPLES / "mounts.json"), "--out", str(out), *extra]) == 0
    return out


def test_both_example_logs_give_one_read_table(tmp_path, capsys):
    a = read_read_table(_import(tmp_path, "octane_log.csv"))
    b = read_read_table(_import(tmp_path, "sllurp_log.csv", "--channel-plan", "etsi"))
    assert capsys.readouterr().err == ""  # epoch µs against epoch s: nothing to align
    assert len(a) == len(b) == 480
    np.testing.assert_array_equal(np.char.upper(b.tag), a.tag)  # sllurp's hex is lower case
    for f in ("antenna", "t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert set(a.freq_hz.tolist()) == {865.7e6, 866.3e6, 866.9e6, 867.5e6}


def test_example_mounts_are_the_documented_command(tmp_path, capsys):
    out = tmp_path / "mounts.json"
    assert main(["mounts", "--antenna", "1:height=0.63,tilt=30,side=left", "--antenna",
                 "2:height=1.07,tilt=15,side=left", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads((EXAMPLES / "mounts.json").read_text())
    page = PAGE.read_text()
    assert "--antenna 1:height=0.63,tilt=30,side=left" in page
    assert "--antenna 2:height=1.07,tilt=15,side=left" in page


def test_example_reads_localise_the_truth(tmp_path):
    table = read_read_table(_import(tmp_path, "octane_log.csv"))
    truth = {r["tag"]: np.array([float(r["x"]), float(r["y"]), float(r["z"])])
             for r in csv.DictReader(open(EXAMPLES / "truth.csv"))}
    est = locate(table)
    fused = est.antenna == "fused"
    assert sorted(est.tag[fused]) == sorted(truth)
    for i in np.flatnonzero(fused):
        err = np.array([est.x[i], est.y[i], est.z[i]]) - truth[est.tag[i]]
        assert np.linalg.norm(err) < 0.05, (est.tag[i], err)
