"""Study `density`: the highest usable robot speed against tag density, on any scenario.

Each trial takes one scenario (a built-in name or a TOML file), scales its banner and shelf
populations to a density (`scenarios.density.at_density`: tags per m² of the face they are on,
by the populations' own grids), sets the robot's speed (the duration follows from the route)
and the reader variant, simulates the world, the drive and the reader (MuJoCo, ray-cast
channel, Gen2 MAC) and localises a random sample of the tags with the robot's fused
estimator ("ours" of `sim.settings.methods`: joint fusion of every antenna, calibrated CI;
true antenna poses unless `pose_source = "slam"`).

Measured per trial: reads per second in all and per tag, the tags in the beam (powered by the
port in use, averaged over the reader's schedule segments) and the MAC's slot efficiency; of
all tags, the share heard; of the sampled tags, the share reliable, and of those the 3D error
and the CI coverage (the true position inside the CI95 box on all three axes).

A (density, speed) cell is *usable* when its share of reliable tags, made non-increasing in
speed at each density (`monotone_fit`: slower driving never costs reads, so a rise with speed
is sampling noise), is at least `usable.min_reliable` times the reference
(`usable.reference`: "best", the highest such share of the same scenario and reader variant —
the tags this robot can localise at all; "tags": every tag) and the coverage of its reliable
tags is at least `usable.min_coverage`. The highest usable speed of a density is the highest
swept speed with it and every slower swept speed usable (0: not even the slowest).

Reader variants are one factor at a time: the scenario's reader, then each other value of
each swept dimension (session/target, RF mode, Q strategy, antenna set, dwell) with the
others at their first value.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

import scenarios
from scenarios.density import at_density, densities
from sim.outputs.outdir import atomic_path

from .common import pyplot, write_csv
from .engine import Trial, seed_for
from .runner import StudyError

NAME = "density"
DESCRIPTION = ("highest usable robot speed vs tag density (tags per m² of the tagged face) on "
               "any scenario, with the fused robot and the calibrated CI; reader sessions, "
               "RF modes, Q strategy, antennas and dwell one at a time")
TRIAL_FN = "sim.studies.density:run_trial"

#: RF modes by name: (Miller M, BLF [Hz], Tari [s], divide ratio) ("scenario": the file's).
RF_MODES: dict[str, tuple[int, float, float, str]] = {
    "FM0-640k": (1, 640e3, 6.25e-6, "64/3"),
    "M2-320k": (2, 320e3, 12.5e-6, "64/3"),
    "M4-256k": (4, 256e3, 25e-6, "64/3"),
    "M4-320k": (4, 320e3, 20e-6, "64/3"),
    "M8-160k": (8, 160e3, 25e-6, "64/3"),
}
SESSIONS = ("S0/A", "S0/AB", "S1/A", "S1/AB", "S2/A", "S2/AB", "S3/A", "S3/AB")
#: Each trial simulates in chunks of this many seconds (bounded memory per call).
CHUNK_S = 5.0


class Usable(BaseModel):
    """When a (density, speed) cell counts as usable (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: 0.75 of the best: 17 points below a best share of 68 %, four times the sampling
    #: noise of 150 scored tags (± 4 points), so noise does not decide a cell.
    min_reliable: float = Field(0.75, gt=0.0, le=1.0)
    reference: Literal["best", "tags"] = "best"
    min_coverage: float = Field(0.9, ge=0.0, le=1.0)


class Config(BaseModel):
    """Resolved configuration of the density study."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: Built-in names or TOML files (`--scenario`); their banner and shelf tags are scaled.
    scenarios: tuple[str, ...] = ("single_v",)
    densities_per_m2: tuple[float, ...] = (10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
                                           2000.0)
    speeds_cm_s: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0, 30.0)
    #: "scenario" (the file's) or SESSION/TARGET, e.g. "S1/A", "S2/AB".
    sessions: tuple[str, ...] = ("scenario", "S1/A", "S2/AB", "S2/A")
    #: "scenario" or a name of RF_MODES.
    rf_modes: tuple[str, ...] = ("scenario", "FM0-640k", "M2-320k", "M8-160k")
    #: "scenario", "dynamic" (the Q-algorithm) or "fixed:Q" (Q 0..15 in every round).
    q_strategies: tuple[str, ...] = ("scenario", "fixed:4")
    #: "all" (the scenario's sequence) or antenna ids joined by "+", e.g. "1+3".
    antennas: tuple[str, ...] = ("all", "1")
    #: "scenario" or the reader's dwell per antenna port [s].
    dwells_s: tuple[float | Literal["scenario"], ...] = ("scenario", 1.0)
    iterations: int = Field(1, ge=1)
    pose_source: Literal["gt", "slam"] = "gt"
    method: Literal["ours", "paper"] = "ours"
    #: Tags localised per trial (a uniform random sample; all of them if fewer).
    score_tags: int = Field(200, ge=10)
    #: A density needing more tags than this is left out (named in the summary).
    max_tags: int = Field(100_000, ge=1)
    usable: Usable = Usable()

    @field_validator("densities_per_m2", "speeds_cm_s")
    @classmethod
    def _positive_sorted(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v or any(not x > 0 for x in v):
            raise ValueError("needs at least one value, all > 0")
        return tuple(sorted(set(v)))

    @field_validator("sessions")
    @classmethod
    def _sessions(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [s for s in v if s != "scenario" and s not in SESSIONS]
        if bad or not v:
            raise ValueError(f"{bad[0] if bad else 'empty'}: allowed 'scenario' or one of "
                             f"{', '.join(SESSIONS)}")
        return v

    @field_validator("rf_modes")
    @classmethod
    def _modes(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [s for s in v if s != "scenario" and s not in RF_MODES]
        if bad or not v:
            raise ValueError(f"{bad[0] if bad else 'empty'}: allowed 'scenario' or one of "
                             f"{', '.join(RF_MODES)}")
        return v

    @field_validator("q_strategies")
    @classmethod
    def _q(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for s in v:
            ok = s in ("scenario", "dynamic")
            if s.startswith("fixed:"):
                q = s.split(":", 1)[1]
                ok = q.isdigit() and 0 <= int(q) <= 15
            if not ok:
                raise ValueError(f"{s}: allowed 'scenario', 'dynamic' or 'fixed:Q' (Q 0..15)")
        if not v:
            raise ValueError("needs at least one value")
        return v

    @field_validator("antennas", "dwells_s")
    @classmethod
    def _nonempty(cls, v: tuple) -> tuple:
        if not v:
            raise ValueError("needs at least one value")
        return v


PRESETS = {
    "quick": Config(densities_per_m2=(10.0, 25.0, 50.0, 100.0, 250.0, 1000.0, 2000.0),
                    speeds_cm_s=(0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 30.0), sessions=("scenario",),
                    rf_modes=("scenario",), q_strategies=("scenario",), antennas=("all",),
                    dwells_s=("scenario",), score_tags=150, max_tags=15_000),
    "full": Config(iterations=2),
}


# ------------------------------------------------------------------ variants and trials
def variants(cfg: Config) -> list[tuple[str, dict[str, Any]]]:
    """(label, reader overrides as dotted scenario keys) of each reader variant, one factor
    at a time from the first value of every dimension."""
    dims: list[list[tuple[str, dict[str, Any]]]] = [
        [(_session_label(s), _session_ov(s)) for s in cfg.sessions],
        [(_mode_label(m), _mode_ov(m)) for m in cfg.rf_modes],
        [(_q_label(q), _q_ov(q)) for q in cfg.q_strategies],
        [(_ant_label(a), _ant_ov(a)) for a in cfg.antennas],
        [(_dwell_label(d), _dwell_ov(d)) for d in cfg.dwells_s],
    ]
    base: dict[str, Any] = {}
    names: list[str] = []
    for d in dims:
        base.update(d[0][1])
        if d[0][0]:
            names.append(d[0][0])
    out = [(", ".join(names) or "scenario's reader", base)]
    for d in dims:
        for label, ov in d[1:]:
            out.append((label, {**base, **ov}))
    return out


def _session_label(s: str) -> str:
    return "" if s == "scenario" else s


def _session_ov(s: str) -> dict[str, Any]:
    if s == "scenario":
        return {}
    sess, target = s.split("/")
    return {"reader.gen2.session": sess, "reader.gen2.target": target}


def _mode_label(m: str) -> str:
    return "" if m == "scenario" else m


def _mode_ov(m: str) -> dict[str, Any]:
    if m == "scenario":
        return {}
    miller, blf, tari, dr = RF_MODES[m]
    return {"reader.gen2.miller_m": miller, "reader.gen2.blf_hz": blf,
            "reader.gen2.tari_s": tari, "reader.gen2.divide_ratio": dr}


def _q_label(q: str) -> str:
    return "" if q == "scenario" else ("Q-algorithm" if q == "dynamic" else f"fixed Q {q[6:]}")


def _q_ov(q: str) -> dict[str, Any]:
    if q == "scenario":
        return {}
    if q == "dynamic":
        return {"reader.gen2.q_strategy": "dynamic"}
    return {"reader.gen2.q_strategy": "fixed", "reader.gen2.q_initial": int(q[6:])}


def _ant_label(a: str) -> str:
    return "" if a == "all" else f"antennas {a}"


def _ant_ov(a: str) -> dict[str, Any]:
    return {} if a == "all" else {"reader.antenna_sequence": a.split("+")}


def _dwell_label(d: float | str) -> str:
    return "" if d == "scenario" else f"dwell {d:g} s"


def _dwell_ov(d: float | str) -> dict[str, Any]:
    return {} if d == "scenario" else {"reader.antenna_dwell_s": float(d),
                                       "reader.port_switch": "dwell"}


class DensityStudyError(StudyError):
    """A scenario or reader variant the study cannot use (one line)."""


def scenario_data(name: str) -> tuple[str, dict[str, Any]]:
    """(label, the scenario as data without its derived duration)."""
    try:
        sc = scenarios.load(name)
    except scenarios.ScenarioError as exc:
        raise DensityStudyError(f"--scenario {name}: {exc}") from None
    label = Path(name).stem if name.endswith(".toml") else name
    data = sc.model_dump(mode="json")
    data.pop("duration_s", None)  # derived again from the route at each speed
    return label, data


def build_scenario(data: dict[str, Any], density_per_m2: float, speed_cm_s: float,
                   reader: dict[str, Any], seed: int) -> scenarios.Scenario:
    """The scenario of one trial: `data` with the reader overrides, speed and seed, its
    populations at the density. ScenarioError (one line) if that is not possible."""
    d = copy.deepcopy({k: v for k, v in data.items() if k != "duration_s"})  # params intact
    ov = dict(reader)
    ov["robot.speed_mps"] = speed_cm_s / 100.0
    ov["seed"] = int(seed) % (2**31 - 1)
    scenarios.apply_overrides(d, ov, root="the scenario")
    sc = at_density(scenarios.from_dict(d, "the density study's scenario"), density_per_m2)
    scenarios.check_scenario(sc)
    return sc


def _plan(cfg: Config) -> Iterator[tuple[int, str, dict, str, dict, int, float, str]]:
    """(scenario index, label, data, variant label, reader overrides, density index, density,
    why it is left out or "") of every swept (scenario, variant, density). The lowest density
    must make a valid scenario (else the scenario or variant is at fault: DensityStudyError);
    a higher one is left out when its grids, the resource budget or `max_tags` refuse it."""
    vs = variants(cfg)
    seen: set[str] = set()
    for si, name in enumerate(cfg.scenarios):
        label, data = scenario_data(name)
        if label in seen:  # two files of one name: tell them apart by path
            label = name
        seen.add(label)
        for vlabel, reader in vs:
            for di, rho in enumerate(cfg.densities_per_m2):
                why = ""
                try:  # at the slowest speed: the longest run, the largest budget
                    sc = build_scenario(data, rho, cfg.speeds_cm_s[0], reader, 0)
                    n = sum(d.n_tags for d in densities(sc))
                    if n > cfg.max_tags:
                        why = f"{n:.0f} tags > max_tags = {cfg.max_tags}"
                except scenarios.ScenarioError as exc:
                    why = str(exc)
                if why and di == 0:
                    raise DensityStudyError(f"scenario {label}, {vlabel}, {rho:g} tags/m²: "
                                            f"{why}")
                yield si, label, data, vlabel, reader, di, rho, why


def left_out(cfg: Config) -> list[tuple[str, str, float, str]]:
    """(scenario, variant, density, why) of each swept density the study leaves out."""
    try:
        return [(lb, vl, rho, why) for _, lb, _, vl, _, _, rho, why in _plan(cfg) if why]
    except DensityStudyError:  # a scenario file gone since the trials ran
        return []


def trials(cfg: Config, seed: int) -> list[Trial]:
    out = []
    for si, label, data, vlabel, reader, di, rho, why in _plan(cfg):
        if why:
            continue
        for v in cfg.speeds_cm_s:
            for it in range(cfg.iterations):
                p = {"scenario": label, "scenario_data": data, "variant": vlabel,
                     "reader": reader, "density_per_m2": float(rho), "speed_cm_s": float(v),
                     "iteration": it, "pose_source": cfg.pose_source, "method": cfg.method,
                     "score_tags": cfg.score_tags}
                # same seed for every speed and variant: same layout, offsets, noise
                out.append(Trial(p, seed_for(seed, si, di, it)))
    # the costliest first (tags x simulated seconds ~ density / speed), so that the workers
    # do not wait on the densest, slowest trials at the end (longest-processing-time order)
    out.sort(key=lambda t: -t.params["density_per_m2"] / t.params["speed_cm_s"])
    return out


# ------------------------------------------------------------------ one trial
def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Simulate one (scenario, variant, density, speed) and score a sample of its tags."""
    # the full loop on use: the parent process that only plans trials never loads it
    import relock
    from sim import seeding
    from sim.motion import simulate_motion
    from sim.radio.host import run_faults
    from sim.radio.reader import RawReads, Reader
    from sim.settings import methods
    from sim.testbed.simulate import antenna_pose_fn, read_table, tag_truth
    from sim.world import build

    sc = build_scenario(params["scenario_data"], params["density_per_m2"],
                        params["speed_cm_s"], params["reader"], seed)
    pops = [p for p in densities(sc) if p.kind != "explicit"]
    rngs = seeding.rngs(int(sc.seed))
    world = build(sc, rngs["layout"])
    ids, pos = tag_truth(world)
    if params.get("pose_source", "gt") == "slam":
        from sim import testbed

        sim_ = testbed.simulate(sc)
        from sim.settings import slam_config

        res = testbed.run_slam_on(sim_.motion, sim_.rngs["slam"], slam_config(sc))
        raw = sim_.raw
        table = testbed.read_table(sim_.raw, res.trajectory, sim_.world.T_base_antenna)
        reader = None
    else:
        motion = simulate_motion(sc, world, rngs, cast_scans=False)
        reader = Reader(world, sc.reader, rngs["reader"],
                        faults=run_faults(sc, list(world.antenna_ids), motion.still_windows()))
        poses = antenna_pose_fn(motion.trajectory_gt, list(world.antenna_ids),
                                world.T_base_antenna)
        parts = [reader.advance(min(sc.duration_s, t), poses)
                 for t in np.arange(CHUNK_S, sc.duration_s + CHUNK_S, CHUNK_S)]
        raw = RawReads.concat(parts) if len(parts) > 1 else parts[0]
        table = read_table(raw, motion.trajectory_gt, world.T_base_antenna)
    n = len(ids)
    dur = float(sc.duration_s)
    out: dict[str, Any] = {
        "n_tags": n, "duration_s": dur, "n_reads": len(raw.t_s),
        "tags_per_m2": float(sum(p.n_tags for p in pops) / max(sum(p.area_m2 for p in pops),
                                                                1e-12)),
        "reads_per_s": len(raw.t_s) / dur,
        "reads_per_s_per_tag": len(raw.t_s) / dur / max(n, 1),
        "heard_share": float(np.unique(np.asarray(raw.tag)).size / max(n, 1)),
    }
    if reader is not None:
        slots = reader.mac.slots
        out["tags_in_beam"] = reader.n_powered_sum / max(reader.n_segments, 1)
        out["slot_efficiency"] = float(slots[1] / max(slots.sum(), 1))
    # a uniform sample of the tags, localised with the scenario's method
    pick = np.sort(np.random.default_rng(seed).choice(n, min(n, int(params["score_tags"])),
                                                      replace=False))
    chosen = ids[pick]
    sub = table.select(np.isin(np.asarray(table.tag), chosen))
    reads_of = {t: 0 for t in chosen.tolist()}
    for t, k in zip(*np.unique(np.asarray(sub.tag), return_counts=True)):
        reads_of[str(t)] = int(k)
    out["n_scored"] = len(chosen)
    out["scored_reads"] = [reads_of[t] for t in chosen.tolist()]
    rel_err: list[float] = []
    rel_cov: list[bool] = []
    if len(sub.t_s):
        m = methods(sc)[params.get("method", "ours")]
        est = relock.locate(sub, fuse=m.fuse, ci_threshold_m=sc.estimator.ci_threshold_m,
                            ci_method=m.ci_method, config=m.config, tag_side=m.tag_side)
        rows = np.flatnonzero(np.asarray(est.antenna) == "fused")
        if rows.size == 0:  # one antenna: its own rows are the robot's answer
            rows = np.arange(len(est.tag))
        truth = dict(zip(ids.tolist(), pos))
        tag = np.asarray(est.tag)
        xyz = np.stack([np.asarray(est.x), np.asarray(est.y), np.asarray(est.z)], 1)
        ci = np.stack([np.asarray(est.ci_x), np.asarray(est.ci_y), np.asarray(est.ci_z)], 1)
        ok = np.asarray(est.reliable, bool)
        for r in rows[ok[rows]]:
            e = xyz[r] - truth[str(tag[r])]
            rel_err.append(float(np.linalg.norm(e)))
            rel_cov.append(bool(np.all(np.abs(e) <= ci[r])))
    out["n_reliable"] = len(rel_err)
    out["reliable_err_m"] = rel_err
    out["reliable_covered"] = rel_cov
    return out


# ------------------------------------------------------------------ aggregation
def aperture_limit_cm_s(sc: scenarios.Scenario) -> float:
    """The speed [cm/s] at which an antenna travels λ/4 (of the carrier's mean wavelength)
    while the reader serves the other ports: (λ/4) / the time per schedule cycle a port is
    off (the most of any port). inf with one port (it reads all the time); NaN when the
    reader switches port at round ends (`reader.port_switch`: no fixed cycle)."""
    if sc.reader.port_switch != "dwell":
        return math.nan
    seq = sc.reader.antenna_sequence or tuple(a.id for a in sc.robot.antennas)
    dwell = {a: sc.reader.port(a)[2] for a in seq}
    cycle = sum(dwell[a] for a in seq)
    off = max(cycle - dwell[a] * seq.count(a) for a in set(seq))
    lam = 299_792_458.0 / float(np.mean(sc.reader.channels_hz))
    return 100.0 * lam / 4 / off if off > 0 else math.inf


def aggregate(cfg: Config, records: list[dict]) -> list[dict[str, Any]]:
    """One row per (scenario, variant, density, speed), pooled over iterations."""
    cells: dict[tuple, list[dict]] = {}
    limit: dict[tuple, float] = {}
    for r in records:
        p = r["params"]
        cells.setdefault((p["scenario"], p["variant"], p["density_per_m2"], p["speed_cm_s"]),
                         []).append(r["result"])
        if (p["scenario"], p["variant"]) not in limit:
            limit[(p["scenario"], p["variant"])] = (
                aperture_limit_cm_s(build_scenario(p["scenario_data"], p["density_per_m2"],
                                                   p["speed_cm_s"], p["reader"], 0))
                if "scenario_data" in p else math.nan)
    rows = []
    for (scn, var, rho, v), res in cells.items():
        n_scored = sum(x["n_scored"] for x in res)
        err = np.concatenate([np.asarray(x["reliable_err_m"], float) for x in res])
        cov = np.concatenate([np.asarray(x["reliable_covered"], bool) for x in res])
        reads = np.concatenate([np.asarray(x["scored_reads"], float) for x in res])
        row: dict[str, Any] = {
            "scenario": scn, "variant": var, "density_per_m2": rho, "speed_cm_s": v,
            "tags_per_m2": float(np.mean([x["tags_per_m2"] for x in res])),
            "n_tags": float(np.mean([x["n_tags"] for x in res])),
            "reads_per_s": float(np.mean([x["reads_per_s"] for x in res])),
            "reads_per_s_per_tag": float(np.mean([x["reads_per_s_per_tag"] for x in res])),
            "tags_in_beam": _mean_of(res, "tags_in_beam"),
            "slot_efficiency": _mean_of(res, "slot_efficiency"),
            "heard_share": float(np.mean([x["heard_share"] for x in res])),
            "reads_per_scored_tag_median": float(np.median(reads)) if reads.size else math.nan,
            "n_scored": n_scored, "n_reliable": int(err.size),
            "reliable_share": err.size / max(n_scored, 1),
            "coverage": float(cov.mean()) if cov.size else math.nan,
            "err_median_m": float(np.median(err)) if err.size else math.nan,
            "err_p90_m": float(np.percentile(err, 90)) if err.size else math.nan,
            "iterations": len(res),
            "aperture_limit_cm_s": limit[(scn, var)],
        }
        rows.append(row)
    order = {s: i for i, s in enumerate(dict.fromkeys(r["params"]["scenario"] for r in records))}
    vorder = {v: i for i, (v, _) in enumerate(variants(cfg))}
    rows.sort(key=lambda r: (order[r["scenario"]], vorder.get(r["variant"], 99),
                             r["density_per_m2"], r["speed_cm_s"]))
    _mark_usable(cfg, rows)
    return rows


def _mean_of(res: list[dict], key: str) -> float:
    v = [x[key] for x in res if key in x]
    return float(np.mean(v)) if v else math.nan


def monotone_fit(y: list[float], w: list[float]) -> list[float]:
    """The non-increasing sequence closest to y in weighted least squares (pool adjacent
    violators): the share of reliable tags over rising speeds, whose noise may not
    increase with speed."""
    blocks: list[list[float]] = []  # [weighted mean, weight, count]
    for yi, wi in zip(y, w):
        blocks.append([float(yi), max(float(wi), 1e-12), 1])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            b = blocks.pop()
            a = blocks[-1]
            a[0] = (a[0] * a[1] + b[0] * b[1]) / (a[1] + b[1])
            a[1] += b[1]
            a[2] += b[2]
    return [b[0] for b in blocks for _ in range(int(b[2]))]


def _mark_usable(cfg: Config, rows: list[dict]) -> None:
    """Add `fitted_share` (the share of reliable tags made non-increasing in speed per
    density, `monotone_fit` weighted by tags scored), `reference_share`, `threshold_share`
    and `usable` to every cell row."""
    u = cfg.usable
    cols: dict[tuple, list[dict]] = {}
    for r in rows:
        cols.setdefault((r["scenario"], r["variant"], r["density_per_m2"]), []).append(r)
    for rs in cols.values():
        rs.sort(key=lambda r: r["speed_cm_s"])
        for r, f in zip(rs, monotone_fit([r["reliable_share"] for r in rs],
                                         [r["n_scored"] for r in rs])):
            r["fitted_share"] = f
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["variant"]), []).append(r)
    for rs in groups.values():
        ref = max(r["fitted_share"] for r in rs) if u.reference == "best" else 1.0
        for r in rs:
            r["reference_share"] = ref
            r["threshold_share"] = u.min_reliable * ref
            r["usable"] = bool(ref > 0 and r["fitted_share"] >= u.min_reliable * ref - 1e-12
                               and np.isfinite(r["coverage"])
                               and r["coverage"] >= u.min_coverage - 1e-12)


