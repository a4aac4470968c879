"""Build the MuJoCo world of a Scenario with MjSpec: room, racks, banners, clutter, tags, robot.

Radio-relevant geoms (floor, walls, racks, boxes, banners, clutter) are boxes/planes in geom
group `RADIO_GEOM_GROUP` carrying a material `rf_<material>`; tags are sites `tag_<id>`
(site +x = dipole axis, site +z = the surface normal); the robot (assets/robot/robot.xml)
keeps its names (`base`, `left_wheel`, `right_wheel`, `lidar`) and gets one antenna site
`antenna_<id>` per scenario mount (site +z = boresight).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

import scenarios
from scenarios.layout import lidar_proxies
from scenarios.schema import Scenario
from sim import robot as rb

RADIO_GEOM_GROUP = 3
#: Geom group of the lidar proxies in `World.lidar_model`.
LIDAR_GEOM_GROUP = 1
#: Groups the lidar sees: 0, 1 (proxies) and 3 (radio world geoms, when casting in the full
#: model); never the robot's visual (2) or collision (4) geoms.
LIDAR_GEOM_GROUPS = np.array([1, 1, 0, 1, 0, 0], dtype=np.uint8)

_MATERIAL_RGBA = {
    "concrete": (0.62, 0.62, 0.6, 1.0),
    "metal": (0.55, 0.6, 0.68, 1.0),
    "wood": (0.6, 0.43, 0.25, 1.0),
    "cardboard": (0.76, 0.6, 0.4, 1.0),
    "plastic": (0.92, 0.92, 0.95, 1.0),
    "glass": (0.6, 0.8, 0.9, 0.35),
    "drywall": (0.88, 0.86, 0.82, 1.0),
}


class WorldError(ValueError):
    """A scenario that cannot be turned into a MuJoCo model (one-line message)."""


def _quat_from_R(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def _yaw_quat(yaw_rad: float) -> list[float]:
    return [float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2))]


@dataclass
class World:
    """A compiled world with named accessors (ids are MuJoCo indices resolved by name)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    scenario: Scenario
    tag_ids: list[str]
    tag_site_ids: np.ndarray  # (N,) int
    tag_pos_m: np.ndarray  # (N, 3) world
    tag_R_world: np.ndarray  # (N, 3, 3) columns: dipole x, y, normal z
    antenna_ids: list[str]
    antenna_site_ids: np.ndarray  # (A,) int
    lidar_site_id: int
    #: Antenna mounts the robot believes in (the scenario's; what read tables and
    #: mounts.json use). The true ones, which the radio physics sees, are
    #: `T_base_antenna_true` (they differ by `robot.calibration`).
    T_base_antenna: dict[str, np.ndarray]
    T_base_lidar: np.ndarray
    base_body_id: int
    robot_body_ids: np.ndarray
    wheel_qpos_adr: np.ndarray  # (2,) left, right
    wheel_actuator_ids: np.ndarray  # (2,) left, right
    route_xy: np.ndarray  # (K, 2) dense route polyline
    solids: list[scenarios.Solid] = field(default_factory=list)
    lidar_model: mujoco.MjModel | None = None  # static lidar proxies (no robot), see build
    lidar_data: mujoco.MjData | None = None
    T_base_antenna_true: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.T_base_antenna_true:
            self.T_base_antenna_true = dict(self.T_base_antenna)

    # ----------------------------------------------------------------- accessors
    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Base position (3,) [m] and orientation quat_wxyz (4,) in the world frame."""
        adr = self.model.jnt_qposadr[self.model.body_jntadr[self.base_body_id]]
        return self.data.qpos[adr:adr + 3].copy(), self.data.qpos[adr + 3:adr + 7].copy()

    def base_planar(self) -> tuple[float, float, float]:
        """(x [m], y [m], yaw [rad]) of the base."""
        p, q = self.base_pose()
        w, x, y, z = q
        return float(p[0]), float(p[1]), float(np.arctan2(2 * (w * z + x * y),
                                                          1 - 2 * (y * y + z * z)))

    def set_base_planar(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Place the base on the floor at (x, y) with heading yaw; zero velocities; forward."""
        adr = self.model.jnt_qposadr[self.model.body_jntadr[self.base_body_id]]
        self.data.qpos[adr:adr + 3] = [x_m, y_m, 0.0]
        self.data.qpos[adr + 3:adr + 7] = _yaw_quat(yaw_rad)
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def T_world_base(self) -> np.ndarray:
        """Base pose (4, 4) from the free joint's qpos (current, no forward pass needed)."""
        p, q = self.base_pose()
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q / np.linalg.norm(q))
        T = np.eye(4)
        T[:3, :3] = R.reshape(3, 3)
        T[:3, 3] = p
        return T

    def wheel_angles_rad(self) -> np.ndarray:
        """Encoder readings (left, right) [rad]: the wheel hinges' qpos."""
        return self.data.qpos[self.wheel_qpos_adr].copy()

    def antenna_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Current antenna positions (A, 3) [m] and R_world_antenna (A, 3, 3)."""
        ids = self.antenna_site_ids
        return (self.data.site_xpos[ids].copy(),
                self.data.site_xmat[ids].reshape(-1, 3, 3).copy())

    def lidar_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Lidar position (3,) [m] and R_world_lidar (3, 3)."""
        i = self.lidar_site_id
        return self.data.site_xpos[i].copy(), self.data.site_xmat[i].reshape(3, 3).copy()

    @property
    def mounts(self) -> dict[str, object]:
        """`mounts.json` content: {"antennas": {id: 4x4 list}, "lidar": 4x4 list}."""
        return {"antennas": {k: v.tolist() for k, v in self.T_base_antenna.items()},
                "lidar": self.T_base_lidar.tolist()}


