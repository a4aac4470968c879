"""Tiny MjSpec scenes with the world's naming conventions, for tests and benchmarks.

`SceneWorld` has the fields of `sim.world.World` that the reader uses. Scenes: free space,
a floor, one wall, a lab-like room with two banners, a warehouse aisle with racks. Robot
motion is given as an `antenna_poses(t_s)` callable (straight line or slalom).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from sim.radio.raw_reads import PosesFn
from sim.radio.scene import RADIO_GEOM_GROUP


@dataclass(frozen=True)
class Box:
    """A radio box geom: centre, half-extents [m], material, optional rotation (3, 3)."""

    center: Sequence[float]
    half: Sequence[float]
    material: str
    R: np.ndarray | None = None
    name: str = ""


@dataclass
class SceneWorld:
    """The subset of `sim.world.World` the reader reads."""

    model: mujoco.MjModel
    data: mujoco.MjData
    tag_ids: list[str]
    tag_site_ids: list[int]
    antenna_ids: list[str] = field(default_factory=lambda: ["1", "2", "3", "4"])
    antenna_site_ids: list[int] = field(default_factory=list)
    T_base_antenna: dict[str, np.ndarray] = field(default_factory=dict)


def quat_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of rotation matrix R (3, 3)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def frame_from_axes(x_axis: ArrayLike, z_axis: ArrayLike | None = None) -> np.ndarray:
    """Rotation (3, 3) with +x along `x_axis` and +z as close as possible to `z_axis`."""
    x = np.asarray(x_axis, dtype=float)
    x = x / np.linalg.norm(x)
    z = np.array([0.0, 0.0, 1.0]) if z_axis is None else np.asarray(z_axis, dtype=float)
    z = z - (z @ x) * x
    if np.linalg.norm(z) < 1e-9:
        z = np.array([1.0, 0.0, 0.0]) - x[0] * x
    z = z / np.linalg.norm(z)
    return np.column_stack([x, np.cross(z, x), z])


def make_world(
    boxes: Sequence[Box] = (),
    tags: Sequence[tuple[str, Sequence[float], Sequence[float]]] = (),
    floor_material: str | None = None,
    n_antennas: int = 4,
) -> SceneWorld:
    """Compile a scene: radio boxes, optional floor plane at z = 0, tags (id, pos, dipole axis)."""
    spec = mujoco.MjSpec()
    mats = {b.material for b in boxes} | ({floor_material} if floor_material else set())
    for m in sorted(mats):
        spec.add_material(name=f"rf_{m}")
    if floor_material:
        spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0, 0, 0.1],
            group=RADIO_GEOM_GROUP,
            material=f"rf_{floor_material}",
        )
    for i, b in enumerate(boxes):
        quat = quat_from_R(b.R) if b.R is not None else np.array([1.0, 0, 0, 0])
        spec.worldbody.add_geom(
            name=b.name or f"box_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(b.half),
            pos=list(b.center),
            quat=list(quat),
            group=RADIO_GEOM_GROUP,
            material=f"rf_{b.material}",
        )
    for tid, pos, axis in tags:
        spec.worldbody.add_site(
            name=f"tag_{tid}", pos=list(pos), quat=list(quat_from_R(frame_from_axes(axis)))
        )
    base = spec.worldbody.add_body(name="base", mocap=True)
    for k in range(n_antennas):
        base.add_site(name=f"antenna_{k + 1}")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return SceneWorld(
        model=model,
        data=data,
        tag_ids=[t[0] for t in tags],
        tag_site_ids=[model.site(f"tag_{t[0]}").id for t in tags],
        antenna_ids=[str(k + 1) for k in range(n_antennas)],
        antenna_site_ids=[model.site(f"antenna_{k + 1}").id for k in range(n_antennas)],
    )


def static_poses(pos_m: np.ndarray, R_world_antenna: np.ndarray) -> PosesFn:
    """antenna_poses for antennas that never move: pos (A, 3), R (A, 3, 3)."""
    pos_m = np.asarray(pos_m, dtype=float)
    R_world_antenna = np.asarray(R_world_antenna, dtype=float)

    def poses(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = np.asarray(t_s).shape[0]
        return np.broadcast_to(pos_m, (K, *pos_m.shape)).copy(), np.broadcast_to(
            R_world_antenna, (K, *R_world_antenna.shape)
        ).copy()

    return poses


def mount_transforms(
    heights_m: Sequence[float] = (0.63, 1.07, 1.53, 1.93),
    tilts_deg: Sequence[float] = (30.0, 10.0, -10.0, -30.0),
    side: float = 1.0,
) -> list[np.ndarray]:
    """T_base_antenna (4, 4) per antenna: on the robot's left (side=+1), boresight +y tilted up."""
    out = []
    for h, tilt in zip(heights_m, tilts_deg):
        el = np.radians(tilt)
        z = np.array([0.0, side * np.cos(el), np.sin(el)])
        T = np.eye(4)
        T[:3, :3] = frame_from_axes([1.0, 0.0, 0.0], z)[:, [0, 1, 2]]
        # frame_from_axes keeps x exact and z closest: x forward, z boresight.
        T[:3, 3] = [0.0, 0.2 * side, h]
        out.append(T)
    return out


