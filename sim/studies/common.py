"""Helpers shared by the studies: scoring estimates, grouping records, CSV and plots."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

import relock
from relock.core import LocateConfig
from relock.io import EstimateTable, ReadTable
from relock.unwrap import UnwrapConfig
from sim.outputs.outdir import atomic_write_text

from .apertures import CampaignAperture

#: A route of the lab campaign: "V" (one turn) or "S" (a slalom).
Route = Literal["V", "S"]

#: Percentiles reported by the distribution studies (Figs 18, 19, 21 of the paper).
PERCENTILES = (25, 50, 75, 99)


def score(est: EstimateTable, tag_ids: np.ndarray, tag_pos_m: np.ndarray, antenna: str
          ) -> dict[str, np.ndarray]:
    """Per-tag errors and CIs (T,) of the estimate rows of one antenna id (or "fused").

    Returns err_x/err_y/err_z (absolute, m), err_3d (m), ci_x/ci_y/ci_z/ci_max (95% half
    widths, m; inf when unsolved) and ok (bool: row present, status "ok", finite position).
    Tags without a row get NaN errors, inf CIs and ok False.
    """
    T = len(tag_ids)
    out = {k: np.full(T, np.nan) for k in ("err_x", "err_y", "err_z", "err_3d")}
    out.update({k: np.full(T, np.inf) for k in ("ci_x", "ci_y", "ci_z", "ci_max")})
    out["ok"] = np.zeros(T, dtype=bool)
    sel = np.flatnonzero(np.asarray(est.antenna) == antenna)
    if sel.size == 0:
        return out
    index = {t: i for i, t in enumerate(tag_ids)}
    rows = np.array([index.get(t, -1) for t in np.asarray(est.tag)[sel]])
    keep = rows >= 0
    sel, rows = sel[keep], rows[keep]
    pos = np.stack([np.asarray(est.x)[sel], np.asarray(est.y)[sel], np.asarray(est.z)[sel]], 1)
    d = np.abs(pos - tag_pos_m[rows])
    out["err_x"][rows], out["err_y"][rows], out["err_z"][rows] = d[:, 0], d[:, 1], d[:, 2]
    out["err_3d"][rows] = np.linalg.norm(pos - tag_pos_m[rows], axis=1)
    ci = np.stack([np.asarray(est.ci_x)[sel], np.asarray(est.ci_y)[sel],
                   np.asarray(est.ci_z)[sel]], 1)
    ci = np.where(np.isfinite(ci), ci, np.inf)
    out["ci_x"][rows], out["ci_y"][rows], out["ci_z"][rows] = ci[:, 0], ci[:, 1], ci[:, 2]
    out["ci_max"][rows] = ci.max(axis=1)
    out["ok"][rows] = (np.asarray(est.status)[sel] == "ok") & np.isfinite(pos).all(axis=1)
    return out


def jsonable(values: np.ndarray) -> list[float]:
    """Float list for a record (inf/NaN kept; the store writes them as JSON extensions)."""
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def group(records: Iterable[Mapping[str, Any]], keys: Sequence[str]) -> dict[tuple, list[dict]]:
    """Records grouped by the tuple of their params[k] for k in keys (insertion ordered)."""
    out: dict[tuple, list[dict]] = {}
    for r in records:
        out.setdefault(tuple(r["params"][k] for k in keys), []).append(dict(r))
    return out


def pooled(recs: Sequence[Mapping[str, Any]], field: str) -> np.ndarray:
    """Concatenation of a list-valued result field over records."""
    parts = [np.asarray(r["result"][field], dtype=np.float64) for r in recs]
    return np.concatenate(parts) if parts else np.zeros(0)


def finite_mean(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def finite_median(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def percentiles(x: np.ndarray) -> dict[str, float]:
    """p25/p50/p75/p99 of the finite values (NaN when there are none)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {f"p{p}_m": float("nan") for p in PERCENTILES}
    v = np.percentile(x, PERCENTILES)
    return {f"p{p}_m": float(q) for p, q in zip(PERCENTILES, v)}


