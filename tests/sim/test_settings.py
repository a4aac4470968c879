"""A scenario's `slam` and `estimator` sections: the same fields and defaults as slam's and
relock's configs, reachable from a file and `--set`, and used by the runs."""

import inspect
import tomllib
import typing

import annotated_types
import numpy as np
import pytest
from pydantic import BaseModel

import relock
import scenarios
from relock.calibration import PACKAGED_PATH_SCALE_SIGMA
from relock.config import CI_METHODS, LocateConfig, UnwrapConfig, paper_config
from relock.config import METHODS as RELOCK_METHODS
from relock.core import FUSE_METHODS
from scenarios.settings import Estimator, EstimatorMethod, Slam
from sim import testbed
from sim.settings import methods, methods_config, slam_config
from slam.pipeline import SlamConfig
from slam.trajectory import read_tum

_BOUNDS = (annotated_types.Gt, annotated_types.Ge, annotated_types.Lt, annotated_types.Le)


def _bounds(field) -> set:
    return {m for m in field.metadata if isinstance(m, _BOUNDS)}


def _mirrors(ours: type[BaseModel], theirs: type[BaseModel], where: str) -> None:
    """Same field names (in order), types, bounds and defaults, nested models recursively."""
    assert list(ours.model_fields) == list(theirs.model_fields), where
    for name, f in ours.model_fields.items():
        g = theirs.model_fields[name]
        here = f"{where}.{name}"
        if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel):
            assert isinstance(g.annotation, type) and issubclass(g.annotation, BaseModel), here
            _mirrors(f.annotation, g.annotation, here)
            assert f.default.model_dump() == g.default.model_dump(), here
            continue
        assert f.annotation == g.annotation, here
        assert _bounds(f) == _bounds(g), here
        assert f.default == g.default and type(f.default) is type(g.default), here


def test_slam_section_mirrors_slam_config():
    _mirrors(Slam, SlamConfig, "slam")
    assert slam_config(scenarios.Scenario()) == SlamConfig()


def test_slam_settings_from_a_file_and_set(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[slam]\nlocalise = false\n[slam.odometry]\nicp_threshold_m = "none"\n'
                 "[slam.mcl]\nn_min = 500\n")
    sc = scenarios.load_scenario(str(f), {"slam.grid.resolution_m": 0.1,
                                        "slam.odometry.voxel_size_m": 0.07})
    cfg = slam_config(sc)
    assert (cfg.localise, cfg.odometry.icp_threshold_m, cfg.mcl.n_min) == (False, None, 500)
    assert (cfg.grid.resolution_m, cfg.odometry.voxel_size_m) == (0.1, 0.07)
    # the resolved file says it all: None written "none", read back as None
    text = scenarios.dump_toml(sc)
    assert 'icp_threshold_m = "none"' in text
    assert scenarios.from_dict(tomllib.loads(text)) == sc
    # `--set KEY=none` is the bare word "none"
    key, value = scenarios.parse_override("slam.odometry.max_source_points=none")
    assert slam_config(scenarios.load_scenario(None, {key: value})).odometry.max_source_points \
        is None


@pytest.mark.parametrize("key, value, field", [
    ("slam.mcl.n_min", 1, "slam.mcl.n_min"),
    ("slam.odometry.voxel_size_m", -0.1, "slam.odometry.voxel_size_m"),
    ("slam.motion_source", "gps", "slam.motion_source"),
    ("estimator.ci_threshold_m", 0.0, "estimator.ci_threshold_m"),
    ("estimator.ours.fuse", "average", "estimator.ours.fuse"),
    ("estimator.ours.turn_sector_deg", 400.0, "estimator.ours.turn_sector_deg"),
    ("estimator.paper.path_scale_sigma", 0.2, "estimator.paper"),
])
def test_bad_settings_fail_at_load_in_one_line(key, value, field):
    with pytest.raises(scenarios.ScenarioError) as err:
        scenarios.load_scenario(None, {key: value})
    msg = str(err.value)
    assert "\n" not in msg and field in msg and "with overrides" in msg


def test_estimator_defaults_are_the_compared_methods():
    """Defaults: what every run compared before the section existed (and `METHODS`)."""
    default = methods(scenarios.load("default"))
    assert list(default) == list(testbed.METHODS) == ["paper", "ours"]
    for name, m in default.items():
        assert (m.method, m.fuse, m.ci_method, m.config.floor_z_m) == \
            tuple(testbed.METHODS[name].values())
        # else relock's defaults (the paper's method drops what it does not have)
        expected = LocateConfig(floor_z_m=m.config.floor_z_m)
        if m.method == "paper":
            assert paper_config(m.config) == paper_config(expected)
        else:
            assert m.config == expected
    # tags on cartons: the calibrated CI ("ours") carries the packaged path-scale prior
    wh = methods(scenarios.load("warehouse"))
    assert wh["ours"].config.path_scale_sigma == PACKAGED_PATH_SCALE_SIGMA
    assert wh["paper"].config.path_scale_sigma == 0.0
    assert methods_config(scenarios.load("warehouse"))["ours"]["path_scale_sigma"] == \
        PACKAGED_PATH_SCALE_SIGMA


