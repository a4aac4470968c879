"""Tag density of a scenario's populations, and the same scenario at another density.

The density of a population is its tags per m² of the face they are stuck on, as an antenna
beam sees it: a banner's front (width × height); the two long sides of each rack of a
`shelves` population (length × the height from its lowest carton's bottom to its highest
carton's top; its tags alternate between the sides). `at_density(sc, tags_per_m2)` scales
every banner and shelf population to that density by its own rule (a banner's `rows × cols`
grid, a carton's `rows × cols` grid), keeping its aspect; explicit tags stay as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scenarios.layout import rack_solids
from scenarios.loader import ScenarioError
from scenarios.schema import BannerTags, ExplicitTags, Scenario, ShelfTags

#: Most tags per banner side and per carton side (`BannerTags`, `ShelfTags` grid bounds).
BANNER_MAX, CARTON_MAX = 200, 100


@dataclass(frozen=True)
class PopulationDensity:
    """One tag population: its index in `scenario.tags`, kind, tags, face area [m²]
    (0 for explicit tags) and tags per m² (nan for explicit tags)."""

    index: int
    kind: str
    n_tags: float  # expected count (a shelf `fill` below 1 draws the boxes)
    area_m2: float

    @property
    def tags_per_m2(self) -> float:
        return self.n_tags / self.area_m2 if self.area_m2 > 0 else math.nan


def _shelf_faces(sc: Scenario, popn: ShelfTags) -> tuple[int, float, float, float]:
    """(tagged boxes, face area [m²], carton face width, height [m]) of a shelf population."""
    racks = {r.name: r for r in sc.space.racks}
    boxes, area, w, h = 0, 0.0, 0.0, 0.0
    for name in popn.racks or tuple(racks):
        _, bx = rack_solids(racks[name])
        if not bx:
            continue
        lo = min(float(c[2] - s[2] / 2) for c, s, _ in bx)
        hi = max(float(c[2] + s[2] / 2) for c, s, _ in bx)
        boxes += len(bx)
        area += 2 * racks[name].length_m * (hi - lo)
        w, h = float(bx[0][1][0]), float(bx[0][1][2])
    return boxes, area, w, h


def densities(sc: Scenario) -> list[PopulationDensity]:
    """Tags, face area and density of each tag population (`scenario.tags` order)."""
    banners = {b.name: b for b in sc.space.banners}
    out = []
    for i, popn in enumerate(sc.tags):
        if isinstance(popn, BannerTags):
            b = banners[popn.banner]
            out.append(PopulationDensity(i, "banner", popn.rows * popn.cols,
                                         b.width_m * b.height_m))
        elif isinstance(popn, ShelfTags):
            boxes, area, _, _ = _shelf_faces(sc, popn)
            out.append(PopulationDensity(i, "shelves", boxes * popn.fill * popn.rows * popn.cols,
                                         area))
        elif isinstance(popn, ExplicitTags):
            out.append(PopulationDensity(i, "explicit", len(popn.tags), 0.0))
    return out


def _grid(k: float, w: float, h: float, top: int) -> tuple[int, int]:
    """(rows, cols) of about k cells on a w × h face with near-square cells, each ≤ top."""
    k = max(k, 1.0)
    cols = min(top, max(1, round(math.sqrt(k * w / h)))) if h > 0 else 1
    rows = min(top, max(1, round(k / cols)))
    return rows, cols


def at_density(sc: Scenario, tags_per_m2: float) -> Scenario:
    """`sc` with every banner and shelf population at about `tags_per_m2` tags per m² of its
    face (module docstring); explicit tags unchanged. ScenarioError when nothing can be
    scaled or the density needs more than the grids allow (200 × 200 per banner, 100 × 100
    per carton side)."""
    if not tags_per_m2 > 0:
        raise ScenarioError(f"{sc.name}: tag density {tags_per_m2} per m²: must be > 0")
    banners = {b.name: b for b in sc.space.banners}
    pops = list(sc.tags)
    scaled = 0
    for i, popn in enumerate(pops):
        if isinstance(popn, BannerTags):
            b = banners[popn.banner]
            k = tags_per_m2 * b.width_m * b.height_m
            fw = max(b.width_m - 2 * popn.margin_m, 1e-3)
            fh = max(b.height_m - 2 * popn.margin_m, 1e-3)
            rows, cols = _grid(k, fw, fh, BANNER_MAX)
            if rows * cols < 0.8 * k:
                raise ScenarioError(f"{sc.name}: tags.{i}: {tags_per_m2:g} tags per m² needs "
                                    f"{k:.0f} tags on banner '{b.name}'; a banner holds at most "
                                    f"{BANNER_MAX} × {BANNER_MAX}")
            pops[i] = popn.model_copy(update={"rows": rows, "cols": cols})
            scaled += 1
        elif isinstance(popn, ShelfTags):
            boxes, area, w, h = _shelf_faces(sc, popn)
            if boxes == 0:
                continue
            k = tags_per_m2 * area / (boxes * popn.fill)
            rows, cols = _grid(k, w, h, CARTON_MAX)
            if rows * cols < 0.8 * k:
                raise ScenarioError(f"{sc.name}: tags.{i}: {tags_per_m2:g} tags per m² needs "
                                    f"{k:.0f} tags per carton side; at most {CARTON_MAX} × "
                                    f"{CARTON_MAX}")
            pops[i] = popn.model_copy(update={"rows": rows, "cols": cols})
            scaled += 1
    if not scaled:
        raise ScenarioError(f"{sc.name}: no banner or shelf tag population to scale to a "
                            "density (explicit tags keep their positions)")
    return sc.model_copy(update={"tags": tuple(pops)})
