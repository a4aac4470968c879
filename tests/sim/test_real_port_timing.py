"""benchmarks/real_port_timing.py: its port-switching statistics on a synthetic log of known
timing (closed forms), and its bad input."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "real_port_timing.py"


def _module():
    spec = importlib.util.spec_from_file_location("real_port_timing", _PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["real_port_timing"] = mod
    spec.loader.exec_module(mod)
    return mod


def _write(folder: Path, dt_s: float, n: int) -> None:
    # Two tags; the reader alternates ports 1, 2, 1, 2 ... every dt_s and reads tag A on odd,
    # tag B on even visits of each port: per tag, each port reads every 4 dt_s.
    folder.mkdir(parents=True)
    rows = ["tag,antenna,t,phase,frequency,ax,ay,az,bx,by,bz"]
    for k in range(n):
        tag = "A" if (k // 2) % 2 == 0 else "B"
        ant = "1" if k % 2 == 0 else "2"
        x = 0.01 * k * dt_s
        rows.append(f"{tag},{ant},{10 + k * dt_s:.3f},1.0,866000000,{x:.4f},0,0.6,0,1,0")
    (folder / "reads.csv").write_text("\n".join(rows) + "\n")
    (folder / "truth.csv").write_text("tag,x,y,z\nA,0,1,0.3\nB,0.1,1,0.3\n")


def test_strict_alternation_gives_its_closed_forms(tmp_path, capsys):
    mod = _module()
    _write(tmp_path / "SBH_straight", 0.005, 2000)
    assert mod.main(["--data", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # per tag and port a read every 4 visits = 20 ms; the other port is 5 ms away; every
    # consecutive pair changes port; each run is one read (per tag: 1, 2 alternate -> 1.00)
    assert "| SBH_straight | 1 | 1000 | 0.020 / 0.020 / 0.020 | 0.020 |" in out
    assert "median 5 ms, p90 5 ms" in out
    assert "per tag mean 1.00 reads, union mean 1.00 reads" in out
    assert "port 1's share 0.500" in out
    assert "| 4–8 | 1997 | 1.00 |" in out  # both ports read: 1,998 reads
    np.testing.assert_allclose(mod._runs(np.array(list("1122212"))), [2, 3, 1, 1])


def test_no_data_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("RELOCK_REAL_DATA", raising=False)
    mod = _module()
    assert mod.main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("real_port_timing: ") and err.count("\n") == 1
    with pytest.raises(SystemExit):
        mod.main(["--bogus"])
