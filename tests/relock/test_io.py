"""Read/estimate table contracts: round trips and one-line validation errors."""

import numpy as np
import pytest

from relock import synth
from relock.io import (
    READ_COLUMNS,
    EstimateTable,
    ReadTable,
    ReadTableError,
    read_estimates,
    read_read_table,
    write_estimates,
    write_read_table,
)


def _table(s_aperture):
    pos, bore = s_aperture
    rng = np.random.default_rng(0)
    return synth.simulate_reads(np.array([[1.0, 1.2, 1.5], [2.0, 1.4, 1.7]]), pos, bore,
                                rng=rng, tag_ids=["001", "E200ABC"])


def _equal(a: ReadTable, b: ReadTable) -> None:
    assert a.tag.tolist() == b.tag.tolist()
    assert a.antenna.tolist() == b.antenna.tolist()
    for f in ("t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_read_table_round_trip_exact(tmp_path, s_aperture, suffix):
    tb = _table(s_aperture)
    p = tmp_path / f"reads{suffix}"
    write_read_table(p, tb)
    back = read_read_table(p)
    _equal(tb, back)                      # leading zeros of ids kept, floats bit-exact
    assert [f.name for f in tmp_path.iterdir()] == [p.name]   # no temporary left behind
    if suffix == ".csv":
        assert p.read_text().splitlines()[0] == ",".join(READ_COLUMNS)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_estimates_round_trip(tmp_path, suffix):
    est = EstimateTable(tag=["a", "b"], antenna=["1", "fused"], x=[1.0, np.nan], y=[2.0, 0.5],
                        z=[3.0, 0.25], offset=[0.1, np.nan], ci_x=[0.01, np.inf],
                        ci_y=[0.02, np.inf], ci_z=[0.03, np.inf], n_reads=[200, 0],
                        rms_residual=[0.1, np.nan], reliable=[True, False],
                        status=["ok", "too_few_reads"])
    p = tmp_path / f"est{suffix}"
    write_estimates(p, est)
    back = read_estimates(p)
    for name, v in est.columns().items():
        w = back.columns()[name]
        if v.dtype.kind == "f":
            np.testing.assert_array_equal(v, w)
        else:
            assert v.tolist() == w.tolist(), name


def _write_csv(path, header, rows):
    path.write_text("\n".join([",".join(header)] + [",".join(map(str, r)) for r in rows]) + "\n")


GOOD = ["T1", "1", 0.0, 1.0, 866e6, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0]


@pytest.mark.parametrize("col,value,needle", [
    ("phase", "nan", "'phase' is nan"),
    ("phase", 7.0, "[0, 2π)"),
    ("phase", -0.1, "[0, 2π)"),
    ("frequency", 866.0, "looks like MHz"),
    ("frequency", 0.0, "frequency"),
    ("ax", "inf", "'ax' is inf"),
    ("bx", 0.5, "boresight"),
    ("t", "abc", "'t' is 'abc'"),
    ("az", "", "'az' is empty"),
])
def test_bad_values_one_line_naming_file_row_column(tmp_path, col, value, needle):
    rows = [list(GOOD), list(GOOD)]
    rows[1][2] = 1.0
    rows[1][READ_COLUMNS.index(col)] = value
    p = tmp_path / "bad.csv"
    _write_csv(p, READ_COLUMNS, rows)
    with pytest.raises(ReadTableError) as ei:
        read_read_table(p)
    msg = str(ei.value)
    assert "\n" not in msg and str(p) in msg and "row 2" in msg and needle in msg


def test_missing_column_and_unknown_suffix(tmp_path):
    p = tmp_path / "r.csv"
    _write_csv(p, [c for c in READ_COLUMNS if c != "bz"], [GOOD[:-1]])
    with pytest.raises(ReadTableError, match="missing column.*bz"):
        read_read_table(p)
    with pytest.raises(ReadTableError, match="allowed: .csv or .parquet"):
        read_read_table(tmp_path / "r.txt")
    with pytest.raises(ReadTableError, match="not found"):
        read_read_table(tmp_path / "nope.csv")


def test_time_backwards_within_track_is_a_file_error(tmp_path):
    rows = [list(GOOD), list(GOOD), list(GOOD)]
    rows[1][2], rows[2][2] = 2.0, 1.5         # goes back within (T1, 1, 866 MHz)
    p = tmp_path / "r.csv"
    _write_csv(p, READ_COLUMNS, rows)
    with pytest.raises(ReadTableError, match="row 3: column 't' goes backwards"):
        read_read_table(p)
    rows[2][4] = 867e6                        # other channel: another track, fine
    _write_csv(p, READ_COLUMNS, rows)
    assert len(read_read_table(p)) == 3


def test_constructor_validates_shapes_and_values():
    with pytest.raises(ReadTableError, match="shape"):
        ReadTable(tag=["a"], antenna=["1"], t_s=[0.0, 1.0], phase_rad=[0.0], freq_hz=[866e6],
                  antenna_pos_m=[[0, 0, 0]], boresight=[[0, 1, 0]])
    with pytest.raises(ReadTableError, match="unit vector"):
        ReadTable(tag=["a"], antenna=["1"], t_s=[0.0], phase_rad=[0.0], freq_hz=[866e6],
                  antenna_pos_m=[[0, 0, 0]], boresight=[[0, 2, 0]])
