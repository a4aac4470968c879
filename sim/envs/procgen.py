"""`ProcgenEnv` (`relock/Procgen-v1` .. `-v4`): `RelockEnv` on a procedural warehouse chosen at
reset; `ProcgenVectorEnv`, its vector entry point: N robots, each on its own layout.

The layout of an episode is `scenarios.procgen.layout(k, version=V)` (scenario "procgen:k"
for generator v1, "procgen:vV:k" for later ones), V being the generator version of the
initial scenario's name (`relock/Procgen-v4`: "procgen:v2:0", generator v2; the other ids
and the bare `ProcgenEnv()`: v1), with k:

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
(`start_jitter_*` apply). The scenes of the last `layout_cache` layouts are kept (each with
its `sim.envs.core.EnvCore`), so returning to a layout does not rebuild its world. Info
(reset and step) carries `layout_seed` besides `RelockEnv`'s keys.

Vectorised (`gymnasium.make_vec(PROCGEN_ID, num_envs=N, vectorization_mode=
"vector_entry_point")`): `ProcgenVectorEnv`, `sim.envs.vector.RelockVectorEnv`'s API with
the same options as `ProcgenEnv`. Robot i is `ProcgenEnv` seeded with seed + i (layout
s + i by the rules above, or drawn from its own generator), and every autoreset draws its
next layout as that env's seedless reset would. `reset(options={"layout_seed": k})` puts
every robot reset on layout k; a sequence of N seeds gives robot i layout k[i]. In fast
fidelity every robot, whatever its layout, is row i of one mixed `sim.envs.core.EnvCore`
(`ProcgenCores`): each batched call spans all of them (the motion and the observation's
lidar against each robot's own layout's boxes, one tracker whose groups hold each robot's
own tags, one reward and observation pass), and their readers are one mixed
`sim.radio.reader.ReaderBatch` (one MAC walk call per segment round, one channel call for
all their reads and one for all their powered sets, each link against its own layout's
tags, walls and clutter). The scenes of the last `layout_cache` layouts are kept besides
those the robots run in. Full fidelity (and ``mix_layouts=False``, for comparisons: the
same episodes) keeps a core per layout, the readers still in one batch. Info carries
``layout_seed`` (N,) besides the vector env's keys.

Version history: v1 (scenarios.procgen v1): the first; v2 (`relock/Procgen-v2`): the same
layouts and episodes, v2's reward weights; v3 (`relock/Procgen-v3`): the same layouts, v2's
weights, the readers switching port at round ends (`sim.envs.relock_env`'s history); v4
(`relock/Procgen-v4`): v3's reward and readers on generator v2's layouts (the start lane
drawn across the aisle).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from scenarios import procgen
from scenarios.loader import ScenarioError
from sim.envs.config import EnvConfig
from sim.envs.core import EnvCore, SceneSlot, StepResult
from sim.envs.errors import EnvError
from sim.envs.geometry import AntennaMounts, BatchTrack
from sim.envs.relock_env import InfoType, ObsType, RelockEnv, check_seed
from sim.envs.scene import EnvScene
from sim.envs.vector import RelockVectorEnv
from sim.radio.reader import BatchReads, ReaderBatch, ReaderError

__all__ = ["TRAIN_LAYOUTS", "ProcgenCores", "ProcgenEnv", "ProcgenVectorEnv"]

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


def _scenario_layout(name: str) -> tuple[int, int]:
    """(generator version, layout) of the initial scenario name."""
    if not name.startswith(procgen.PREFIX):
        raise EnvError(f"ProcgenEnv scenario = {name!r}: the layout comes from the reset; "
                       f"allowed only {procgen.PREFIX}N or {procgen.PREFIX}vV:N, the layout "
                       "before the first reset (and its generator version)")
    try:
        return procgen.parse_name(name)
    except ScenarioError as exc:
        raise EnvError(f"ProcgenEnv {exc}") from None


def procgen_options(config: EnvConfig | None, options: dict[str, Any],
                    layout_seeds: Any, layout_cache: Any
                    ) -> tuple[str, tuple[int, int] | None, int]:
    """Check a procedural env's constructor arguments; pops ``scenario`` from `options`.
    Returns (the first layout's scenario name, which names the generator version of every
    layout, `layout_seeds` as (lo, hi) or None, `layout_cache`)."""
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
    name = options.pop("scenario", None)
    if name is None and config is not None and config.scenario != EnvConfig().scenario:
        name = config.scenario
    if name is not None:
        version, first = _scenario_layout(name)
    else:
        version, first = 1, (layout_seeds[0] if layout_seeds is not None else 0)
    return procgen.layout_name(first, version), layout_seeds, layout_cache


def draw_layout(rng: np.random.Generator, seed: int | None,
                layout_seeds: tuple[int, int] | None) -> int:
    """The layout of a reset without the layout option (module docstring), drawn from the
    env's generator `rng` (seeded with `seed` already when one is given)."""
    if layout_seeds is not None:
        return int(rng.integers(*layout_seeds))
    if seed is not None:
        return int(seed)
    return int(rng.integers(*_ANY_LAYOUT))


