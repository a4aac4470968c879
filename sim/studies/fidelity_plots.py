"""Plots of `testbed fidelity`: real and simulated phase residuals of the same tags.

A residual here is a read's phase minus the free-space round-trip phase 4π/λ·|p̂ − a| to the
tag's joint estimate p̂, less the track's circular mean, unwrapped along the track: what the
estimator's point-source model leaves unexplained (pose error, multipath, polarisation,
antenna phase pattern, noise), as a function of the distance the antenna has travelled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from relock.io import EstimateTable, ReadTable
from relock.primitives import C0_M_S

#: Traces of at most this many tags are drawn.
TRACE_TAGS = 4


def residual_traces(table: ReadTable, est: EstimateTable, *, row: str = "fused",
                    min_reads: int = 20) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """{(tag, antenna): (path position [m] (N,), residual [rad] (N,))} against the `row`
    estimates (default the joint ones), for tracks of at least `min_reads` reads."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    etag = np.asarray(est.tag).astype(str)
    eant = np.asarray(est.antenna).astype(str)
    out: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    for i in np.flatnonzero(eant == row):
        p = np.array([est.x[i], est.y[i], est.z[i]], float)
        if not np.all(np.isfinite(p)):
            continue
        for a in np.unique(ant[tag == etag[i]]):
            m = np.flatnonzero((tag == etag[i]) & (ant == a))
            if m.size < min_reads:
                continue
            m = m[np.argsort(table.t_s[m], kind="stable")]
            pos = table.antenna_pos_m[m]
            k = 4 * np.pi * table.freq_hz[m] / C0_M_S
            e = np.angle(np.exp(1j * (table.phase_rad[m] - k * np.linalg.norm(pos - p, axis=1))))
            e = np.unwrap(np.angle(np.exp(1j * (e - np.angle(np.mean(np.exp(1j * e)))))))
            e = e - e.mean()
            s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1))]
            out[(str(etag[i]), str(a))] = (s, e)
    return out


def _base(tag: str) -> str:
    return tag.split("~s")[0]


def plot_comparison(comp: Any, path: str | Path) -> None:
    """PNG: residual traces of a few tags (real solid, simulated dashed, one panel per tag)
    and the pooled residual histograms of both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real_tr = residual_traces(comp.real, comp.real_est)
    sim_tr = residual_traces(comp.sim, comp.sim_est)
    sim0 = {(_base(t), a): v for (t, a), v in sim_tr.items() if t.endswith("~s0")}
    common = sorted({t for t, _ in real_tr} & {t for t, _ in sim0},
                    key=lambda t: -sum(len(v[0]) for (tt, _), v in real_tr.items() if tt == t))
    tags = common[:TRACE_TAGS]
    fig = plt.figure(figsize=(13, 3.0 * (1 + (len(tags) + 1) // 2)))
    gs = fig.add_gridspec(1 + (len(tags) + 1) // 2, 2)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, t in enumerate(tags):
        ax = fig.add_subplot(gs[j // 2, j % 2])
        ants = sorted({a for tt, a in real_tr if tt == t} | {a for tt, a in sim0 if tt == t})
        for c, a in enumerate(ants):
            col = colors[c % len(colors)]
            if (t, a) in real_tr:
                ax.plot(*real_tr[(t, a)], color=col, lw=1.0, label=f"real ant {a}")
            if (t, a) in sim0:
                ax.plot(*sim0[(t, a)], color=col, lw=1.0, ls="--", label=f"sim ant {a}")
        ax.set_title(f"tag …{t[-6:]}", fontsize=9)
        ax.set_xlabel("path position along the track [m]")
        ax.set_ylabel("residual [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    ax = fig.add_subplot(gs[-1, :])
    for lab, tr, col in (("real", real_tr, "k"), ("sim", sim_tr, "tab:red")):
        if tr:
            r = np.concatenate([e for _, e in tr.values()])
            rms = float(np.sqrt(np.mean(r**2)))
            ax.hist(r, bins=np.linspace(-3, 3, 121).tolist(), density=True, histtype="step",
                    color=col, lw=1.5, label=f"{lab}: {len(tr)} tracks, rms {rms:.2f} rad")
    ax.set_xlabel("residual against the joint estimate [rad]")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{comp.table.dataset}: real (solid) vs simulated replica (dashed)"
                 f"{comp.table.note}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
