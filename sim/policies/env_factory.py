"""The evaluation envs by name, and the one error type of the policy commands.

Apart from `sim.policies.evaluate` so that PPO training (`sim.policies.train_ppo`), which
`evaluate` imports for `ppo:PATH` policies, can build the same envs without importing it back.
"""

from __future__ import annotations

from typing import Any

import scenarios
from sim.envs import (
    ENV_SPECS,
    LAB_ID,
    LAB_V2_ID,
    LAB_V3_ID,
    LAB_V4_ID,
    PROCGEN_ID,
    PROCGEN_V2_ID,
    PROCGEN_V3_ID,
    PROCGEN_V4_ID,
    WAREHOUSE_ID,
    WAREHOUSE_V2_ID,
    WAREHOUSE_V3_ID,
    WAREHOUSE_V4_ID,
    env_class,
)
from sim.envs.config import SCENE_FIELDS
from sim.envs.relock_env import RelockEnv

#: Short names of the evaluation environments → registered ids (the bare names: v1, which
#: the shipped policies were trained on; the "-v2" names: v2's reward, the same episodes;
#: the "-v3" names: v2's reward, the reader switching ports at round ends; the "-v4" names:
#: v3's plus the scenario's tag-to-tag coupling, "procgen-v4" on generator v2's layouts;
#: "procgen" stays v1, generator v1).
ENV_ALIASES = {"lab": LAB_ID, "warehouse": WAREHOUSE_ID, "procgen": PROCGEN_ID,
               "lab-v2": LAB_V2_ID, "warehouse-v2": WAREHOUSE_V2_ID,
               "procgen-v2": PROCGEN_V2_ID, "lab-v3": LAB_V3_ID,
               "warehouse-v3": WAREHOUSE_V3_ID, "procgen-v3": PROCGEN_V3_ID,
               "lab-v4": LAB_V4_ID, "warehouse-v4": WAREHOUSE_V4_ID,
               "procgen-v4": PROCGEN_V4_ID}


class PolicyError(ValueError):
    """Bad policy / evaluation option (one-line message)."""


def make_env(name: str, **options: Any) -> RelockEnv:
    """A `RelockEnv` for an alias ("lab", "warehouse", "procgen"), a registered id or a
    scenario ("procgen" is `sim.envs.procgen.ProcgenEnv`: each reset's seed picks its layout;
    "procgen:N" is layout N, whatever the seed).

    A built-in scenario name gets the scene (`SCENE_FIELDS`: start pose, crop) of
    `relock/Warehouse-v1` if it names a warehouse, else that of `relock/Lab-v1` (the lab
    replicas share its geometry), with its own scenario, reader and antennas (not the ids'
    pins: Lab-v1's tilts, v1's dwells); a scenario file gets `EnvConfig`'s defaults (the
    registered ids' robot settings) and starts where its route does. A relock id of another
    version is refused.
    """
    env_id = ENV_ALIASES.get(name, name)
    if env_id in ENV_SPECS:
        return env_class(env_id)(**{**ENV_SPECS[env_id], **options})
    if env_id.startswith("relock/"):
        raise PolicyError(f"env {name!r}: not registered; the relock envs are "
                          f"{', '.join(ENV_SPECS)} (v0's episodes changed: see "
                          "sim.envs.relock_env's version history)")
    if name in scenarios.builtin():
        spec = ENV_SPECS[WAREHOUSE_ID if "warehouse" in name else LAB_ID]
        base = {k: v for k, v in spec.items()  # the scenario's own reader and antennas
                if k in SCENE_FIELDS and k != "antenna_tilts_deg"}
        return RelockEnv(**{**base, "scenario": name, **options})
    return RelockEnv(**{"scenario": name, **options})