def highest_usable(rows: list[dict]) -> list[dict[str, Any]]:
    """Per (scenario, variant, density): the highest swept speed with it and every slower one
    usable (0: none), and the cell's numbers at that speed."""
    out = []
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["variant"], r["density_per_m2"]), []).append(r)
    for (scn, var, rho), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["speed_cm_s"])
        best = None
        for r in rs:
            if not r["usable"]:
                break
            best = r
        top = rs[-1]["speed_cm_s"]
        row = {"scenario": scn, "variant": var, "density_per_m2": rho,
               "tags_per_m2": rs[0]["tags_per_m2"], "n_tags": rs[0]["n_tags"],
               "max_speed_cm_s": best["speed_cm_s"] if best else 0.0,
               "at_top_of_sweep": bool(best is not None and best["speed_cm_s"] == top)}
        ref = best or rs[0]
        for k in ("reliable_share", "fitted_share", "coverage", "err_median_m",
                  "reads_per_scored_tag_median", "tags_in_beam", "reads_per_s", "threshold_share",
                  "aperture_limit_cm_s"):
            row[k] = ref[k]
        out.append(row)
    return out


# ------------------------------------------------------------------ plots
def _median_by_density(rs: list[dict]) -> Any:
    """med(field, density): the median of `field` over the rows at that swept density."""
    def med(field: str, d: float) -> float:
        return float(np.nanmedian([r[field] for r in rs if r["density_per_m2"] == d]))
    return med