def layout_config(cfg: EnvConfig, k: int) -> EnvConfig:
    """`cfg` (on a procedural layout) on layout k of the same generator version."""
    version = procgen.parse_name(cfg.scenario)[0]
    return cfg.model_copy(update={"scenario": procgen.layout_name(k, version)})


class ProcgenEnv(RelockEnv):
    """`RelockEnv` whose layout is procedural and chosen at every reset (module docstring).

    ``ProcgenEnv(layout_seeds=(lo, hi), layout_cache=4, **RelockEnv options)``.
    """

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 layout_seeds: tuple[int, int] | None = None, layout_cache: int = 4,
                 **options: Any) -> None:
        first, seeds, cache = procgen_options(config, options, layout_seeds, layout_cache)
        #: the range [lo, hi) every reset draws its layout from (None: the reset's seed)
        self.layout_seeds = seeds
        self.layout_cache = cache
        super().__init__(config, render_mode, **options, scenario=first)
        #: the generator version of every layout (`scenarios.procgen.PRESETS`)
        self.generator_version, k = procgen.parse_name(first)
        #: layout seed -> its core (scene, motion, readers, tracker), most recent last
        self._cores: OrderedDict[int, EnvCore] = OrderedDict({k: self.core})
        #: the layout of the current (or, before the first reset, the next) episode
        self.layout_seed = k

    def _use_layout(self, k: int) -> None:
        """Make layout k the env's core (built once, then kept among the last few)."""
        if k in self._cores:
            self._cores.move_to_end(k)
        else:
            self._cores[k] = EnvCore(layout_config(self.cfg, k), 1)
            while len(self._cores) > self.layout_cache:
                self._cores.popitem(last=False)
        core = self._cores[k]
        if core is not self.core:
            self.core, self.cfg = core, core.cfg
            self._renderer = None  # drawn from the core's scene
        self.layout_seed = k

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[ObsType, InfoType]:
        check_seed(seed)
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
            k = draw_layout(self.np_random, None if seed is None else int(seed),
                            self.layout_seeds)
        self._use_layout(k)
        obs, info = super().reset(seed=None)  # the generator is seeded (or continues)
        return obs, {**info, "layout_seed": self.layout_seed}

    def step(self, action: Any) -> tuple[ObsType, float, bool, bool, InfoType]:
        obs, r, term, trunc, info = super().step(action)
        return obs, r, term, trunc, {**info, "layout_seed": self.layout_seed}


class _Group:
    """An `EnvCore` of one layout and which robot each of its rows holds (-1: free)."""

    def __init__(self, k: int, core: EnvCore) -> None:
        self.k, self.core = k, core
        self.robot = np.full(core.n, -1, np.int64)


