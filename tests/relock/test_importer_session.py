"""The testbed's LLRP session files (`sim/llrp/run.py`'s `RouteRun`: `reads.csv`, `poses.tum`,
`mounts.json`) import as they are: every read at its reported µs time, its phase in LLRP units,
its frequency, its antenna where the simulated robot carried it."""

from __future__ import annotations

import numpy as np
import pytest

from relock.cli import main
from relock.io import read_read_table


@pytest.mark.slow
def test_session_files_import_as_they_are(tmp_path, capsys):
    import scenarios
    from sim.llrp.run import RouteRun, ScenarioReader

    model = ScenarioReader(scenarios.load_scenario("side2side_s", {"duration_s": 8.0}))
    run = RouteRun(model, tmp_path / "session-001")
    batch = run.inventory(model.duration_s, model.cfg0)
    run.commit(batch)
    run.close()
    d = tmp_path / "session-001"
    out = tmp_path / "reads.csv"
    assert main(["import", str(d / "reads.csv"), "--trajectory", str(d / "poses.tum"),
                 "--mounts", str(d / "mounts.json"), "--map", "tag=tag",
                 "--out", str(out)]) == 0
    assert capsys.readouterr().err == ""
    got = read_read_table(out)
    assert len(got) == len(batch) > 300
    np.testing.assert_array_equal(got.tag, np.asarray(model.tag_ids)[batch.tag])
    np.testing.assert_array_equal(got.antenna,
                                  np.asarray(model.antenna_ids)[batch.antenna_id - 1])
    np.testing.assert_array_equal(got.t_s, batch.t_us * 1e-6)
    np.testing.assert_array_equal(got.freq_hz, batch.freq_hz)
    np.testing.assert_allclose(got.phase_rad, batch.phase_units * (2 * np.pi / 4096),
                               rtol=0, atol=1e-12)
    # the pose file holds the route's pose at each read's exact time under its µs label
    pos, R = model.poses(batch.t_s)
    col = batch.antenna_id - 1
    k = np.arange(len(batch))
    np.testing.assert_allclose(got.antenna_pos_m, pos[k, col], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.boresight, R[k, col][:, :, 2], rtol=0, atol=1e-9)