def _panels(rows: list[dict]) -> list[tuple[str, str]]:
    return list(dict.fromkeys((r["scenario"], r["variant"]) for r in rows))


def _log_ticks(ax: Any, axis: str, values: list[float], fmt: str = "{:g}") -> None:
    """Ticks at the swept values, labelled plainly (no 10^k notation)."""
    from matplotlib.ticker import FixedLocator, NullLocator

    loc = FixedLocator(values)
    (ax.xaxis if axis == "x" else ax.yaxis).set_major_locator(loc)
    (ax.xaxis if axis == "x" else ax.yaxis).set_minor_locator(NullLocator())
    labels = [fmt.format(v) for v in values]
    if axis == "x":
        ax.set_xticklabels(labels)
    else:
        ax.set_yticklabels(labels)


def plot_curve(cfg: Config, use: list[dict], out_dir: Path) -> str:
    """Highest usable speed [cm/s] against density, one line per scenario and variant."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.4, 5.0))
    lo, hi = cfg.speeds_cm_s[0], cfg.speeds_cm_s[-1]
    floor = lo / 2.0  # where "not even the slowest speed" is drawn
    guided = False
    for i, key in enumerate(_panels(use)):
        rs = [u for u in use if (u["scenario"], u["variant"]) == key]
        x = np.array([u["tags_per_m2"] for u in rs])
        y = np.array([u["max_speed_cm_s"] or floor for u in rs])
        c = f"C{i % 10}"
        label = key[0] if len({k[1] for k in _panels(use)}) == 1 else f"{key[0]}: {key[1]}"
        ax.plot(x, y, "-", color=c, lw=1.5, label=label)
        ax.plot(x[y > floor], y[y > floor], "o", color=c, ms=5)
        none = np.array([u["max_speed_cm_s"] == 0 for u in rs])
        ax.plot(x[none], y[none], "v", color=c, ms=7, mfc="none")
        top = np.array([u["at_top_of_sweep"] for u in rs])
        ax.plot(x[top], y[top], "^", color=c, ms=7, mfc="none")
        inner = np.flatnonzero(~none & ~top)
        if inner.size and not guided:
            x0, y0 = x[inner[0]], y[inner[0]]
            gx = np.geomspace(x0, x.max(), 20)
            ax.plot(gx, y0 * x0 / gx, ":", color="0.3", lw=1.2,
                    label="∝ 1/density (read-rate sharing)")
            guided = True
    aps = sorted({u["aperture_limit_cm_s"] for u in use
                  if np.isfinite(u.get("aperture_limit_cm_s", math.nan))})
    for ap in aps[:1] if len(aps) == 1 else []:  # one line when all variants share it
        ax.axhline(ap, color="tab:red", ls="--", lw=1,
                   label=f"λ/4 per antenna cycle: {ap:.1f} cm/s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(hi, color="0.5", ls=":", lw=1)
    ax.axhline(lo, color="0.5", ls=":", lw=1)
    ax.text(1.0, hi, f" fastest swept {hi:g} cm/s", transform=ax.get_yaxis_transform(),
            va="center", ha="left", fontsize=7, color="0.35")
    ax.text(1.0, lo, f" slowest swept {lo:g} cm/s", transform=ax.get_yaxis_transform(),
            va="center", ha="left", fontsize=7, color="0.35")
    xs = sorted({u["tags_per_m2"] for u in use})
    ax.set_xlim(xs[0] / 1.3, xs[-1] * 1.3)
    ax.set_ylim(floor / 1.4, hi * 1.4)
    for ln in ax.get_lines():  # the guide stays inside the axes
        ln.set_clip_on(True)
    _log_ticks(ax, "y", [floor, *cfg.speeds_cm_s])
    ax.set_yticklabels(["none"] + [f"{v:g}" for v in cfg.speeds_cm_s])
    _log_ticks(ax, "x", [float(round(x)) for x in xs], "{:.0f}")
    ax.set_xlabel("tag density [tags per m² of the tagged face]")
    ax.set_ylabel("highest usable speed [cm/s]")
    u = cfg.usable
    ref = "of the best share reached" if u.reference == "best" else "of all tags"
    ax.set_title(f"usable: reliable ≥ {u.min_reliable:.0%} {ref}, CI coverage ≥ "
                 f"{u.min_coverage:.0%}\n(▽ none usable, △ usable at the fastest swept speed)",
                 fontsize=8)
    ax.grid(True, which="major", alpha=0.3)
    n_leg = len(ax.get_legend_handles_labels()[1])
    fig.set_size_inches(7.4, 4.6 + 0.16 * math.ceil(n_leg / 2))
    fig.tight_layout(rect=(0, 0.04 + 0.035 * math.ceil(n_leg / 2), 1, 1))
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=2,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    with atomic_path(out_dir / "density_curve.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return "density_curve.png"


def _edges(v: list[float]) -> np.ndarray:
    """Cell edges (n + 1,) around log-spaced centres v (n,)."""
    lv = np.log(np.asarray(v, float))
    if lv.size == 1:
        return np.exp(np.array([lv[0] - 0.5, lv[0] + 0.5]))
    mid = (lv[1:] + lv[:-1]) / 2
    return np.exp(np.concatenate([[2 * lv[0] - mid[0]], mid, [2 * lv[-1] - mid[-1]]]))


def plot_heatmap(cfg: Config, rows: list[dict], use: list[dict], out_dir: Path) -> str:
    """Share of tags reliable over speed × density per scenario and variant, with contours at
    the usable threshold and at half the reference, the usable boundary, and cells whose CI
    coverage fails marked."""
    plt = pyplot()
    keys = _panels(rows)
    ncol = min(3, len(keys))
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 1.4, 3.9 * nrow),
                             squeeze=False)
    mesh = None
    for k, key in enumerate(keys):
        ax = axes[k // ncol, k % ncol]
        rs = [r for r in rows if (r["scenario"], r["variant"]) == key]
        dens = sorted({r["density_per_m2"] for r in rs})
        spd = sorted({r["speed_cm_s"] for r in rs})
        Z = np.full((len(spd), len(dens)), np.nan)
        Zf = Z.copy()  # the fitted share: its contours are the usable rule's
        bad_cov = np.zeros_like(Z, bool)
        xs = np.zeros(len(dens))
        for r in rs:
            i, j = spd.index(r["speed_cm_s"]), dens.index(r["density_per_m2"])
            Z[i, j] = r["reliable_share"]
            Zf[i, j] = r["fitted_share"]
            xs[j] = r["tags_per_m2"]
            cov = r["coverage"]
            bad_cov[i, j] = bool(np.isfinite(cov) and cov < cfg.usable.min_coverage)
        mesh = ax.pcolormesh(_edges(list(xs)), _edges(spd), Z, cmap="viridis", vmin=0, vmax=1,
                             shading="flat")
        thr = rs[0]["threshold_share"]
        ref = rs[0]["reference_share"]
        if len(dens) > 1 and len(spd) > 1:
            X, Y = np.meshgrid(xs, spd)
            for level, style in ((thr, "-"), (0.5 * ref, "--")):
                if np.nanmin(Zf) < level < np.nanmax(Zf):
                    ax.contour(X, Y, Zf, levels=[level], colors="w", linestyles=style,
                               linewidths=1.4)
        iy, ix = np.nonzero(bad_cov)
        ax.plot(xs[ix], np.asarray(spd)[iy], "x", color="tab:red", ms=6, mew=1.5,
                label=f"CI coverage < {cfg.usable.min_coverage:.0%}")
        us = [u for u in use if (u["scenario"], u["variant"]) == key]
        ux = [u["tags_per_m2"] for u in us if u["max_speed_cm_s"] > 0]
        uy = [u["max_speed_cm_s"] for u in us if u["max_speed_cm_s"] > 0]
        ax.plot(ux, uy, "o-", color="tab:orange", ms=4, lw=1.5, label="highest usable speed")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _log_ticks(ax, "x", [float(round(x)) for x in xs], "{:.0f}")
        _log_ticks(ax, "y", spd)
        ax.set_xlabel("tags per m² of the tagged face")
        ax.set_ylabel("robot speed [cm/s]")
        ax.set_title(f"{key[0]}: {key[1]}", fontsize=8)
        ax.tick_params(axis="x", labelsize=7, labelrotation=45)
    for k in range(len(keys), nrow * ncol):
        axes[k // ncol, k % ncol].set_visible(False)
    from matplotlib.lines import Line2D

    u = cfg.usable
    ref_txt = "the best cell's" if u.reference == "best" else "all tags'"
    handles = [
        Line2D([], [], color="0.3", ls="-", lw=1.4,
               label=f"contour: usable threshold ({u.min_reliable:.0%} of {ref_txt} share)"),
        Line2D([], [], color="0.3", ls="--", lw=1.4, label="contour: half the best share"),
        Line2D([], [], color="tab:red", ls="", marker="x", ms=6, mew=1.5,
               label=f"reliable tags' CI coverage < {u.min_coverage:.0%}"),
        Line2D([], [], color="tab:orange", marker="o", ms=4, lw=1.5,
               label="highest usable speed"),
    ]
    fig.tight_layout(rect=(0, 0.1 / nrow, 0.88, 1))
    if mesh is not None:
        cax = fig.add_axes((0.9, 0.3, 0.015, 0.6))
        fig.colorbar(mesh, cax=cax, label="share of tags reliable")
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=7, frameon=False,
               bbox_to_anchor=(0.44, 0.0))
    with atomic_path(out_dir / "density_heatmap.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return "density_heatmap.png"


def plot_rates(cfg: Config, rows: list[dict], out_dir: Path) -> str:
    """What the MAC gives: reads per second in all, tags in the beam, and reads per second of
    one tag in the beam, against density (medians over the swept speeds)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11.5, 3.5))
    for i, key in enumerate(_panels(rows)):
        rs = [r for r in rows if (r["scenario"], r["variant"]) == key]
        dens = sorted({r["density_per_m2"] for r in rs})
        med = _median_by_density(rs)
        x = [med("tags_per_m2", d) for d in dens]
        total = np.array([med("reads_per_s", d) for d in dens])
        beam = np.array([med("tags_in_beam", d) for d in dens])
        c = f"C{i % 10}"
        label = f"{key[0]}: {key[1]}"
        axes[0].plot(x, total, "o-", color=c, ms=4, label=label)
        axes[1].plot(x, beam, "o-", color=c, ms=4)
        axes[2].plot(x, total / np.maximum(beam, 1e-9), "o-", color=c, ms=4)
    axes[0].set_ylabel("reads per second, all tags")
    axes[1].set_ylabel("tags in the beam (powered, mean)")
    axes[2].set_ylabel("reads per second per tag in the beam")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("tags per m² of the tagged face")
        ax.grid(True, which="major", alpha=0.3)
        xs = sorted({r["tags_per_m2"] for r in rows})
        _log_ticks(ax, "x", [float(round(v)) for v in xs], "{:.0f}")
        ax.tick_params(axis="x", labelsize=7, labelrotation=45)
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].set_ylim(0, axes[0].get_ylim()[1] * 1.12)  # the line off the frame
    from matplotlib.ticker import FuncFormatter

    for ax in axes[1:]:
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    fig.suptitle("medians over the swept speeds", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.84, 1))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="center left",
               bbox_to_anchor=(0.845, 0.5), fontsize=7, frameon=False)
    with atomic_path(out_dir / "density_rates.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return "density_rates.png"


# ------------------------------------------------------------------ report
def _fmt(x: float, pct: bool = False, digits: int = 0) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    return f"{100 * x:.0f} %" if pct else f"{x:.{digits}f}"


def explain(rows: list[dict], use: list[dict]) -> list[str]:
    """Why the curve has its shape, in numbers of this run (one paragraph per panel)."""
    out = []
    for key in _panels(rows):
        rs = [r for r in rows if (r["scenario"], r["variant"]) == key]
        us = sorted([u for u in use if (u["scenario"], u["variant"]) == key],
                    key=lambda u: u["tags_per_m2"])
        dens = sorted({r["density_per_m2"] for r in rs})
        med = _median_by_density(rs)
        total = [med("reads_per_s", d) for d in dens]
        beam = [med("tags_in_beam", d) for d in dens]
        eff = [med("slot_efficiency", d) for d in dens]
        x = [med("tags_per_m2", d) for d in dens]
        per = [t / b if b and np.isfinite(b) and b > 0 else math.nan for t, b in zip(total, beam)]
        v = [u["max_speed_cm_s"] for u in us]
        flat = max(total) <= 1.3 * min(total)
        lines = [f"**{key[0]}, {key[1]}.** The reader's total read rate "
                 f"{'barely moves' if flat else 'varies'} with density: "
                 f"{min(total):.0f}–{max(total):.0f} reads/s from {x[0]:.0f} to {x[-1]:.0f} "
                 f"tags/m² (MAC slot efficiency {_fmt(np.nanmin(eff), True)}–"
                 f"{_fmt(np.nanmax(eff), True)}; framed ALOHA at the matched frame reaches "
                 "1/e ≈ 37 %, the Q-algorithm about 34 %"
                 + ("" if flat else "; lower: the session leaves tags silent, their flags "
                    "already inventoried, and slots empty") + "). "
                 "The tags in the beam (powered by the active antenna) grow with "
                 f"density, {beam[0]:.1f} → {beam[-1]:.0f}, so each of them is read "
                 f"{per[0]:.2g} → {per[-1]:.2g} times per second while in the beam: the "
                 "reader's rate is shared."]
        inside = [(xx, vv) for xx, vv, u in zip(x, v, us) if vv > 0 and not u["at_top_of_sweep"]]
        if len(inside) >= 2:
            lx, lv = np.log([p[0] for p in inside]), np.log([p[1] for p in inside])
            slope = float(np.polyfit(lx, lv, 1)[0]) if np.ptp(lx) > 0 else math.nan
            if slope < -0.5:
                lines.append(f"Where the limit lies inside the sweep, the highest usable speed "
                             f"falls as density^{slope:.2f} (−1 is pure read-rate sharing: a "
                             "tag needs a number of reads spread over its pass, and gets 1/N "
                             "of the reader's rate with N tags in the beam).")
            else:
                lines.append(f"The highest usable speed hardly depends on density here "
                             f"(density^{slope:.2f}): the read rate is not what limits it (a "
                             "session's flag persistence or the aperture is).")
        ap = rs[0].get("aperture_limit_cm_s", math.nan)
        if np.isfinite(ap):
            lines.append(f"Whatever the density, speeds above about {ap:.1f} cm/s lose the "
                         "phase: while the reader serves the other antenna ports, each "
                         "antenna travels more than λ/4 between its own reads, beyond which "
                         "the round-trip phase of consecutive reads cannot be unwrapped (λ/4 "
                         "of the carrier over the time a port is off per cycle; a shorter dwell "
                         "or fewer ports move it).")
        top = [u for u in us if u["at_top_of_sweep"]]
        if top:
            at = ", ".join(f"{u['tags_per_m2']:.0f}" for u in top)
            lines.append(f"At {at} tags/m² even "
                         "the fastest swept speed is usable: few tags share the reader, and "
                         "the limit lies above the sweep (set by the λ/4 phase step between "
                         "reads of one antenna and by the dwell cycle, not by the MAC).")
        none = [u for u in us if u["max_speed_cm_s"] == 0]
        if none:
            at = ", ".join(f"{u['tags_per_m2']:.0f}" for u in none)
            k = [u["reads_per_scored_tag_median"] for u in none]
            span = f"{min(k):.0f}" if min(k) == max(k) else f"{min(k):.0f}–{max(k):.0f}"
            if max(k) <= 3:
                lines.append(f"At {at} tags/m² nothing is usable: a tag answers about once "
                             f"per pass (a median {span} reads): a single-target session "
                             "holds its flag (S2/S3 while the tag stays powered, S1 for its "
                             "persistence), so the reads a tag needs never come.")
            elif rs[0]["reference_share"] == 0:
                lines.append(f"At {at} tags/m² nothing is reliable at any speed although a "
                             f"tag collects a median {span} reads at the slowest: the "
                             "geometry, not the read rate, is at fault (one antenna on a "
                             "straight pass, for one, leaves a tag's angle around the path "
                             "unresolved; antennas at several heights fix it).")
            else:
                k_ok = [u["reads_per_scored_tag_median"] for u in us if u["max_speed_cm_s"] > 0]
                least = min(k_ok) if k_ok else math.inf
                few = [u for u in none if u["reads_per_scored_tag_median"] < least]
                many = [u for u in none if u["reads_per_scored_tag_median"] >= least]
                for grp, text in ((few, "too many tags share each second of reads"),
                                  (many, "a tag collects as many reads as where the robot "
                                   "is usable, yet fewer tags are reliable: reads alone do "
                                   "not set the limit there (see the heatmap)")):
                    if not grp:
                        continue
                    kk = [u["reads_per_scored_tag_median"] for u in grp]
                    sp = f"{min(kk):.0f}" if min(kk) == max(kk) else f"{min(kk):.0f}–{max(kk):.0f}"
                    where = ", ".join(f"{u['tags_per_m2']:.0f}" for u in grp)
                    lines.append(f"At {where} tags/m² not even the slowest swept speed is "
                                 f"usable: {text} (a median {sp} reads per tag over the pass "
                                 "at the slowest speed).")
        ok = [u for u in us if u["max_speed_cm_s"] > 0]
        if ok:
            k = [u["reads_per_scored_tag_median"] for u in ok]
            span = f"{min(k):.0f}" if min(k) == max(k) else f"{min(k):.0f}–{max(k):.0f}"
            lines.append(f"At the highest usable speed a tag collects a median {span} reads "
                         "over the pass (all antennas).")
        out.append(" ".join(lines))
    return out


def _source(cfg: Config) -> str:
    pose = "true antenna poses" if cfg.pose_source == "gt" else "SLAM antenna poses"
    return (f"full simulations (MuJoCo world, ray-cast reader, Gen2 MAC; {pose}); method "
            f"'{cfg.method}' of each scenario (`sim.settings.methods`: fused over every "
            f"antenna, {'calibrated' if cfg.method == 'ours' else 'the paper'} CI); "
            f"{cfg.score_tags} tags localised per trial (a uniform sample); "
            f"{cfg.iterations} iteration(s)")


def report(cfg: Config, records: list[dict], out_dir: Path) -> str:
    rows = aggregate(cfg, records)
    use = highest_usable(rows)
    write_csv(out_dir / "density.csv", rows)
    write_csv(out_dir / "density_usable.csv", use)
    pngs = [plot_curve(cfg, use, out_dir), plot_heatmap(cfg, rows, use, out_dir),
            plot_rates(cfg, rows, out_dir)]
    u = cfg.usable
    ref = ("the best share any cell of the same scenario and variant reaches" if
           u.reference == "best" else "all tags (a share of 1)")
    lines = [
        "",
        f"Source: {_source(cfg)}. Density: tags per m² of the face they are on (a banner's "
        "front; both long sides of a rack, lowest to highest carton), set by scaling each "
        "banner's and carton's tag grid; explicit tags stay.",
        "",
        f"**Usable** (`--set usable.min_reliable=…`, `usable.reference=best|tags`, "
        f"`usable.min_coverage=…`): a share of tags reliable at least {u.min_reliable:.0%} "
        f"of {ref}, and at "
        f"least {u.min_coverage:.0%} of the reliable tags inside their CI95 box on all three "
        "axes. The share of reliable tags is first made non-increasing in speed at each "
        "density (pool-adjacent-violators, weighted by tags scored: driving slower never "
        "costs reads, so a rise with speed is sampling noise); the highest usable speed is "
        "the fastest swept speed with it and every slower one usable.",
        "",
        *([] if len(variants(cfg)) > 1 else [
            "Reader variants, one factor at a time: `--full` (sessions S1/A, S2/AB, S2/A; RF "
            "modes FM0-640k, M2-320k, M8-160k; fixed Q 4; antenna 1 alone; 1 s dwell) or "
            "e.g. `--set 'sessions=[\"scenario\",\"S1/A\",\"S2/A\"]'`.", ""]),
        "## Highest usable speed per density",
        "",
        "| scenario | reader | tags/m² | tags | highest usable [cm/s] | reliable (fitted) "
        "| threshold | coverage | median error [cm] | reads/tag | tags in beam |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for x in use:
        sp = ("none" if x["max_speed_cm_s"] == 0 else f"{x['max_speed_cm_s']:g}"
              + (" (top of sweep)" if x["at_top_of_sweep"] else ""))
        lines.append(
            f"| {x['scenario']} | {x['variant']} | {x['tags_per_m2']:.0f} | {x['n_tags']:.0f} | "
            f"{sp} | {_fmt(x['reliable_share'], True)} ({_fmt(x['fitted_share'], True)}) | "
            f"{_fmt(x['threshold_share'], True)} | "
            f"{_fmt(x['coverage'], True)} | {_fmt(100 * x['err_median_m'], digits=1)} | "
            f"{_fmt(x['reads_per_scored_tag_median'])} | {_fmt(x['tags_in_beam'], digits=1)} |")
    lines += ["", "(reliable, coverage, error, reads per tag: at the highest usable speed, or at "
              "the slowest when none is usable.)", ""]
    out_ = left_out(cfg)
    if out_:
        lines += ["Left out (`--set max_tags=…` or fewer densities):", ""]
        lines += [f"- {lb}, {vl}, {rho:g} tags/m²: {why}" for lb, vl, rho, why in out_]
        lines.append("")
    lines += ["## Why the curve has this shape", ""]
    for para in explain(rows, use):
        lines += [para, ""]
    lines += ["## Share of tags reliable (rows: speed [cm/s], columns: tags/m²)", ""]
    for key in _panels(rows):
        rs = [r for r in rows if (r["scenario"], r["variant"]) == key]
        dens = sorted({r["density_per_m2"] for r in rs})
        spd = sorted({r["speed_cm_s"] for r in rs})
        cell = {(r["speed_cm_s"], r["density_per_m2"]): r for r in rs}
        xs = [cell[(spd[0], d)]["tags_per_m2"] for d in dens]
        lines += [f"{key[0]}, {key[1]} (* usable):", "",
                  "| cm/s | " + " | ".join(f"{x:.0f}" for x in xs) + " |",
                  "|---|" + "---|" * len(dens)]
        for v in spd:
            cells = []
            for d in dens:
                r = cell.get((v, d))
                cells.append("—" if r is None else _fmt(r["reliable_share"], True)
                             + ("*" if r["usable"] else ""))
            lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"Files: density.csv (every cell), density_usable.csv, {', '.join(pngs)}."]
    return "\n".join(lines)