_READ_FIELDS = tuple(f.name for f in fields(BatchReads))


def _read_fields(reads: BatchReads) -> list[np.ndarray]:
    """The arrays of `reads`, in `BatchReads`' field order."""
    return [getattr(reads, k) for k in _READ_FIELDS]


class ProcgenCores:
    """N robots on procedural layouts: in fast fidelity robot i is row i of the one mixed
    `EnvCore` (`mixed`, each row on its own layout: `sim.envs.core.SceneTable`); otherwise
    (full fidelity, ``mix_layouts=False``, or a layout whose robot or estimator settings do
    not fit the mixed core) each robot's episode is a row of an `EnvCore` of its layout
    (robots on one layout share a core while they fit in it; the idle cores of the last
    `layout_cache` layouts are kept). The core API `RelockVectorEnv` steps (`step`,
    `observe`, `info`, `started`, `ended`), plus `reset` with each robot's layout."""

    def __init__(self, cfg: EnvConfig, n: int, layout_cache: int, first: int,
                 mix_layouts: bool = True) -> None:
        self.cfg, self.n, self.layout_cache = cfg, n, layout_cache
        self.groups: list[_Group] = []  # cores holding at least one robot
        self.idle: OrderedDict[int, _Group] = OrderedDict()  # most recent last
        #: fast fidelity: the mixed core (robot i in its row i, each on its own layout) of
        #: every robot whose layout fits it (`SceneTable.fits`); the others (and every robot
        #: in full fidelity) run in a core of their layout
        self.mixed: _Group | None = None
        #: the scenes of the last `layout_cache` layouts the mixed core ran (and those it runs)
        self.slots: OrderedDict[int, SceneSlot] = OrderedDict()
        if cfg.fidelity == "fast" and mix_layouts:
            core = EnvCore(layout_config(cfg, first), n, mixed=True, key=first)
            assert core.table is not None
            self.mixed = _Group(first, core)
            self.slots[first] = core.table.slots[0]
        else:
            g = _Group(first, EnvCore(layout_config(cfg, first), 1))
            self.idle[id(g)] = g
            core = g.core
        self.space = core.space
        self.group_of: list[_Group | None] = [None] * n
        self.row_of = np.zeros(n, np.int64)
        self.layout = np.zeros(n, np.int64)  # each robot's layout (its last episode's)
        #: every robot's reader in row i (mixed worlds), built at the first step
        #: (`reader_batch`); with _no_batch (readers of other configs) each core runs its own
        self.readers: ReaderBatch | None = None
        #: False: each core runs its own robots' readers (the same reads; for comparisons)
        self.batch_readers = True
        self._no_batch = False
        self._stale: set[int] = set()  # robots whose reader changed since
        #: while the readers run: (every robot's true track, the antenna mounts), or None
        self._tracks: tuple[BatchTrack, AntennaMounts] | None = None
        self._compiled = False  # the readers' poses by the compiled kernel

    # ------------------------------------------------------------------ episodes
    def reset(self, rows: np.ndarray, generators: list[np.random.Generator],
              layouts: Sequence[int]) -> None:
        """New episodes for robots rows (k,) on layouts (k,), each drawing from its generator
        what `EnvCore.reset` draws."""
        rows = np.asarray(rows, np.int64)
        for i in rows.tolist():
            self._release(i)
        want: dict[int, list[int]] = {}
        mix_js: list[int] = []
        mix_slots: list[SceneSlot] = []
        m = self.mixed
        for j, k in enumerate(layouts):
            if m is not None:
                sl = self._slot(int(k))
                if m.core.table.fits(sl):  # type: ignore[union-attr]
                    i = int(rows[j])
                    m.robot[i] = i
                    self.group_of[i], self.row_of[i], self.layout[i] = m, i, int(k)
                    mix_js.append(j)
                    mix_slots.append(sl)
                    continue
            want.setdefault(int(k), []).append(j)
        if mix_js:
            assert m is not None
            if not any(g is m for g in self.groups):
                self.groups.append(m)
            m.core.reset(rows[mix_js], [generators[j] for j in mix_js], slots=mix_slots)
        todo: dict[int, tuple[_Group, list[int]]] = {}
        for k, js in want.items():
            for g in self._cores_of(k, len(js)):
                free = np.flatnonzero(g.robot < 0)[:len(js)].tolist()
                for r, j in zip(free, js[:len(free)]):
                    i = int(rows[j])
                    g.robot[r] = i
                    self.group_of[i], self.row_of[i], self.layout[i] = g, r, k
                    todo.setdefault(id(g), (g, []))[1].append(j)
                js = js[len(free):]
        for g, js in todo.values():
            g.core.reset(self.row_of[rows[js]], [generators[j] for j in js])
        self._stale.update(rows.tolist())
        self._evict()

    def _release(self, i: int) -> None:
        g = self.group_of[i]
        if g is None:
            return
        g.robot[self.row_of[i]] = -1
        self.group_of[i] = None
        if not (g.robot >= 0).any():
            self.groups.remove(g)
            if g is not self.mixed:
                self.idle[id(g)] = g

    def _slot(self, k: int) -> SceneSlot:
        """Layout k's scene for the mixed core: the one it runs or keeps, else built (the
        last `layout_cache` kept)."""
        sl = self.slots.get(k)
        if sl is None:
            assert self.mixed is not None and self.mixed.core.table is not None
            sl = next((s for s in self.mixed.core.table.slots if s.key == k), None) \
                or SceneSlot.build(layout_config(self.cfg, k), k)
        self.slots[k] = sl
        self.slots.move_to_end(k)
        while len(self.slots) > self.layout_cache:
            self.slots.popitem(last=False)
        return sl

    def _cores_of(self, k: int, m: int) -> list[_Group]:
        """Cores of layout k with room for m robots: those in use with free rows, then idle
        ones, then a new core for the rest (moved among the cores in use)."""
        out = [g for g in self.groups if g.k == k and (g.robot < 0).any()]
        room = sum(int((g.robot < 0).sum()) for g in out)
        for key, g in list(self.idle.items()):
            if room >= m:
                break
            if g.k == k:
                del self.idle[key]
                self.groups.append(g)
                out.append(g)
                room += g.core.n
        if room < m:
            g = _Group(k, EnvCore(layout_config(self.cfg, k), m - room))
            self.groups.append(g)
            out.append(g)
        return out

    def _evict(self) -> None:
        while len(self.idle) > self.layout_cache:
            self.idle.popitem(last=False)

    # ------------------------------------------------------------------ stepping
    def step(self, rows: np.ndarray, actions: np.ndarray) -> StepResult:
        """`EnvCore.step` of robots rows (k,), each on its core: every core's motion, then
        all the robots' readers in one batch (`reader_batch`), then every core's tracker,
        rewards and episode ends."""
        rows = np.asarray(rows, np.int64)
        k = rows.size
        out = StepResult(np.zeros(k), np.zeros((k, 5)), np.zeros(k, bool), np.zeros(k, bool),
                         np.zeros(k, bool), np.zeros(k, np.int64))
        by: dict[int, tuple[_Group, list[int]]] = {}
        for j, i in enumerate(rows.tolist()):
            g = self.group_of[i]
            assert g is not None, "reset() first"
            by.setdefault(id(g), (g, []))[1].append(j)
        batch = self.reader_batch()
        if batch is None:
            for g, js in by.values():
                res = g.core.step(self.row_of[rows[js]], actions[js])
                self._put(out, [js], [res])
            return out
        moved = []
        order: list[int] = []  # the robots' readers, core by core (each core's own order)
        for g, js in by.values():
            local = self.row_of[rows[js]]
            moved.append(g.core.move(local, actions[js]))
            order.extend(rows[js].tolist())
        robots = np.array(order, np.int64)
        t_end = np.empty(robots.size)
        self._stack_tracks(order, t_end)
        try:
            reads = batch.advance(t_end, self._poses, robots)
        finally:
            self._tracks = None
        self._ingest(reads, [g for g, _ in by.values()])
        jss, results = [], []
        for (g, js), mv in zip(by.values(), moved):
            jss.append(js)
            results.append(g.core.finish(self.row_of[rows[js]], mv))
        self._put(out, jss, results)
        return out

    @staticmethod
    def _put(out: StepResult, jss: list[list[int]], results: list[StepResult]) -> None:
        """Results of the cores (for the entries jss of `out`), into `out`."""
        at = np.concatenate([np.asarray(js, np.int64) for js in jss])
        for name in ("reward", "terms", "terminated", "truncated", "collided", "newly"):
            getattr(out, name)[at] = np.concatenate([getattr(r, name) for r in results])

    def reader_batch(self) -> ReaderBatch | None:
        """Every robot's episode reader in row i (robot i), one mixed
        `sim.radio.reader.ReaderBatch` kept up to date with the resets; None while a robot
        has no episode, or when the readers cannot batch (then each core runs its own)."""
        if self._no_batch or not self.batch_readers or any(g is None for g in self.group_of):
            return None
        try:
            if self.readers is None:
                rds = [g.core.feed.reader(int(r))  # type: ignore[union-attr]
                       for g, r in zip(self.group_of, self.row_of.tolist())]
                self.readers = ReaderBatch(rds, stack_macs=True, mixed=True)
                self._compiled = bool(self.group_of[0].core.feed.compiled)  # type: ignore[union-attr]
            else:
                for i in sorted(self._stale):
                    g = self.group_of[i]
                    assert g is not None
                    self.readers.set(i, g.core.feed.reader(int(self.row_of[i])))
        except ReaderError:
            self._no_batch, self.readers = True, None
            return None
        self._stale.clear()
        return self.readers

    def _stack_tracks(self, robots: list[int], t_end: np.ndarray) -> None:
        """Before the readers run: the true tracks of robots (k,) (each its core's row) in
        rows of one `BatchTrack` over all the robots, when every core has one antenna mount
        (`_poses` then evaluates every robot's poses in one pass), and each one's clock
        into t_end (k,)."""
        n = self.n
        m = self.mixed
        if m is not None and len(self.groups) == 1 and self.groups[0] is m:
            # every robot in the mixed core: its rows are the robots, its tracks theirs
            t_end[:] = m.core.t_s[robots]
            self._tracks = (m.core.motion.gt, m.core.scene.mounts)
            return
        m0 = None
        same = True
        W = 1
        for j, i in enumerate(robots):
            g = self.group_of[i]
            assert g is not None
            r = int(self.row_of[i])
            core = g.core
            t_end[j] = core.t_s[r]
            T = core.scene.mounts.T
            if m0 is None:
                m0 = T
            elif T is not m0 and not np.array_equal(T, m0):
                same = False
            W = max(W, int(core.motion.gt.cnt[r]))
        if not same or m0 is None:
            self._tracks = None
            return
        tr = BatchTrack(n, W)
        for i in robots:
            g = self.group_of[i]
            assert g is not None
            r = int(self.row_of[i])
            gt = g.core.motion.gt
            c = int(gt.cnt[r])
            tr.t[i, :c] = gt.t[r, :c]
            tr.p[i, :c] = gt.p[r, :c]
            tr.cnt[i] = c
        self._tracks = (tr, self.group_of[robots[0]].core.scene.mounts)  # type: ignore[union-attr]

    def _poses(self, row: np.ndarray, t_s: np.ndarray, col: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """The reader batch's poses (`sim.radio.reader.BatchPosesFn`): antenna column col[k]
        of robot row[k] along its true track at t_s[k] (what its core's feed gives: the
        robots' tracks stacked, `_stack_tracks`, or else from each core's feed)."""
        if self._tracks is not None:
            tr, mounts = self._tracks
            if self._compiled:
                from sim.envs.kernels import track_poses_at

                return track_poses_at(np.asarray(row, np.int64).reshape(-1),
                                      np.asarray(t_s, np.float64).reshape(-1),
                                      np.asarray(col, np.int64).reshape(-1), tr.t, tr.p,
                                      tr.cnt, mounts.T)
            return mounts.poses_at(tr.at(row, t_s), col)
        K = row.size
        pos, R = np.empty((K, 3)), np.empty((K, 3, 3))
        gid = {id(g): j for j, g in enumerate(self.groups)}
        at = np.array([gid[id(g)] if g is not None else -1 for g in self.group_of])[row]
        for j in np.unique(at).tolist():
            sel = np.flatnonzero(at == j)
            p, r = self.groups[j].core.feed.at_columns(self.row_of[row[sel]], t_s[sel],
                                                       col[sel])
            pos[sel], R[sel] = p, r
        return pos, R

    def _ingest(self, reads: BatchReads, groups: list[_Group]) -> None:
        """The batch's reads (grouped by robot, core by core) to each core's tracker, robot
        i's as its core's row."""
        if len(reads) == 0:
            return
        gid = {id(g): j for j, g in enumerate(groups)}
        of = np.array([gid.get(id(g), -1) for g in self.group_of], np.int64)
        at = of[reads.row]
        cut = np.flatnonzero(np.diff(at)) + 1
        rest = _read_fields(reads)[1:]
        local = self.row_of[reads.row]
        for a, b in zip([0, *cut.tolist()], [*cut.tolist(), at.size]):
            g = groups[int(at[a])]
            if a == 0 and b == at.size:
                part = BatchReads(local, *rest)
            else:
                part = BatchReads(local[a:b], *(v[a:b] for v in rest))
            g.core.feed.ingest(part)

    def observe(self) -> np.ndarray:
        """(N, size) float32 observations of every robot."""
        out = np.zeros((self.n, *self.space.shape), np.float32)
        for g in self.groups:
            live = g.robot >= 0
            out[g.robot[live]] = g.core.observe()[live]
        return out

    def info(self, newly: np.ndarray | None = None, collided: np.ndarray | None = None
             ) -> dict[str, np.ndarray]:
        """`EnvCore.info` of every robot (robots along the first axis) and ``layout_seed``."""
        out: dict[str, np.ndarray] = {}
        if self.groups:  # every core's info, its robots' rows, stacked key by key
            robots, infos = [], []
            for g in self.groups:
                live = g.robot >= 0
                inf = g.core.info()
                if live.all():
                    robots.append(g.robot)
                else:
                    robots.append(g.robot[live])
                    inf = {k: v[live] for k, v in inf.items()}
                infos.append(inf)
            at = np.concatenate(robots)
            for key, v in infos[0].items():
                out[key] = np.zeros((self.n, *v.shape[1:]), v.dtype)
                out[key][at] = np.concatenate([inf[key] for inf in infos])
        out["newly_reliable"] = np.zeros(self.n, np.int64) if newly is None else newly
        out["collided"] = np.zeros(self.n, bool) if collided is None else collided
        out["layout_seed"] = self.layout.copy()
        return out

    @property
    def started(self) -> np.ndarray:
        """(N,) whether each robot has an episode."""
        return np.array([g is not None and bool(g.core.started[r])
                         for g, r in zip(self.group_of, self.row_of.tolist())], bool)

    @property
    def ended(self) -> np.ndarray:
        """(N,) why each robot's episode ended ("" while it runs)."""
        return np.array([g.core.ended[r] if g is not None else ""
                         for g, r in zip(self.group_of, self.row_of.tolist())], dtype=object)

    def where(self, i: int) -> tuple[EnvCore, int]:
        """(core, row) of robot i's episode."""
        g = self.group_of[i]
        assert g is not None, "reset() first"
        return g.core, int(self.row_of[i])


class ProcgenVectorEnv(RelockVectorEnv):
    """N robots on procedural layouts (module docstring). Construct with ``num_envs``,
    `ProcgenEnv`'s ``layout_seeds`` and ``layout_cache``, and `RelockEnv`'s options."""

    core: ProcgenCores  # type: ignore[assignment]
    reset_options = ("layout_seed",)

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None,
                 render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, *,
                 layout_seeds: tuple[int, int] | None = None, layout_cache: int = 4,
                 mix_layouts: bool = True, **options: Any) -> None:
        first, seeds, cache = procgen_options(config, options, layout_seeds, layout_cache)
        if not isinstance(mix_layouts, bool):
            raise EnvError(f"ProcgenVectorEnv mix_layouts = {mix_layouts!r}: expected True "
                           "or False")
        #: False: a core per layout (as before the mixed core; the same episodes, for
        #: comparisons)
        self.mix_layouts = mix_layouts
        #: the range [lo, hi) every reset draws its layouts from (None: the reset's seeds)
        self.layout_seeds = seeds
        self.layout_cache = cache
        self._first = procgen.parse_name(first)[1]
        super().__init__(num_envs, config, render_mode, autoreset_mode, **options,
                         scenario=first)
        #: the generator version of every layout (`scenarios.procgen.PRESETS`)
        self.generator_version = procgen.parse_name(first)[0]
        self._renderers: dict[tuple[int, int], Any] = {}

    def robot_scene(self, i: int) -> EnvScene:
        """The static scene of robot i's episode: its layout's (after `reset`)."""
        core, row = self.core.where(i)
        return core.scene_of(row)

    def _make_core(self, n: int) -> ProcgenCores:  # type: ignore[override]
        return ProcgenCores(self.cfg, n, self.layout_cache, self._first, self.mix_layouts)

    def _reset_rows(self, rows: np.ndarray, seeds: list[int | None] | None = None,
                    options: dict[str, Any] | None = None) -> None:
        n = self.num_envs
        given = (options or {}).get("layout_seed")
        what = "reset(options={'layout_seed': ...})"
        fixed: list[int | None]
        if given is None:
            fixed = [None] * n
        elif isinstance(given, int | np.integer) and not isinstance(given, bool):
            fixed = [_layout_seed(given, what)] * n
        elif isinstance(given, Sequence | np.ndarray) and not isinstance(given, str) \
                and len(given) == n:
            fixed = [_layout_seed(v, what) for v in given]
        else:
            raise EnvError(f"{what}: {given!r}: expected a layout seed or a sequence of "
                           f"{n}, integers in [0, 2^63)")
        gens = self._generators(rows)
        seeds = seeds if seeds is not None else [None] * rows.size
        layouts = [fixed[i] if fixed[i] is not None else draw_layout(g, s, self.layout_seeds)
                   for i, g, s in zip(rows.tolist(), gens, seeds)]
        self.core.reset(rows, gens, layouts)
        self._autoreset[rows] = False

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One top-down frame (H, W, 3) uint8 per robot with render_mode "rgb_array"."""
        if self.render_mode != "rgb_array":
            return None
        from sim.envs.render import TopDown

        frames = []
        live = {id(g.core) for g in self.core.groups}
        self._renderers = {k: v for k, v in self._renderers.items() if k[0] in live}
        for i in range(self.num_envs):
            core, row = self.core.where(i)
            scene = core.scene_of(row)
            key = (id(core), id(scene))
            r = self._renderers.get(key)
            if r is None or r.core is not core or r.scene is not scene:
                r = self._renderers[key] = TopDown(core, scene=scene)
            frames.append(r.frame(row))
        return tuple(frames)