def _add_materials(spec: mujoco.MjSpec) -> None:
    for name, rgba in _MATERIAL_RGBA.items():
        spec.add_material(name=f"rf_{name}", rgba=list(rgba))


def _add_solids(spec: mujoco.MjSpec, sol: list[scenarios.Solid], radio: bool) -> None:
    """Box geoms for the solids, one static body `static_<cluster>` per cluster.

    mj_multiRay tests a body's bounding sphere before its geoms, so clustering racks,
    banners and clutter into their own (jointless, hence static) bodies lets rays skip
    whole racks; the room shell stays on the world body.
    """
    bodies: dict[str, mujoco.MjsBody] = {}
    centres: dict[str, np.ndarray] = {}
    if scenarios.reference_build():  # each cluster's members found by a pass over all
        for s in sol:
            if s.cluster and s.cluster not in centres:
                members = np.array([x.center_m for x in sol if x.cluster == s.cluster])
                centres[s.cluster] = members.mean(axis=0)
                bodies[s.cluster] = spec.worldbody.add_body(name=f"static_{s.cluster}",
                                                            pos=centres[s.cluster].tolist())
    else:  # the clusters in order of first appearance, their members in one pass
        of: dict[str, list[tuple[float, float, float]]] = {}
        for s in sol:
            if s.cluster:
                of.setdefault(s.cluster, []).append(s.center_m)
        for cl, centers in of.items():
            centres[cl] = np.array(centers).mean(axis=0)
            bodies[cl] = spec.worldbody.add_body(name=f"static_{cl}", pos=centres[cl].tolist())
    if scenarios.reference_build():
        for s in sol:
            parent = bodies[s.cluster] if s.cluster else spec.worldbody
            off = centres[s.cluster] if s.cluster else np.zeros(3)
            pos = (np.asarray(s.center_m) - off).tolist()
            kw = dict(name=s.name if radio else f"lidar_{s.name}",
                      type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, quat=_yaw_quat(s.yaw_rad),
                      size=[v / 2 for v in s.size_m])
            if radio:
                parent.add_geom(material=f"rf_{s.material}", group=RADIO_GEOM_GROUP, **kw)
            else:
                parent.add_geom(group=LIDAR_GEOM_GROUP, **kw)
        return
    if not sol:
        return
    # every solid's position in its body and half size in one array operation each (the
    # same values as solid by solid), its quaternion once per distinct yaw
    zero = np.zeros(3)
    offs = np.array([centres[s.cluster] if s.cluster else zero for s in sol])
    pos_all = (np.array([s.center_m for s in sol]) - offs).tolist()
    half_all = (np.array([s.size_m for s in sol]) / 2).tolist()
    quats: dict[str, list[float]] = {}  # by the yaw's bits (-0.0 is not 0.0 here)
    box = mujoco.mjtGeom.mjGEOM_BOX
    for s, pos, half in zip(sol, pos_all, half_all):
        parent = bodies[s.cluster] if s.cluster else spec.worldbody
        key = float(s.yaw_rad).hex()
        q = quats.get(key)
        if q is None:
            q = quats[key] = _yaw_quat(s.yaw_rad)
        if radio:
            parent.add_geom(name=s.name, type=box, pos=pos, quat=q, size=half,
                            material=f"rf_{s.material}", group=RADIO_GEOM_GROUP)
        else:
            # collidable so that the compiler builds the bounding volumes mj_multiRay culls with
            parent.add_geom(name=f"lidar_{s.name}", type=box, pos=pos, quat=q, size=half,
                            group=LIDAR_GEOM_GROUP)


