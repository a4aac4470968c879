
def test_a_multichannel_lidar_defaults_to_a_spinning_one():
    from scenarios.schema import SPINNING_FOV_H_DEG, SPINNING_SPOT_MRAD, Lidar

    planar, spinning = Lidar(), Lidar(channels=8, fov_v_deg=30.0)
    assert (planar.fov_h_deg, planar.spot_mrad) == (270.0, 14.4)
    assert (spinning.fov_h_deg, spinning.spot_mrad) == (SPINNING_FOV_H_DEG, SPINNING_SPOT_MRAD)
    assert Lidar(channels=4, fov_h_deg=180.0).fov_h_deg == 180.0   # a given value stays
