"""`--set KEY=VALUE`: one override syntax for every command, and `load_scenario`.

KEY is a dotted field path (`robot.speed_mps`, `reader.faults.read_loss_prob`); VALUE is a
TOML value (`5`, `0.2`, `true`, `"text"`, `[1, 2]`, `{antenna = "1", t_start_s = 2.0}`), one
bare word taken as a string (`route.kind=v`), or `null` for "no value" (the field's None,
which TOML cannot write). `testbed run|simulate|campaign|reader-server` apply the items to a
scenario (`load_scenario`), `testbed study` to a study's config (`apply_overrides`); a bad
item is a `ScenarioError` of one line that names it.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path

from scenarios.check import check_scenario
from scenarios.loader import DEFAULT, ScenarioError, from_dict
from scenarios.resolve import load
from scenarios.schema import Scenario

#: A value that is not TOML is taken as a string when it is one bare word.
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-/:+@]*")
#: The word for "no value" (None), which TOML has no spelling of.
NULL = "null"

#: An override value: what TOML parses to, or None (`null`).
Value = str | int | float | bool | list[object] | dict[str, object] | None


def parse_override(text: str) -> tuple[str, Value]:
    """'a.b=VALUE' -> ("a.b", value) with VALUE parsed as TOML (a bare word as a string,
    `null` as None)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise ScenarioError(
            f"--set {text.encode('utf-8', 'replace').decode()!r}: not valid UTF-8 text"
        ) from None
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected KEY=VALUE, e.g. duration_s=10")
    key, raw = (s.strip() for s in text.split("=", 1))
    if not key:
        raise ScenarioError(f"--set {text!r}: no key before '='; expected KEY=VALUE, "
                            "e.g. duration_s=10")
    if raw == NULL:
        return key, None
    try:
        value: Value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as err:
        if not _BARE_WORD.fullmatch(raw):
            why = " ".join(str(err).split())
            given = f"{key}={raw}" if f"{key}={raw}".isprintable() else repr(f"{key}={raw}")
            raise ScenarioError(
                f"--set {given}: not a TOML value ({why}); quote a string: "
                f"--set '{key}=\"...\"'".replace("\n", " ")
            ) from None
        value = raw
    except RecursionError:
        raise ScenarioError(f"--set {key}: the value is nested too deeply") from None
    return key, value


def parse_overrides(items: Iterable[str] | None) -> dict[str, Value]:
    """`--set` items (in order; a later one of the same key wins) as {dotted key: value}."""
    return dict(parse_override(s) for s in (items or ()))


def apply_overrides(data: dict[str, object], overrides: Mapping[str, object], *,
                    root: str = "the scenario") -> None:
    """data[a][b][c] = value for every dotted "a.b.c", in place; a path `data` does not have
    is refused (ScenarioError naming the key as given and the allowed keys there)."""
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        if not all(keys):
            raise ScenarioError(f"--set {dotted!r}: empty part in the key; keys are dotted "
                                "field names, e.g. robot.speed_mps")
        shown = dotted if dotted.isprintable() else repr(dotted)  # one line, whatever the key
        cur: object = data
        for i, k in enumerate(keys):
            where = ".".join(keys[:i]) or root
            if not isinstance(cur, dict):
                kind = "a list (replace it whole)" if isinstance(cur, list | tuple) else "a value"
                raise ScenarioError(f"--set {shown}: {where} is {kind}, not a section with a "
                                    f"key {k!r}")
            if k not in cur:
                raise ScenarioError(f"--set {shown}: unknown key {k!r} in {where}; allowed "
                                    f"keys: {', '.join(cur)}")
            if i == len(keys) - 1:
                cur[k] = value
            else:
                cur = cur[k]


def load_scenario(name_or_path: str | Path | None = None,
                  overrides: Mapping[str, object] | None = None) -> Scenario:
    """What every command makes of its SCENARIO argument and `--set` items: `load` (None =
    the built-in default), the dotted overrides applied, then `check_scenario`.

    overrides: {"duration_s": 5.0, "robot.speed_mps": 0.2, ...}; the result is validated
    again, so a bad override fails like a bad file (ScenarioError, one line). A new route or
    speed without a new `duration_s` re-derives the duration.
    """
    source = DEFAULT if name_or_path is None else str(name_or_path)
    sc = load(source)
    if overrides:
        data = sc.model_dump(mode="python")
        apply_overrides(data, overrides)
        if "duration_s" not in overrides and any(
            k.startswith(("route", "robot.speed")) for k in overrides
        ):
            data["duration_s"] = None  # re-derive from the new route / speed
        sc = from_dict(data, f"{source} with overrides")
    try:
        check_scenario(sc)
    except ScenarioError as err:  # name the file (or built-in) as given
        msg, head = str(err), f"{sc.name}: "
        where = source + (" with overrides" if overrides else "")
        if msg.startswith(head) and where != sc.name:
            raise ScenarioError(where + ": " + msg[len(head):]) from None
        raise
    return sc
