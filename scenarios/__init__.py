"""Scenario files: schema, built-ins, loading and validation (data only; no sim imports)."""

from scenarios.check import check_scenario
from scenarios.derived import packaged_path_scale_sigma, reader_faults, tags_on_boxes
from scenarios.layout import Solid, TagLayout, reference_build, solids, tag_layout
from scenarios.loader import DEFAULT, ScenarioError, builtin, dump_toml, from_dict
from scenarios.overrides import apply_overrides, load_scenario, parse_override, parse_overrides
from scenarios.resolve import load
from scenarios.routes import polyline_length_m, route_polyline
from scenarios.schema import MATERIALS, Scenario

__all__ = [
    "DEFAULT",
    "MATERIALS",
    "Scenario",
    "ScenarioError",
    "Solid",
    "TagLayout",
    "apply_overrides",
    "builtin",
    "check_scenario",
    "dump_toml",
    "from_dict",
    "load",
    "load_scenario",
    "packaged_path_scale_sigma",
    "parse_override",
    "parse_overrides",
    "polyline_length_m",
    "reader_faults",
    "reference_build",
    "route_polyline",
    "solids",
    "tag_layout",
    "tags_on_boxes",
]