def test_estimator_section_agrees_with_relock():
    est_fields = EstimatorMethod.model_fields
    assert set(typing.get_args(est_fields["fuse"].annotation)) == set(FUSE_METHODS)
    assert set(typing.get_args(est_fields["ci_method"].annotation)) == set(CI_METHODS)
    assert set(typing.get_args(est_fields["method"].annotation)) == set(RELOCK_METHODS)
    assert Estimator().ci_threshold_m == \
        inspect.signature(relock.locate).parameters["ci_threshold_m"].default
    # the defaults of the optional priors are relock's
    m = EstimatorMethod(method="ours", fuse="joint", ci_method="calibrated")
    assert m.floor_z_m == LocateConfig().floor_z_m
    assert m.turn_sector_deg == LocateConfig().unwrap.turn_sector_deg
    assert m.wrapped == LocateConfig().wrapped.enabled
    # the same values are refused on both sides
    for v in (-1.0, 0.0, 1e-6, 30.0, 360.0, 360.5):
        try:
            UnwrapConfig(turn_sector_deg=v)
            relock_ok = True
        except ValueError:
            relock_ok = False
        try:
            EstimatorMethod(method="ours", fuse="joint", ci_method="calibrated",
                            turn_sector_deg=v)
            ours_ok = True
        except ValueError:
            ours_ok = False
        assert ours_ok == relock_ok, v
    for v in (-0.1, 0.0, 0.3):
        try:
            LocateConfig(path_scale_sigma=v)
            relock_ok = True
        except ValueError:
            relock_ok = False
        try:
            EstimatorMethod(method="ours", fuse="joint", ci_method="calibrated",
                            path_scale_sigma=v)
            ours_ok = True
        except ValueError:
            ours_ok = False
        assert ours_ok == relock_ok, v


def test_estimator_settings_reach_relock():
    sc = scenarios.load_scenario(None, {"estimator.ours.turn_sector_deg": 45.0,
                                      "estimator.ours.path_scale_sigma": 0.1,
                                      "estimator.paper.floor_z_m": -0.5,
                                      "estimator.ours.wrapped": True})
    ms = methods(sc)
    assert ms["ours"].config.wrapped.enabled and not ms["paper"].config.wrapped.enabled
    assert ms["ours"].config.unwrap.turn_sector_deg == 45.0
    assert ms["ours"].config.path_scale_sigma == 0.1
    assert ms["paper"].config.floor_z_m == -0.5
    assert scenarios.from_dict(tomllib.loads(scenarios.dump_toml(sc))) == sc


def test_a_stated_tag_side_reaches_ours_and_the_known_sides_the_paper():
    """`estimator.ours.tag_side` is what `relock.locate(tag_side=...)` gets for ours (the
    horizontal lab banners state "below"); the paper's method keeps each tag's known side;
    nothing stated, relock's own rule (None)."""
    from relock import ReadTable
    from sim.testbed.localise import side_prior

    reads = ReadTable(t_s=np.zeros(1), tag=np.array(["t1"]), antenna=np.array(["1"]),
                      phase_rad=np.zeros(1), freq_hz=np.full(1, 866e6),
                      antenna_pos_m=np.zeros((1, 3)), boresight=np.array([[0.0, 1.0, 0.0]]))
    sides = {"t1": {"1": "above"}}
    flat = methods(scenarios.load("horizontal_v"))
    assert side_prior(flat["ours"], reads, sides) == "below"
    assert side_prior(flat["paper"], reads, sides) == {"t1": {"1": "above"}}
    assert methods_config(scenarios.load("horizontal_s"))["ours"]["tag_side"] == "below"
    plain = methods(scenarios.load("single_v"))
    assert plain["ours"].tag_side is None and side_prior(plain["ours"], reads, sides) is None
    sc = scenarios.load_scenario(None, {"estimator.ours.tag_side": "above"})
    assert methods(sc)["ours"].tag_side == "above"
    assert scenarios.from_dict(tomllib.loads(scenarios.dump_toml(sc))) == sc
    with pytest.raises(scenarios.ScenarioError, match="estimator.ours.tag_side"):
        scenarios.load_scenario(None, {"estimator.ours.tag_side": "up"})


@pytest.mark.slow
def test_run_and_slam_use_the_sections(tmp_path):
    """A short run: "ours" set to the paper's settings gives the paper's estimates byte for
    byte; the run's scenario.toml and slam_config.json say the settings; `testbed slam` on
    the run directory reads them back and reproduces the trajectory."""
    sc = scenarios.load_scenario(None, {
        "duration_s": 6.0, "robot.speed_mps": 0.25,
        "estimator.ours.method": "paper",
        "estimator.ours.fuse": "kmeans", "estimator.ours.ci_method": "paper",
        "estimator.ours.floor_z_m": "none", "slam.localise": False,
    })
    d = tmp_path / "run"
    rep = testbed.run(sc, d, progress=False, ci_threshold_m=0.5, write_recording=False,
                      write_plots=False, parallel=False)
    assert (d / "estimates_ours.csv").read_bytes() == (d / "estimates_paper.csv").read_bytes()
    again = scenarios.load(str(d / "scenario.toml"))
    assert again.estimator.ci_threshold_m == 0.5 and rep.data["ci_threshold_m"] == 0.5
    assert again.slam == sc.slam and again.estimator.ours == sc.estimator.ours
    assert rep.data["methods_config"]["ours"]["fuse"] == "kmeans"
    assert SlamConfig.model_validate_json((d / "slam_config.json").read_text()).localise is False
    traj = read_tum(d / "trajectory_est.tum")
    # (`testbed slam` reads the odometry back from odometry.tum, rounded to 1 nm / 1e-9)
    testbed.slam_dir(d)
    assert np.abs(read_tum(d / "trajectory_est.tum").positions_xyz
                  - traj.positions_xyz).max() < 1e-6
    # the same directory with the default slam section localises on the map: other poses
    text = (d / "scenario.toml").read_text().replace("localise = false", "localise = true")
    (d / "scenario.toml").write_text(text)
    testbed.slam_dir(d)
    assert np.abs(read_tum(d / "trajectory_est.tum").positions_xyz
                  - traj.positions_xyz).max() > 1e-4
