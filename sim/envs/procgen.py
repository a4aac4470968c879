"""`ProcgenEnv` (`relock/Procgen-v1`): `RelockEnv` on a procedural warehouse chosen at reset.

The layout of an episode is `scenarios.procgen.layout(k)` (scenario "procgen:k"), with k:

- `reset(options={"layout_seed": k})`: k;
- else, without `layout_seeds` (the registered id): `reset(seed=s)` gives layout s (so the
  seeds of `testbed policies --scenario procgen` pick the layouts), and a reset without a
  seed draws k from the env's generator over [0, 2^31);
- else (training, `layout_seeds=(lo, hi)`): every reset draws k uniformly from [lo, hi)
  with the env's generator (seeded by `reset(seed=...)` as usual), so a training range
  never touches the layouts outside it.

With the same seed, an episode on layout k is the episode of `RelockEnv(scenario=
"procgen:k")` (the seed's streams are not used to pick a given k). Every other option is
`RelockEnv`'s (`sim.envs.config.EnvConfig`); the scene options `scenario`, `start_pose`,
`crop_x_m` and `crop_y_m` are the layout's and are refused (the initial `scenario` may be
"procgen:k", the layout before the first reset). The start pose is the layout's route start
(`start_jitter_*` apply). The scenes of the last `layout_cache` layouts are kept, so
returning to a layout does not rebuild its world. Info (reset and step) carries
`layout_seed` besides `RelockEnv`'s keys.

Version history: v1 (scenarios.procgen v1): the first.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np

from scenarios import procgen
from sim.envs.config import EnvConfig
from sim.envs.errors import EnvError
from sim.envs.motion import Motion, make_motion
from sim.envs.observation import Observer
from sim.envs.relock_env import InfoType, ObsType, RelockEnv
from sim.envs.scene import EnvScene

#: Scene options a procedural env takes from its layout (refused as options).
_LAYOUT_FIELDS = ("start_pose", "crop_x_m", "crop_y_m")
#: The layouts `python -m sim.policies.train_ppo --env procgen` trains on by default,
#: [10^6, 2·10^6): every seed below 10^6 (and from 2·10^6) is held out for evaluation.
TRAIN_LAYOUTS = (1_000_000, 2_000_000)
#: Layouts a seedless reset draws from when no range is given: [0, 2^31).
_ANY_LAYOUT = (0, 2**31 - 1)


def _layout_seed(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) \
            or not 0 <= int(value) <= procgen.SEED_MAX:
        raise EnvError(f"{what} = {value!r}: expected an integer in [0, 2^63)")
    return int(value)


def _scenario_layout(name: str) -> int:
    if not name.startswith(procgen.PREFIX):
        raise EnvError(f"ProcgenEnv scenario = {name!r}: the layout comes from the reset; "
                       f"allowed only {procgen.PREFIX}N, the layout before the first reset")
    text = name[len(procgen.PREFIX):]
    if not (text.isascii() and text.isdigit()):
        raise EnvError(f"ProcgenEnv scenario = {name!r}: expected {procgen.PREFIX}N, N an "
                       "integer in [0, 2^63)")
    return _layout_seed(int(text), "ProcgenEnv scenario's N")


class ProcgenEnv(RelockEnv):
    """`RelockEnv` whose layout is procedural and chosen at every reset (module docstring).

    ``ProcgenEnv(layout_seeds=(lo, hi), layout_cache=4, **RelockEnv options)``.
    """

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 layout_seeds: tuple[int, int] | None = None, layout_cache: int = 4,
                 **options: Any) -> None:
        bad = [k for k in _LAYOUT_FIELDS if options.get(k) is not None
               or (config is not None and getattr(config, k) is not None)]
        if bad:
            raise EnvError(f"ProcgenEnv option {bad[0]}: set by each layout; allowed: none")
        if layout_seeds is not None:
            try:
                lo, hi = (int(x) if not isinstance(x, bool) else None for x in layout_seeds)
            except (TypeError, ValueError):
                lo = hi = None
            if lo is None or hi is None or not 0 <= lo < hi <= procgen.SEED_MAX + 1:
                raise EnvError(f"ProcgenEnv layout_seeds = {layout_seeds!r}: expected (lo, hi) "
                               "integers with 0 <= lo < hi <= 2^63 (the range [lo, hi))")
            layout_seeds = (lo, hi)
        if isinstance(layout_cache, bool) or not isinstance(layout_cache, int) \
                or layout_cache < 1:
            raise EnvError(f"ProcgenEnv layout_cache = {layout_cache!r}: expected an integer "
                           ">= 1")
        #: the range [lo, hi) every reset draws its layout from (None: the reset's seed)
        self.layout_seeds = layout_seeds
        self.layout_cache = layout_cache
        name = options.pop("scenario", None)
        if name is None and config is not None and config.scenario != EnvConfig().scenario:
            name = config.scenario
        first = _scenario_layout(name) if name is not None else \
            (layout_seeds[0] if layout_seeds is not None else 0)
        super().__init__(config, render_mode, **options,
                         scenario=f"{procgen.PREFIX}{first}")
        #: layout seed -> (config, scene, motion backend, observer), most recent last
        self._scenes: OrderedDict[int, tuple[EnvConfig, EnvScene, Motion, Observer]] = \
            OrderedDict({first: (self.cfg, self.scene, self.motion, self.observer)})
        #: the layout of the current (or, before the first reset, the next) episode
        self.layout_seed = first

    def _use_layout(self, k: int) -> None:
        """Make layout k the env's scene (built once, then kept among the last few)."""
        if k in self._scenes:
            self._scenes.move_to_end(k)
        else:
            cfg = self.cfg.model_copy(update={"scenario": f"{procgen.PREFIX}{k}"})
            scene = EnvScene(cfg)
            self._scenes[k] = (cfg, scene, make_motion(scene, cfg), Observer(scene, cfg))
            while len(self._scenes) > self.layout_cache:
                self._scenes.popitem(last=False)
        self.cfg, self.scene, self.motion, self.observer = self._scenes[k]
        self.layout_seed = k

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[ObsType, InfoType]:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                                 or seed < 0):
            raise EnvError(f"reset(seed={seed!r}): expected None or an integer >= 0")
        if options is not None and not isinstance(options, dict):
            raise EnvError(f"reset(options={options!r}): expected a dict or None")
        opts = dict(options or {})
        k = opts.pop("layout_seed", None)
        if opts:
            raise EnvError(f"reset(options=...): unknown option(s) {sorted(map(str, opts))}; "
                           "ProcgenEnv.reset takes layout_seed")
        if k is not None:
            k = _layout_seed(k, "reset(options={'layout_seed': ...})")
        if seed is not None:
            gym.Env.reset(self, seed=int(seed))  # seed the generator the layout is drawn from
        if k is None:
            if self.layout_seeds is not None:
                k = int(self.np_random.integers(*self.layout_seeds))
            elif seed is not None:
                k = int(seed)
            else:
                k = int(self.np_random.integers(*_ANY_LAYOUT))
        self._use_layout(k)
        obs, info = super().reset(seed=None)  # the generator is seeded (or continues)
        return obs, {**info, "layout_seed": self.layout_seed}

    def step(self, action: Any) -> tuple[ObsType, float, bool, bool, InfoType]:
        obs, r, term, trunc, info = super().step(action)
        return obs, r, term, trunc, {**info, "layout_seed": self.layout_seed}
