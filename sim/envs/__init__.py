"""Gymnasium environments of the RFID inventory robot (`relock/Warehouse-v4`, `relock/Lab-v4`,
`relock/Procgen-v4`; their earlier ids stay registered).

Importing this package is cheap (no gymnasium, pydantic or MuJoCo); the env loads on first use.
The version history is in `sim.envs.relock_env`'s docstring (v2 changes only the reward's
weights, `sim.envs.config.REWARD_WEIGHTS`; v3 only the reader's port switching, from fixed
dwells to the scenario's round ends; v4 the scenario's tag-to-tag coupling, and for
procedural warehouses the layouts of generator v2 of `scenarios.procgen`); v0 is not registered, so
`gymnasium.make("relock/Lab-v0")` raises gymnasium's `DeprecatedEnv` naming a newer version.

One job per module:
- `relock_env`: `RelockEnv`, the gymnasium shell (spaces, reset/step, info, errors, history);
- `procgen`: `ProcgenEnv`, `RelockEnv` on a procedural warehouse layout chosen at each reset,
  and `ProcgenVectorEnv`, its vector entry point (each robot on its own layout);
- `vector`: `RelockVectorEnv`, N robots as one gymnasium `VectorEnv` (the ids' vector entry
  point: `gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")`);
- `core`: `EnvCore`, n robots stepped together, the one code path of both;
- `config`: every option and its one default (`EnvConfig`, `RewardWeights`, `SCENE_FIELDS`);
- `scene`: the static scene built once (scenario crop, world, tags, mounts, start pose);
- `motion`: the two motion backends, exact arcs (fast) and MuJoCo (full), with their tracks;
- `localisation`: full fidelity's pose estimate (lidar odometry fused with wheel odometry);
- `sensing`: the reader along the true track, its reads into the tracker;
- `tracker`: relock's incremental locator plus the log-det uncertainty of each tag;
- `reward`: the reward term by term (`REWARD_KEYS`); `observation`: the observation vector;
- `geometry`: planar arcs, tracks, compositions, antenna poses, the footprint test;
- `render`: the top-down `rgb_array` frames;
- `errors`: `EnvError`; `primitives`: the `Discrete(5)` route-primitive wrapper.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim.envs.config import EnvConfig, RewardWeights
    from sim.envs.core import EnvCore
    from sim.envs.errors import EnvError
    from sim.envs.primitives import RoutePrimitives
    from sim.envs.procgen import ProcgenEnv, ProcgenVectorEnv
    from sim.envs.relock_env import RelockEnv
    from sim.envs.scene import prepare_scenario
    from sim.envs.vector import RelockVectorEnv

LAB_ID = "relock/Lab-v1"
WAREHOUSE_ID = "relock/Warehouse-v1"
PROCGEN_ID = "relock/Procgen-v1"
#: v2: v1's episodes, reward weights paying for reliable tags (`REWARD_WEIGHTS[2]`)
LAB_V2_ID = "relock/Lab-v2"
WAREHOUSE_V2_ID = "relock/Warehouse-v2"
PROCGEN_V2_ID = "relock/Procgen-v2"
#: v3: v2's reward, the reader as the scenario sets it (its ports switched at round ends)
LAB_V3_ID = "relock/Lab-v3"
WAREHOUSE_V3_ID = "relock/Warehouse-v3"
PROCGEN_V3_ID = "relock/Procgen-v3"
#: v4: v3's reward, the reader's channel as the scenario sets it (tag-to-tag coupling), and
#: for procedural warehouses the layouts of generator v2 (`scenarios.procgen.PRESETS[2]`:
#: the start lane drawn across the aisle)
LAB_V4_ID = "relock/Lab-v4"
WAREHOUSE_V4_ID = "relock/Warehouse-v4"
PROCGEN_V4_ID = "relock/Procgen-v4"
#: the procedural-warehouse ids (every version)
PROCGEN_IDS = (PROCGEN_ID, PROCGEN_V2_ID, PROCGEN_V3_ID, PROCGEN_V4_ID)

_SCENES: dict[str, dict[str, Any]] = {
    # one aisle of the built-in warehouse: two facing rows of 4 racks (224 tagged cartons);
    # tags on boxes, so the calibrated CI carries the packaged-tag path-scale prior
    "Warehouse": {"scenario": "warehouse", "start_pose": (2.0, 2.5, 0.0),
                  "crop_x_m": (0.0, 13.0), "crop_y_m": (0.0, 4.5)},
    # the lab replica of the paper's single-banner campaign (50 tags on a banner)
    "Lab": {"scenario": "single_v", "start_pose": (2.0, 2.0, 0.0)},
    # procedural warehouses (`scenarios.procgen`): the layout comes from each reset (its seed,
    # or options={"layout_seed": k}); "procgen:0" is only the layout before the first reset
    "Procgen": {"scenario": "procgen:0"},
}

#: v1, v2 and v3 play their episodes without tag-to-tag coupling (`tag_coupling_radius_m`),
#: v1 and v2 also on fixed port dwells (`port_switch`), as when they were registered; v4
#: takes the scenario's reader
_NO_COUPLING = {"tag_coupling_radius_m": 0.0}
_DWELL = {"port_switch": "dwell", **_NO_COUPLING}

#: Registered ids and what each sets: its scene (`sim.envs.config.SCENE_FIELDS`), from v2
#: `reward_version`, and the pins that keep an id's episodes (v1, v2: `_DWELL`; v3:
#: `_NO_COUPLING`); every
#: other option is `EnvConfig`'s default, the same as the bare `RelockEnv()`'s (entry point
#: `ENTRY_POINT`).
ENV_SPECS: dict[str, dict[str, Any]] = {
    **{f"relock/{name}-v1": {**scene, **_DWELL} for name, scene in _SCENES.items()},
    **{f"relock/{name}-v2": {**scene, "reward_version": 2, **_DWELL}
       for name, scene in _SCENES.items()},
    **{f"relock/{name}-v3": {**scene, "reward_version": 2, **_NO_COUPLING}
       for name, scene in _SCENES.items()},
    **{f"relock/{name}-v4": {**scene, "reward_version": 2}
       for name, scene in _SCENES.items() if name != "Procgen"},
    # the initial scenario's name carries the generator version of every layout
    PROCGEN_V4_ID: {"scenario": "procgen:v2:0", "reward_version": 2},
}
#: `single_v`'s antenna tilts [deg] when Lab-v1 and -v2 shipped; its antennas are level now
#: (the real robot's), and those ids keep their episodes by pinning these
LAB_V1_TILTS_DEG: dict[str, float] = {"1": 30.0, "2": 15.0, "3": -15.0, "4": -30.0}
for _lab_id in (LAB_ID, LAB_V2_ID):
    ENV_SPECS[_lab_id]["antenna_tilts_deg"] = dict(LAB_V1_TILTS_DEG)
ENTRY_POINT = "sim.envs.relock_env:RelockEnv"
#: Ids whose entry point is not `ENTRY_POINT` (a `RelockEnv` subclass taking the same options).
ENTRY_POINTS: dict[str, str] = {i: "sim.envs.procgen:ProcgenEnv" for i in PROCGEN_IDS}


def env_class(env_id: str) -> type[RelockEnv]:
    """The class a registered id constructs (`RelockEnv` or a subclass), imported on use."""
    module, _, name = ENTRY_POINTS.get(env_id, ENTRY_POINT).partition(":")
    cls: type[RelockEnv] = getattr(importlib.import_module(module), name)
    return cls

VECTOR_ENTRY_POINT = "sim.envs.vector:RelockVectorEnv"
#: Ids whose vector entry point is not `VECTOR_ENTRY_POINT` (a `RelockVectorEnv` subclass).
VECTOR_ENTRY_POINTS: dict[str, str] = {i: "sim.envs.procgen:ProcgenVectorEnv"
                                        for i in PROCGEN_IDS}


def register_envs() -> None:
    """Register every id of `ENV_SPECS` with gymnasium (idempotent)."""
    # local: gymnasium is optional, and `import sim` (which calls this) must stay cheap
    from gymnasium.envs.registration import register, registry

    for env_id, kwargs in ENV_SPECS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=ENTRY_POINTS.get(env_id, ENTRY_POINT),
                     vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id, VECTOR_ENTRY_POINT),
                     kwargs=dict(kwargs))


_LAZY = {"RoutePrimitives": "sim.envs.primitives", "RelockEnv": "sim.envs.relock_env",
         "ProcgenEnv": "sim.envs.procgen", "ProcgenVectorEnv": "sim.envs.procgen",
         "EnvError": "sim.envs.errors", "prepare_scenario": "sim.envs.scene",
         "EnvConfig": "sim.envs.config", "RewardWeights": "sim.envs.config",
         "RelockVectorEnv": "sim.envs.vector", "EnvCore": "sim.envs.core"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:  # the env's modules load on first use (pydantic, MuJoCo)
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sim.envs' has no attribute {name!r}")


__all__ = ["ENTRY_POINT", "ENTRY_POINTS", "ENV_SPECS", "LAB_ID", "LAB_V2_ID", "LAB_V3_ID",
           "PROCGEN_ID", "PROCGEN_IDS", "PROCGEN_V2_ID", "PROCGEN_V3_ID", "PROCGEN_V4_ID",
           "VECTOR_ENTRY_POINT",
           "VECTOR_ENTRY_POINTS", "WAREHOUSE_ID", "WAREHOUSE_V2_ID", "WAREHOUSE_V3_ID",
           "EnvConfig",
           "EnvCore", "EnvError", "ProcgenEnv", "ProcgenVectorEnv", "RelockEnv",
           "RelockVectorEnv", "RewardWeights", "RoutePrimitives", "env_class",
           "prepare_scenario", "register_envs"]