def true_mounts(sc: Scenario) -> dict[str, np.ndarray]:
    """The antenna mounts as built (4, 4) per antenna: the scenario's, off by this run's
    calibration error (`robot.calibration`, drawn from the scenario seed's "calibration"
    stream: lever arm per axis, then boresight yaw, then tilt, antenna by antenna)."""
    from sim.seeding import rngs

    cal = sc.robot.calibration
    out = {}
    if not (cal.lever_m or cal.yaw_deg or cal.tilt_deg):
        out = {m.id: rb.T_base_antenna(m) for m in sc.robot.antennas}
        for T in out.values():
            T[:3, 3] -= cal.phase_centre_depth_m * T[:3, 2]
        return out
    rng = rngs(int(sc.seed))["calibration"]
    for m in sc.robot.antennas:
        lever = rng.normal(0.0, 1.0, 3) * cal.lever_m
        dyaw, dtilt = rng.normal(0.0, 1.0, 2) * (cal.yaw_deg, cal.tilt_deg)
        tilt = float(np.clip(m.tilt_deg + dtilt, -90.0, 90.0))
        T = rb.T_base_antenna(m.model_copy(update={"yaw_deg": m.yaw_deg + dyaw,
                                                   "tilt_deg": tilt}))
        T[:3, 3] += lever - cal.phase_centre_depth_m * T[:3, 2]
        out[m.id] = T
    return out


def _drop_asset_antennas(spec: mujoco.MjSpec) -> None:
    """Delete the robot asset's default antenna sites and panels."""
    for s in list(spec.sites):
        if s.name.startswith("antenna_"):
            spec.delete(s)
    for g in list(spec.geoms):
        if g.name.startswith("antenna_") and g.name.endswith("_panel"):
            spec.delete(g)


def build_spec(sc: Scenario, rng: np.random.Generator) -> tuple[mujoco.MjSpec, scenarios.TagLayout,
                                                                 list[scenarios.Solid]]:
    """The MjSpec of the scenario's world, its tag layout (drawn from `rng`) and its solids."""
    spec = mujoco.MjSpec.from_file(str(rb.ROBOT_XML))
    spec.modelname = f"relock_{sc.name}"
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    ref = scenarios.reference_build()
    if not ref:  # while the spec is small (a delete's cost grows with it); the same model
        _drop_asset_antennas(spec)
    _add_materials(spec)
    wb = spec.worldbody
    sx, sy, _sz = sc.space.room.size_m
    t = sc.space.room.wall_thickness_m
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                pos=[sx / 2, sy / 2, 0.0], size=[sx / 2 + t, sy / 2 + t, 0.05],
                material=f"rf_{sc.space.room.floor_material}", group=RADIO_GEOM_GROUP)
    wb.add_light(name="sun", pos=[sx / 2, sy / 2, 8.0], dir=[0.0, 0.0, -1.0])
    sol = scenarios.solids(sc)
    _add_solids(spec, sol, radio=True)
    tags = scenarios.tag_layout(sc, rng)
    for tid, p, R in zip(tags.ids, tags.pos_m, tags.R_world_tag):
        wb.add_site(name=f"tag_{tid}", pos=p.tolist(), quat=_quat_from_R(R).tolist(),
                    type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.005, 0.001], group=5,
                    rgba=[0.1, 0.8, 0.2, 1.0])
    # antenna mounts: replace the asset's default sites and panels with the scenario's
    if ref:
        _drop_asset_antennas(spec)
    base = spec.body("base")
    antenna_class = spec.find_default("antenna_site")
    visual_class = spec.find_default("visual")
    built = true_mounts(sc)
    for mount in sc.robot.antennas:
        T = built[mount.id]
        q = _quat_from_R(T[:3, :3]).tolist()
        p = T[:3, 3].tolist()
        base.add_site(antenna_class, name=f"antenna_{mount.id}", pos=p, quat=q)
        base.add_geom(visual_class, name=f"antenna_{mount.id}_panel", pos=p, quat=q,
                      size=[0.1, 0.1, 0.015], material="robot_antenna")
    lid = spec.site("lidar")
    lid.pos = rb.T_base_lidar(sc.robot.lidar)[:3, 3].tolist()
    return spec, tags, sol


