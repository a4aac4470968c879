"""The env's static scene, built once per env: the scenario (cropped, antennas chosen), its
MuJoCo world, the tags, the antenna mounts, the footprint, the reader's settings and the
start pose (checked, and jittered per episode)."""

from __future__ import annotations

from typing import Any

import numpy as np

import scenarios
from relock.calibration import PACKAGED_PATH_SCALE_SIGMA
from scenarios import Scenario, packaged_path_scale_sigma
from scenarios.loader import PROCGEN_PREFIX
from scenarios.reader import ReaderConfig
from sim.envs.config import EnvConfig
from sim.envs.errors import EnvError
from sim.envs.geometry import AntennaMounts, Footprint
from sim.seeding import rngs
from sim.world import World, build


def prepare_scenario(cfg: EnvConfig) -> Scenario:
    """The scenario of `cfg`: loaded, cropped to `crop_x_m`/`crop_y_m`, antennas re-tilted
    (`antenna_tilts_deg`) and selected."""
    try:
        sc = scenarios.load(cfg.scenario)
    except scenarios.ScenarioError as exc:
        raise EnvError(f"RelockEnv scenario: {exc}") from None
    data: dict[str, Any] = sc.model_dump(mode="python")
    if cfg.crop_x_m is not None or cfg.crop_y_m is not None:
        x0, x1 = cfg.crop_x_m or (-np.inf, np.inf)
        y0, y1 = cfg.crop_y_m or (-np.inf, np.inf)
        racks = [r for r in data["space"]["racks"]
                 if x0 <= r["center_m"][0] <= x1 and y0 <= r["center_m"][1] <= y1]
        if not racks and data["space"]["racks"]:
            raise EnvError(f"crop_x_m={cfg.crop_x_m}, crop_y_m={cfg.crop_y_m}: no rack of "
                           f"'{cfg.scenario}' is left; widen the crop")
        data["space"]["racks"] = racks
        names = {r["name"] for r in racks}
        for pop in data["tags"]:
            if pop.get("kind") == "shelves" and pop.get("racks"):
                pop["racks"] = tuple(n for n in pop["racks"] if n in names)
    have = [a["id"] for a in data["robot"]["antennas"]]
    if cfg.antenna_tilts_deg is not None:
        bad = [a for a in cfg.antenna_tilts_deg if a not in have]
        if bad:
            raise EnvError(f"antenna_tilts_deg names antennas {bad}: scenario "
                           f"'{cfg.scenario}' has antennas {have}")
        for a in data["robot"]["antennas"]:
            a["tilt_deg"] = float(cfg.antenna_tilts_deg.get(a["id"], a["tilt_deg"]))
    if cfg.antennas is not None:
        bad = [a for a in cfg.antennas if a not in have]
        if bad or not cfg.antennas:
            raise EnvError(f"antennas={list(cfg.antennas)}: scenario '{cfg.scenario}' has "
                           f"antennas {have}")
        data["robot"]["antennas"] = [a for a in data["robot"]["antennas"]
                                     if a["id"] in cfg.antennas]
    data["duration_s"] = float(cfg.time_budget_s)
    # a procedural layout is checked as it is generated (`scenarios.procgen.layout`); with
    # only its duration changed (a positive budget) its geometry holds as checked
    checked = cfg.scenario.startswith(PROCGEN_PREFIX) and cfg.crop_x_m is None \
        and cfg.crop_y_m is None and cfg.antennas is None and cfg.antenna_tilts_deg is None \
        and cfg.time_budget_s > 0
    if checked and not scenarios.reference_build():
        # its fields as validated, the duration (a positive float) replaced: what
        # validating the dump again gives
        return sc.model_copy(update={"duration_s": data["duration_s"]})
    try:
        out = scenarios.from_dict(data, f"{sc.name} (env)")
        # the geometry once, as every scenario's; the episode's cost grows with its steps,
        # not up front, so the run-resource limits do not apply
        if not checked:
            scenarios.check_scenario(out, resources=False)
    except scenarios.ScenarioError as exc:
        raise EnvError(f"RelockEnv scenario: {exc}") from None
    return out