def path_poses(
    kind: str,
    speed_mps: float,
    start_xy: Sequence[float],
    heading_rad: float,
    mounts: Sequence[np.ndarray],
    amplitude_m: float = 0.4,
    wavelength_m: float = 3.0,
) -> PosesFn:
    """antenna_poses of a robot moving straight ("straight") or in a slalom ("S")."""
    mounts_arr = np.stack(mounts)  # (A, 4, 4)
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    fwd = np.array([c, s])
    left = np.array([-s, c])

    def poses(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        along = speed_mps * t
        if kind == "S":
            kw = 2 * np.pi / wavelength_m
            lat = amplitude_m * np.sin(kw * along)
            dlat = amplitude_m * kw * np.cos(kw * along)
        else:
            lat = np.zeros_like(along)
            dlat = np.zeros_like(along)
        xy = np.asarray(start_xy)[None] + along[:, None] * fwd + lat[:, None] * left
        yaw = heading_rad + np.arctan(dlat)
        K = t.shape[0]
        Tb = np.zeros((K, 4, 4))
        Tb[:, 0, 0] = np.cos(yaw)
        Tb[:, 0, 1] = -np.sin(yaw)
        Tb[:, 1, 0] = np.sin(yaw)
        Tb[:, 1, 1] = np.cos(yaw)
        Tb[:, 2, 2] = 1.0
        Tb[:, 3, 3] = 1.0
        Tb[:, :2, 3] = xy
        Tw = np.einsum("kij,ajl->kail", Tb, mounts_arr)
        return Tw[:, :, :3, 3].copy(), Tw[:, :, :3, :3].copy()

    return poses


def random_axes(rng: np.random.Generator, n: int, normal: np.ndarray) -> np.ndarray:
    """(n, 3) random dipole axes lying in the plane ⟂ `normal` (tags stuck on a surface)."""
    normal = np.asarray(normal, dtype=float)
    a = frame_from_axes(np.cross(normal, [0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else [1.0, 0, 0])
    u, v = a[:, 0], np.cross(normal, a[:, 0])
    ang = rng.uniform(0, np.pi, n)
    return np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v


def lab_scene(rng: np.random.Generator, n_tags: int = 100) -> tuple[SceneWorld, PosesFn, float]:
    """A lab-like room 10 x 7 x 3 m: concrete floor, drywall/concrete walls, two plastic
    banners (2 m tall x 0.5 m... here 1 m wide) holding the tags with random orientations,
    metal racks and wooden desks. Returns (world, slalom antenna poses along the banners, T [s]).
    """
    boxes = [
        Box([5.0, -0.1, 1.5], [5.0, 0.1, 1.5], "concrete", name="wall_s"),
        Box([5.0, 7.1, 1.5], [5.0, 0.1, 1.5], "drywall", name="wall_n"),
        Box([-0.1, 3.5, 1.5], [0.1, 3.5, 1.5], "drywall", name="wall_w"),
        Box([10.1, 3.5, 1.5], [0.1, 3.5, 1.5], "concrete", name="wall_e"),
        Box([2.0, 6.6, 1.0], [1.0, 0.3, 1.0], "metal", name="rack_1"),
        Box([7.5, 6.6, 1.0], [1.0, 0.3, 1.0], "metal", name="rack_2"),
        Box([5.0, 0.5, 0.375], [0.8, 0.4, 0.375], "wood", name="desk_1"),
        Box([3.8, 4.4, 1.0], [0.5, 0.01, 1.0], "plastic", name="banner_1"),
        Box([5.0, 4.4, 1.0], [0.5, 0.01, 1.0], "plastic", name="banner_2"),
    ]
    per = n_tags // 2
    tags = []
    axes = random_axes(rng, n_tags, np.array([0.0, 1.0, 0.0]))
    for i in range(n_tags):
        bx = 3.8 if i < per else 5.0
        x = bx + rng.uniform(-0.45, 0.45)
        z = rng.uniform(0.1, 1.95)
        tags.append((f"{i:04d}", [x, 4.38, z], axes[i]))
    world = make_world(boxes, tags, floor_material="concrete")
    mounts = mount_transforms()
    world.T_base_antenna = {a: m for a, m in zip(world.antenna_ids, mounts)}
    poses = path_poses("S", 0.02, [3.0, 3.4], 0.0, mounts, amplitude_m=0.3, wavelength_m=1.2)
    return world, poses, 180.0


def warehouse_scene(
    rng: np.random.Generator, n_tags: int = 1200, speed_mps: float = 0.3
) -> tuple[SceneWorld, PosesFn, float]:
    """A warehouse aisle: two 40 m rows of metal shelving with cardboard boxes, tags on the
    box faces toward the aisle; the robot drives the aisle centre. Returns (world, poses, T [s]).
    """
    boxes = [
        Box([20.0, -3.0, 4.0], [22.0, 0.1, 4.0], "concrete", name="wall_s"),
        Box([20.0, 5.0, 4.0], [22.0, 0.1, 4.0], "concrete", name="wall_n"),
    ]
    tags = []
    for row, (y_face, sign) in enumerate([(0.0, 1.0), (2.4, -1.0)]):
        yc = y_face - sign * 0.4
        for lvl, z in enumerate([0.05, 0.9, 1.75, 2.6]):
            boxes.append(Box([20.0, yc, z], [20.0, 0.4, 0.02], "metal", name=f"shelf_{row}_{lvl}"))
        for k in range(40):
            x = 0.5 + k
            for lvl, z in enumerate([0.07, 0.92, 1.77]):
                h = 0.3
                boxes.append(
                    Box([x, yc, z + h], [0.4, 0.35, h], "cardboard", name=f"b_{row}_{k}_{lvl}")
                )
    n_side = n_tags // 2
    axes_a = random_axes(rng, n_side, np.array([0.0, 1.0, 0.0]))
    axes_b = random_axes(rng, n_tags - n_side, np.array([0.0, -1.0, 0.0]))
    for i in range(n_tags):
        side = i % 2
        x = rng.uniform(0.2, 39.8)
        z = rng.uniform(0.15, 2.3)
        y = -0.05 + 0.01 if side == 0 else 2.45 - 0.01
        y = (0.0 - 0.4 + 0.35 + 0.01) if side == 0 else (2.4 + 0.4 - 0.35 - 0.01)
        axis = axes_a[i // 2] if side == 0 else axes_b[min(i // 2, n_tags - n_side - 1)]
        tags.append((f"{i:05d}", [x, y, z], axis))
    world = make_world(boxes, tags, floor_material="concrete")
    mounts = mount_transforms()
    world.T_base_antenna = {a: m for a, m in zip(world.antenna_ids, mounts)}
    poses = path_poses("straight", speed_mps, [0.0, 1.2], 0.0, mounts)
    return world, poses, 180.0