def build_lidar_spec(sc: Scenario) -> mujoco.MjSpec:
    """A static, robot-free MjSpec of the lidar proxies (see `scenarios.layout.lidar_proxies`).

    mj_multiRay's cost grows with the model's geom count (all geoms are visited per ray), so
    the lidar casts in this small model instead of the full world.
    """
    spec = mujoco.MjSpec()
    spec.modelname = f"relock_{sc.name}_lidar"
    wb = spec.worldbody
    sx, sy, _sz = sc.space.room.size_m
    t = sc.space.room.wall_thickness_m
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                pos=[sx / 2, sy / 2, 0.0], size=[sx / 2 + t, sy / 2 + t, 0.05],
                group=LIDAR_GEOM_GROUP, contype=0, conaffinity=0)
    _add_solids(spec, lidar_proxies(sc), radio=False)
    return spec


def build(sc: Scenario, rng: np.random.Generator) -> World:
    """Compile the scenario's world; the robot stands at its start pose (default: the route's
    start, facing along it)."""
    spec, tags, sol = build_spec(sc, rng)
    try:
        model = spec.compile()
    except ValueError as err:  # pragma: no cover - scenario checks should prevent this
        raise WorldError(f"{sc.name}: MuJoCo cannot compile the world: {err}") from None
    data = mujoco.MjData(model)
    lidar_model = build_lidar_spec(sc).compile()
    lidar_data = mujoco.MjData(lidar_model)
    mujoco.mj_forward(lidar_model, lidar_data)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    mujoco.mj_resetDataKeyframe(model, data, key)

    def oid(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise WorldError(f"{sc.name}: the model has no {kind.name} named '{name}'")
        return int(i)

    base_id = oid(mujoco.mjtObj.mjOBJ_BODY, "base")
    robot_bodies = [b for b in range(model.nbody)
                    if b != 0 and model.body_rootid[b] == model.body_rootid[base_id]]
    ant_ids = [a.id for a in sc.robot.antennas]
    world = World(
        model=model,
        data=data,
        scenario=sc,
        tag_ids=list(tags.ids),
        tag_site_ids=np.array([oid(mujoco.mjtObj.mjOBJ_SITE, f"tag_{t}") for t in tags.ids],
                              dtype=int),
        tag_pos_m=tags.pos_m,
        tag_R_world=tags.R_world_tag,
        antenna_ids=ant_ids,
        antenna_site_ids=np.array([oid(mujoco.mjtObj.mjOBJ_SITE, f"antenna_{a}")
                                   for a in ant_ids], dtype=int),
        lidar_site_id=oid(mujoco.mjtObj.mjOBJ_SITE, "lidar"),
        T_base_antenna={m.id: rb.T_base_antenna(m) for m in sc.robot.antennas},
        T_base_antenna_true=true_mounts(sc),
        T_base_lidar=rb.T_base_lidar(sc.robot.lidar),
        base_body_id=base_id,
        robot_body_ids=np.array(robot_bodies, dtype=int),
        wheel_qpos_adr=np.array([model.jnt_qposadr[oid(mujoco.mjtObj.mjOBJ_JOINT, n)]
                                 for n in ("left_wheel", "right_wheel")], dtype=int),
        wheel_actuator_ids=np.array([oid(mujoco.mjtObj.mjOBJ_ACTUATOR, n)
                                     for n in ("left_wheel", "right_wheel")], dtype=int),
        route_xy=scenarios.route_polyline(sc.route),
        solids=sol,
        lidar_model=lidar_model,
        lidar_data=lidar_data,
    )
    xy = world.route_xy
    d = xy[min(5, len(xy) - 1)] - xy[0]
    x0, y0 = sc.robot.start_xy_m if sc.robot.start_xy_m is not None else xy[0]
    yaw0 = (np.deg2rad(sc.robot.start_yaw_deg) if sc.robot.start_yaw_deg is not None
            else np.arctan2(d[1], d[0]))
    world.set_base_planar(float(x0), float(y0), float(yaw0))
    return world
