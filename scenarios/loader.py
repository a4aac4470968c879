"""Load scenarios from built-in names or TOML files; write resolved scenarios as TOML."""

from __future__ import annotations

import math
import tomllib
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from scenarios.schema import Scenario

BUILTIN_DIR = Path(__file__).parent / "builtin"
#: Names that resolve to another built-in file.
ALIASES: dict[str, str] = {"default": "side2side_s"}
DEFAULT = "default"
#: Names "procgen:N" are procedural layouts (`scenarios.procgen.PREFIX`).
PROCGEN_PREFIX = "procgen:"


class ScenarioError(ValueError):
    """A scenario that cannot be loaded or is geometrically unsound (one-line message)."""


def builtin() -> list[str]:
    """Names of the built-in scenario files (`scenarios/builtin/*.toml`), sorted."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def _resolve_path(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    if "\0" in s or not s.strip():
        raise ScenarioError(f"{s!r}: not a scenario name or file path")
    try:
        return _find(s)
    except OSError as err:
        raise ScenarioError(f"{s}: cannot read: {err.strerror or err}") from None


def _find(s: str) -> Path:
    s = ALIASES.get(s, s)
    p = Path(s)
    if p.suffix == ".toml" and not p.exists() and (BUILTIN_DIR / p.name).is_file() \
            and "/" not in s:
        return BUILTIN_DIR / p.name
    if p.suffix == ".toml" or p.exists() or "/" in s or "\\" in s:
        if p.is_dir():
            raise ScenarioError(f"{p}: is a directory, not a scenario file")
        if not p.is_file():
            raise ScenarioError(f"{p}: scenario file not found")
        return p
    cand = BUILTIN_DIR / f"{s}.toml"
    if not cand.is_file():
        allowed = ", ".join(builtin() + sorted(ALIASES))
        raise ScenarioError(
            f"unknown scenario '{s}': not a file and not a built-in (built-ins: {allowed}; "
            f"or {PROCGEN_PREFIX}N, a procedural warehouse)"
        )
    return cand


def _allowed_keys(model: type[BaseModel], loc: tuple[int | str, ...]) -> list[str] | None:
    """Field names of the model that owns the last element of `loc`, if it can be found."""
    cur: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        if isinstance(cur, type) and issubclass(cur, BaseModel):
            f = cur.model_fields.get(str(part))
            if f is None:
                return None
            cur = _unwrap(f.annotation, loc)
        else:
            cur = _pick_union(cur, str(part))
            if cur is None:
                return None
    if isinstance(cur, type) and issubclass(cur, BaseModel):
        return list(cur.model_fields)
    return None


def _unwrap(ann: Any, loc: tuple[int | str, ...]) -> Any:
    """Strip tuple[...] / Optional / Annotated down to a model class (or a union of them)."""
    for _ in range(6):
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            ann = typing.get_args(ann)[0]
        elif origin is tuple:
            ann = typing.get_args(ann)[0]
        else:
            break
    return ann


def _pick_union(ann: Any, tag: str) -> Any:
    for arg in typing.get_args(ann):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            kind = arg.model_fields.get("kind")
            if kind is not None and kind.default == tag:
                return arg
    return None


def format_validation_error(source: str, err: ValidationError,
                            model: type[BaseModel] | None = None) -> str:
    """One line: file, dotted field path, offending value, and what is allowed (the keys
    of `model`, the validated schema; default `Scenario`)."""
    errors = err.errors()
    e = errors[0]
    loc = tuple(e.get("loc", ()))
    path = ".".join(str(p) for p in loc) or "(top level)"
    msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
    value = e.get("input")
    if e.get("type") == "extra_forbidden":
        keys = _allowed_keys(model or Scenario, loc)
        allowed = f"allowed keys: {', '.join(keys)}" if keys else "unknown key"
        text = f"{source}: {path}: unknown key (value {value!r}); {allowed}"
    else:
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        text = f"{source}: {path} = {shown}: {msg}"
    if len(errors) > 1:
        text += f" (+{len(errors) - 1} more error{'s' if len(errors) > 2 else ''})"
    return text.replace("\n", " ")


def from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a nested dict into a Scenario; errors become one-line ScenarioErrors."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(format_validation_error(source, err)) from None


def load_file(name_or_path: str | Path) -> Scenario:
    """A Scenario from a built-in name (see `builtin()`, plus "default") or a TOML path
    (`scenarios.load` also takes the procedural names "procgen:N")."""
    path = _resolve_path(name_or_path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise ScenarioError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[err.start]:02x}); "
                            "a scenario file must be UTF-8 TOML") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {' '.join(str(err).split())}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: not valid TOML: nested too deeply") from None
    data.setdefault("name", path.stem)
    return from_dict(data, str(path))


# --------------------------------------------------------------------------- TOML writer
def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _str(k)


def _str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = (f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None)
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _write_table(d: dict[str, Any], path: list[str], lines: list[str]) -> None:
    for k, v in d.items():
        if v is None or isinstance(v, dict) or _is_table_array(v):
            continue
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            sub = path + [_key(k)]
            lines.append("")
            lines.append(f"[{'.'.join(sub)}]")
            _write_table(v, sub, lines)
    for k, v in d.items():
        if _is_table_array(v):
            sub = path + [_key(k)]
            for item in v:
                lines.append("")
                lines.append(f"[[{'.'.join(sub)}]]")
                _write_table(item, sub, lines)


def to_toml(data: dict[str, Any]) -> str:
    """A TOML document for a nested dict of scalars, lists and dicts (None values dropped)."""
    lines: list[str] = []
    _write_table(data, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def dump_toml(sc: Scenario) -> str:
    """The fully resolved scenario (every default written out) as TOML; `load` reads it back."""
    return to_toml(sc.model_dump(mode="json"))