def _atomic_write(path: Path, data: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, data)


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Rows (dicts) to CSV, atomically; columns = union of keys in first-seen order, missing
    cells empty; floats written with repr."""
    buf = io.StringIO()
    if rows:
        names = list(dict.fromkeys(k for r in rows for k in r))
        w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n", restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    _atomic_write(Path(path), buf.getvalue())


def write_text(path: Path, text: str) -> None:
    _atomic_write(Path(path), text)


def write_json(path: Path, obj: Any) -> None:
    _atomic_write(Path(path), json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def flat_records(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One CSV row per record: key, seed, params, scalar results (list fields dropped)."""
    rows = []
    for r in records:
        row: dict[str, Any] = {"key": r["key"], "seed": r["seed"]}
        row.update({k: v for k, v in r["params"].items() if not isinstance(v, list | dict)})
        row.update({k: v for k, v in r["result"].items() if not isinstance(v, list)})
        rows.append(row)
    return rows


def pyplot() -> ModuleType:
    """matplotlib.pyplot on the headless Agg backend."""
    # matplotlib (~0.2 s) on use: study trials that draw nothing never load it
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def fmt_cm(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{100 * x:.1f}"


class EstimatorOptions(BaseModel):
    """How the studies call ``relock.locate`` (beyond fuse / ci_threshold_m).

    Defaults: the paper's estimator on synthetic reads — no half-wave (pi) ambiguity search
    (the synthetic reader has none) and no outlier trimming (the paper trims nothing;
    the two-ray deviation piles up near its extremes, where a trimmer cuts good reads).
    None keeps relock's own default.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    pi_ambiguity: str | None = "off"
    outlier_passes: int | None = Field(0, ge=0)
    gap_fraction: float | None = Field(None, gt=0.0, le=2.0)  # unwrap split, x lambda/4
    ci_method: str = "paper"


class CampaignStudyConfig(BaseModel):
    """Fields every lab-campaign study shares: the synthetic aperture, the estimator options,
    where the reads come from (full testbed runs or synthetic apertures) and, for the testbed,
    which antenna poses the estimator sees."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    aperture: CampaignAperture = CampaignAperture()
    estimator: EstimatorOptions = EstimatorOptions()
    source: Literal["testbed", "synthetic"] = "testbed"
    pose_source: Literal["gt", "slam"] = "gt"  # testbed: true or SLAM antenna poses

    #: Fields that apply to one source only (the synthetic aperture; the testbed's poses):
    #: `testbed study --set` refuses one under the other source instead of ignoring it.
    SOURCE_ONLY: ClassVar[dict[str, str]] = {"aperture": "synthetic", "pose_source": "testbed"}


def estimator_params(o: EstimatorOptions) -> dict[str, Any]:
    """Options as trial params; fields left at a None default are omitted, so adding such an
    option later keeps the keys (and the finished results) of existing studies."""
    d = o.model_dump(mode="json")
    return {k: v for k, v in d.items()
            if not (v is None and type(o).model_fields[k].default is None)}


def locate(table: ReadTable, est_opts: Mapping[str, Any] | EstimatorOptions | None,
           **kw: Any) -> EstimateTable:
    """``relock.locate(table, **kw)`` with the unwrap options of ``est_opts`` applied."""
    o = EstimatorOptions.model_validate(dict(est_opts or {})) if not isinstance(
        est_opts, EstimatorOptions) else est_opts
    unwrap_kw: dict[str, Any] = {k: v for k, v in (("pi_ambiguity", o.pi_ambiguity),
                                                   ("outlier_passes", o.outlier_passes),
                                                   ("gap_fraction", o.gap_fraction))
                                 if v is not None}
    config = None
    if unwrap_kw:
        config = LocateConfig(unwrap=dataclasses.replace(UnwrapConfig(), **unwrap_kw))
    return relock.locate(table, ci_method=o.ci_method, config=config, **kw)
