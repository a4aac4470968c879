"""Occupancy grid of a known room, PGM/YAML round trip, PLY cloud."""

import numpy as np
import pytest

from slam import synthetic as sy
from slam.mapping import MapError, build_cloud, build_grid, read_map, write_map, write_ply


@pytest.fixture(scope="module")
def room_grid():
    gt = sy.s_path((1.0, 4.0), 8.0, 2.0, 8.0, 0.5)
    scans = sy.simulate_scans(
        sy.lab_room(), gt, 2, np.eye(4), np.random.default_rng(0), max_range_m=15.0
    )
    T = gt.sample_se3(scans.t_s)
    ends = [scans.scan(k)[:, :2] @ T[k][:2, :2].T + T[k][:2, 3] for k in range(len(scans))]
    return build_grid(T[:, :2, 3], ends), scans, T


def _cells(grid, xy):
    ij = grid.cell_of(np.asarray(xy, float))
    return ij[:, 0], ij[:, 1]


def test_walls_where_they_are(room_grid):
    grid, _, _ = room_grid
    occ, free = grid.occupied(), grid.free()
    # points just inside each wall (1 cm) are in occupied cells
    ys = np.linspace(0.5, 7.5, 30)
    xs = np.linspace(3.0, 6.5, 30)
    for pts in (
        np.column_stack([np.full(30, 0.01), ys]),
        np.column_stack([np.full(30, 9.99), np.linspace(2.0, 5.0, 30)]),
        np.column_stack([xs, np.full(30, 0.01)]),
        np.column_stack([np.linspace(1.0, 4.0, 30), np.full(30, 7.99)]),
    ):
        r, c = _cells(grid, pts)
        assert occ[r, c].mean() > 0.9
    # box 0 ([2, 2.6] x [1, 1.8]): its faces are occupied, its inside never seen (unknown)
    face = np.column_stack([np.linspace(2.05, 2.55, 10), np.full(10, 1.8)])  # its +y face
    r1, c1 = _cells(grid, face - [0.0, 0.01])
    r2, c2 = _cells(grid, face + [0.0, 0.01])
    assert (occ[r1, c1] | occ[r2, c2]).mean() > 0.9
    r, c = _cells(grid, [[2.3, 1.4]])
    assert not occ[r, c].any() and not free[r, c].any()
    # the room's open floor is free; outside the room is unknown
    r, c = _cells(grid, np.column_stack([np.linspace(1, 9, 40), np.full(40, 4.0)]))
    assert free[r, c].mean() > 0.95
    r, c = _cells(grid, [[-0.3, 4.0], [10.3, 4.0]])
    assert not free[r, c].any()


def test_pgm_yaml_round_trip(room_grid, tmp_path):
    grid, _, _ = room_grid
    write_map(tmp_path / "map.yaml", grid)
    text = (tmp_path / "map.yaml").read_text()
    for key in (
        "image: map.pgm",
        "resolution:",
        "origin:",
        "negate: 0",
        "occupied_thresh:",
        "free_thresh:",
    ):
        assert key in text
    assert (tmp_path / "map.pgm").read_bytes().startswith(b"P5")
    back = read_map(tmp_path / "map.yaml")
    assert back.shape == grid.shape and back.resolution_m == pytest.approx(grid.resolution_m)
    np.testing.assert_allclose(back.origin_xy, grid.origin_xy, atol=1e-6)
    np.testing.assert_array_equal(back.occupied(), grid.occupied())
    np.testing.assert_array_equal(back.free(), grid.free())
    with pytest.raises(MapError, match="no such"):
        read_map(tmp_path / "nope.yaml")


def test_cloud_and_ply(room_grid, tmp_path):
    import open3d as o3d

    _, scans, T = room_grid
    pts = np.concatenate([scans.scan(k) @ T[k][:3, :3].T + T[k][:3, 3] for k in range(len(scans))])
    outlier = np.array([[5.0, 4.0, 2.5]])  # one lone point in mid-air
    cloud = build_cloud(np.concatenate([pts, outlier]))
    assert len(cloud) < len(pts)
    assert np.min(np.linalg.norm(cloud - outlier, axis=1)) > 0.5  # removed
    write_ply(tmp_path / "map.ply", cloud)
    back = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "map.ply")).points)
    np.testing.assert_allclose(back, cloud, atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["map.ply"]
