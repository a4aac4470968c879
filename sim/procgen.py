"""`testbed procgen`: write a procedural warehouse layout as a scenario file (and a top view).

    testbed procgen --seed N --out FILE.toml [--generator V] [--png FILE.png]
        [--param KEY=VALUE ...] [--force]

The layout is `scenarios.procgen.layout(N, params, version=V)` (generator V, default 1); the
file loads back equal (`testbed run FILE.toml`, `testbed policies --scenario FILE.toml`);
`procgen:N` (`procgen:vV:N`) names the same layout without a file wherever a scenario is
taken. `--param` sets a field of `scenarios.procgen.ProcgenParams` over generator V's preset
(a TOML value, e.g. `--param aisles=[1,1]`). Outputs never
replace a file that is not an earlier output of this command unless `--force`
(`sim.outputs.outdir.check_output_file`), and are written atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

import scenarios
from scenarios import procgen
from sim.clihelp import HelpFormatter, examples

#: Written into every PNG of `plot_layout` (how an earlier plot is recognised).
PNG_SOFTWARE = "relock-testbed procgen"

#: Fill colours of the materials in the top view.
_COLOURS = {"metal": "0.45", "wood": "#b5835a", "cardboard": "#d9b77e", "plastic": "#6fa8dc",
            "concrete": "0.65", "glass": "#cfe8f3", "drywall": "0.85"}


def world_tags(sc: scenarios.Scenario) -> scenarios.TagLayout:
    """The tags as `sim.world.build` places them (the scenario seed's "layout" stream)."""
    from sim.seeding import rngs

    return scenarios.tag_layout(sc, rngs(int(sc.seed))["layout"])


def plot_layout(sc: scenarios.Scenario, path: str | os.PathLike[str]) -> None:
    """Top view of a scenario: solids by material, tags, the route and the start pose."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    from sim.outputs.outdir import atomic_path

    sx, sy, _ = sc.space.room.size_m
    w_in = 8.0
    fig = Figure(figsize=(w_in, max(3.0, min(w_in * sy / sx, 12.0)) + 0.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Polygon([(0, 0), (sx, 0), (sx, sy), (0, sy)], closed=True, fill=False,
                         lw=2.5, ec="0.2"))
    for s in scenarios.solids(sc):
        if s.kind == "wall" and s.name.startswith(("wall_", "ceiling")):
            continue
        if s.kind == "rack" and "_post" in s.name:
            continue
        if s.kind == "rack" and not s.name.endswith("_board0"):
            continue  # one board per rack draws its footprint
        ax.add_patch(Polygon(s.corners_xy(), closed=True, fc=_COLOURS.get(s.material, "0.5"),
                             ec="0.3", lw=0.4, alpha=0.9 if s.kind != "rack" else 0.5))
    tags = world_tags(sc)
    if tags.ids:
        ax.scatter(tags.pos_m[:, 0], tags.pos_m[:, 1], s=5, c=tags.pos_m[:, 2], cmap="viridis",
                   vmin=0.0, vmax=max(float(tags.pos_m[:, 2].max()), 1.0), zorder=3,
                   label=f"{len(tags.ids)} tags (colour: height)")
    xy = scenarios.route_polyline(sc.route)
    ax.plot(xy[:, 0], xy[:, 1], "-", c="tab:red", lw=1.5, zorder=4,
            label=f"route {scenarios.polyline_length_m(xy):.1f} m")
    x0, y0 = xy[0]
    h = np.deg2rad(sc.route.heading_deg)
    r = sc.robot.footprint_radius_m
    ax.add_patch(Circle((x0, y0), r, fill=False, ec="tab:red", lw=1.2, zorder=4))
    ax.arrow(x0, y0, 0.6 * np.cos(h), 0.6 * np.sin(h), width=0.04, color="tab:red", zorder=5)
    ax.arrow(x0, y0, -0.45 * np.sin(h), 0.45 * np.cos(h), width=0.02, color="tab:green",
             zorder=5, label="antennas' side")
    ax.set_xlim(-0.3, sx + 0.3)
    ax.set_ylim(-0.3, sy + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{sc.name}: {len(sc.space.racks)} racks, {len(sc.space.clutter)} clutter, "
                 f"room {sx:.1f} × {sy:.1f} × {sc.space.room.size_m[2]:.1f} m", fontsize=9)
    ax.legend(fontsize=7, loc="upper right", framealpha=0.8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, metadata={"Software": PNG_SOFTWARE})


def is_plot_file(path: Path) -> bool:
    """Whether `path` is a PNG `plot_layout` wrote (its Software text chunk)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return head.startswith(b"\x89PNG") and PNG_SOFTWARE.encode() in head


def _params(items: list[str] | None, version: int = 1) -> procgen.ProcgenParams | None:
    """The generator parameters of `--param` items over `version`'s preset (None: none)."""
    if not items:
        return None
    data: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--param {item!r}: expected KEY=VALUE (a TOML value)")
        try:
            data[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            raise ValueError(f"--param {item!r}: {value!r} is not a TOML value "
                             "(e.g. 3, 0.5, [1, 2], \"metal\")") from None
    base = procgen.PRESETS[version].model_dump()
    unknown = [k for k in data if k not in base]
    # an unknown key is refused by the validation, naming the generator's keys
    return procgen.params_from_dict({**base, **data} if not unknown else data, "--param")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="testbed procgen", formatter_class=HelpFormatter,
                                 epilog=examples("testbed procgen --seed 7 --out wh7.toml "
                                                 "--png wh7.png",
                                                 "testbed run procgen:7 --out out/wh7"),
                                 description="Write a procedural warehouse layout as a "
                                             "scenario file.")
    ap.add_argument("--seed", type=int, required=True, metavar="N",
                    help="layout seed, an integer in [0, 2^63)")
    ap.add_argument("--out", required=True, metavar="FILE.toml", help="the scenario file")
    ap.add_argument("--generator", type=int, default=1, metavar="V",
                    help="generator version (scenarios.procgen.PRESETS: 1, the layouts of "
                         "relock/Procgen-v1..v3; 2, those of relock/Procgen-v4); default 1")
    ap.add_argument("--png", metavar="FILE.png", help="also draw the layout from above")
    ap.add_argument("--param", action="append", metavar="KEY=VALUE",
                    help="a generator parameter (scenarios.procgen.ProcgenParams), TOML value, "
                         "repeatable, e.g. --param aisles=[1,1]")
    ap.add_argument("--force", action="store_true",
                    help="overwrite --out / --png even if they are not earlier outputs")
    return ap


def cli_main(argv: list[str] | None = None) -> int:
    """`testbed procgen ...`; returns the exit status (2 on bad input)."""
    from sim.outputs.outdir import OutputError, atomic_write_text, check_output_file

    a = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        version = procgen.check_version(a.generator)
        params = _params(a.param, version)
        if not 0 <= a.seed <= procgen.SEED_MAX:
            raise ValueError(f"--seed {a.seed}: expected an integer in [0, 2^63)")
        out = check_output_file(a.out, kind="a procgen scenario file",
                                recognise=procgen.is_procgen_file, force=a.force)
        png = None
        if a.png is not None:
            png = check_output_file(a.png, kind="a procgen plot", recognise=is_plot_file,
                                    force=a.force, inputs=[out], what="--png")
        sc = procgen.layout(a.seed, params, version=version)
        atomic_write_text(out, procgen.toml_text(sc, params))
        if png is not None:
            plot_layout(sc, png)
        n_tags = len(world_tags(sc).ids)
        print(f"wrote {a.out}: {sc.description}, {n_tags} tags"
              + (f"; {a.png}" if png is not None else ""))
        return 0
    except (ValueError, OSError, OutputError) as exc:
        print(f"testbed procgen: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
