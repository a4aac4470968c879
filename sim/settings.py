"""A scenario's `slam` and `estimator` sections as the configs of `slam` and `relock`.

The scenario holds plain values (`scenarios.settings`; scenarios imports neither room);
here they become a `slam.SlamConfig` and, per relock configuration a run compares, the
arguments of `relock.locate`. Tests check that both sides have the same fields and defaults.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from relock.calibration import PACKAGED_PATH_SCALE_SIGMA
from relock.config import LocateConfig, UnwrapConfig, WrappedConfig
from scenarios.derived import packaged_path_scale_sigma
from scenarios.schema import Scenario
from scenarios.settings import EstimatorMethod
from slam.pipeline import SlamConfig

__all__ = ["Method", "methods", "methods_config", "slam_config"]


def slam_config(scenario: Scenario) -> SlamConfig:
    """The `SlamConfig` of a scenario's `slam` section."""
    return SlamConfig.model_validate(scenario.slam.model_dump())


@dataclass(frozen=True)
class Method:
    """One relock configuration: `relock.locate(reads, method=, fuse=, ci_method=, config=)`."""

    method: str
    fuse: str
    ci_method: str
    config: LocateConfig
    #: the side of every tag a scenario states ("below", "above"; None: none stated)
    tag_side: str | None = None

    def summary(self) -> dict[str, Any]:
        """The settings a scenario names, resolved (what `report.json` records)."""
        cfg = self.config
        return {"method": self.method, "fuse": self.fuse, "ci_method": self.ci_method,
                "floor_z_m": cfg.floor_z_m,
                "path_scale_sigma": cfg.path_scale_sigma,
                "turn_sector_deg": cfg.unwrap.turn_sector_deg,
                "wrapped": cfg.wrapped.enabled, "tag_side": self.tag_side}


def _method(scenario: Scenario, m: EstimatorMethod) -> Method:
    pss = m.path_scale_sigma
    if pss == "auto":  # read through cartons: a longer electrical path than free space
        calibrated = m.ci_method == "calibrated"
        pss = packaged_path_scale_sigma(scenario, PACKAGED_PATH_SCALE_SIGMA) if calibrated else 0.0
    cfg = LocateConfig(floor_z_m=m.floor_z_m, path_scale_sigma=float(pss),
                       unwrap=UnwrapConfig(turn_sector_deg=m.turn_sector_deg),
                       wrapped=WrappedConfig(enabled=m.wrapped))
    return Method(m.method, m.fuse, m.ci_method, cfg,
                  None if m.tag_side == "none" else m.tag_side)


def methods(scenario: Scenario) -> dict[str, Method]:
    """The relock configurations a run compares, by name ("paper", then "ours")."""
    est = scenario.estimator
    return {"paper": _method(scenario, est.paper), "ours": _method(scenario, est.ours)}


def methods_config(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """`Method.summary` of each configuration, by name."""
    return {name: m.summary() for name, m in methods(scenario).items()}
