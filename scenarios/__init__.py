"""Scenario files: schema, built-ins, loading and validation (data only; no sim imports)."""

from scenarios.check import check_scenario
from scenarios.layout import Solid, TagLayout, solids, tag_layout
from scenarios.loader import DEFAULT, ScenarioError, builtin, dump_toml, from_dict, load
from scenarios.routes import polyline_length_m, route_polyline
from scenarios.schema import MATERIALS, Scenario

__all__ = [
    "DEFAULT",
    "MATERIALS",
    "Scenario",
    "ScenarioError",
    "Solid",
    "TagLayout",
    "builtin",
    "check_scenario",
    "dump_toml",
    "from_dict",
    "load",
    "polyline_length_m",
    "route_polyline",
    "solids",
    "tag_layout",
]