class EnvScene:
    """What an env keeps between episodes: the scenario and its world, the known tags and
    their true positions, the antennas and their mounts, the footprint, the room, the
    reader's settings (fast fidelity: its coarser channel) and the start pose `pose0`."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.scenario = sc = prepare_scenario(cfg)
        #: the calibrated CI's path-scale prior (the option, else the scenario's)
        self.path_scale_sigma = float(cfg.path_scale_sigma) \
            if cfg.path_scale_sigma is not None \
            else packaged_path_scale_sigma(sc, PACKAGED_PATH_SCALE_SIGMA)
        self.world: World = build(sc, rngs(int(sc.seed))["layout"])
        w = self.world
        self.tag_ids = list(w.tag_ids)
        self.truth_pos_m = np.asarray(w.tag_pos_m, float)  # (T, 3)
        self.antenna_ids = list(w.antenna_ids)
        self.mounts = AntennaMounts(np.stack([w.T_base_antenna[a] for a in self.antenna_ids]))
        self.footprint = Footprint(w.solids, sc.robot.footprint_radius_m)
        self.room_m = np.array(sc.space.room.size_m[:2], float)
        self.start_jitter_m = float(cfg.start_jitter_m)
        self.start_jitter_deg = float(cfg.start_jitter_deg)
        if cfg.start_pose is not None:
            x, y, yaw_deg = cfg.start_pose
            w.set_base_planar(float(x), float(y), float(np.deg2rad(yaw_deg)))
        self.pose0 = np.array(w.base_planar(), float)
        if not self.in_room(self.pose0):
            where = [round(float(c), 3) for c in (cfg.start_pose or self.pose0)]
            r = sc.robot.footprint_radius_m
            raise EnvError(f"start pose {where} of '{cfg.scenario}' is outside the room "
                           f"[0, {self.room_m[0]:g}] × [0, {self.room_m[1]:g}] m; the robot's "
                           f"centre must stay {r:g} m inside it")
        if self.footprint.hits(self.pose0[None, :2])[0]:
            where = [round(float(c), 3) for c in self.pose0]
            raise EnvError(f"start pose {where} of '{cfg.scenario}' overlaps an obstacle; "
                           "choose another start_pose")
        rc = sc.reader
        if cfg.fidelity == "fast":
            rc = rc.model_copy(update={"channel": rc.channel.model_copy(update={
                "reflections": cfg.fast_reflections,
                "visibility_step_m": cfg.fast_visibility_step_m,
                "visibility_update_s": cfg.fast_visibility_update_s})})
        if cfg.port_switch is not None:
            rc = rc.model_copy(update={"port_switch": cfg.port_switch})
        if cfg.tag_coupling_radius_m is not None:
            rc = rc.model_copy(update={"channel": rc.channel.model_copy(update={
                "tag_coupling_radius_m": cfg.tag_coupling_radius_m})})
        self.reader_cfg: ReaderConfig = rc

    def in_room(self, pose: np.ndarray) -> bool:
        """Whether a planar pose (3,) is finite with its centre inside the room by the
        robot's footprint radius."""
        r = self.scenario.robot.footprint_radius_m
        x, y, yaw = (float(c) for c in pose)
        return bool(np.isfinite(yaw) and r <= x <= self.room_m[0] - r
                    and r <= y <= self.room_m[1] - r)

    def start_pose(self, rng: np.random.Generator) -> np.ndarray:
        """An episode's start pose (3,): `pose0`, or with reset noise a uniform draw from
        `rng` within the jitter box that the footprint does not hit (at most 100 draws)."""
        jm, jd = self.start_jitter_m, self.start_jitter_deg
        if jm == 0.0 and jd == 0.0:
            return self.pose0.copy()
        c, s = np.cos(self.pose0[2]), np.sin(self.pose0[2])
        for _ in range(100):
            u = rng.uniform(-1.0, 1.0, 3)
            along, across = u[0] * jm, u[1] * jm
            p = self.pose0 + np.array([along * c - across * s, along * s + across * c,
                                       np.deg2rad(u[2] * jd)])
            if self.in_room(p) and not self.footprint.hits(p[None, :2])[0]:
                return p
        where = [round(float(v), 3) for v in self.pose0]
        raise EnvError(f"start_jitter_m={jm}: no collision-free start pose in 100 draws "
                       f"around {where}; allowed: a smaller jitter")
