"""The scenario's TOML front end: shipped scenario and sweep files (``skyfleet/scenarios``) or
paths, ``extends`` chains and ``--set`` overrides, parsed with `tomllib` into the schema's
dataclasses (`skyfleet.config.schema`), and a scenario written back as TOML; every error names
the file and the dotted key.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from skyfleet.config.schema import SECTIONS, TOP_KEYS, Scenario, ScenarioError, _check


def _type_name(tp: Any) -> str:
    names = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
    if typing.get_origin(tp) is tuple:
        return "a list of integers"
    return names.get(tp, str(tp))


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Check `value` against the field type `tp`; ints are accepted for floats."""
    if typing.get_origin(tp) is tuple:
        (inner, _ellipsis) = typing.get_args(tp)
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, inner) and not isinstance(v, bool) for v in value
        )
        _check(ok, key, value, _type_name(tp))
        return tuple(value)
    if tp is bool:
        _check(isinstance(value, bool), key, value, _type_name(tp))
        return value
    if tp is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool), key, value, "a number"
        )
        return float(value)
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, value, "an integer")
        return value
    if tp is str:
        _check(isinstance(value, str), key, value, "a string")
        return value
    raise TypeError(f"unsupported field type {tp!r} for {key}")  # a programming error


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _build_section(cls: type, table: Any, section: str) -> Any:
    if not isinstance(table, dict):
        raise ScenarioError(section, table, "a table of keys")
    types_ = _field_types(cls)
    kwargs = {}
    for key, value in table.items():
        if key not in types_:
            known = ", ".join(types_)
            raise ScenarioError(f"{section}.{key}", value, f"a known key of [{section}] ({known})")
        kwargs[key] = _coerce(f"{section}.{key}", value, types_[key])
    try:
        return cls(**kwargs)
    except ScenarioError as err:
        raise err.at("", section) from None


def scenario_from_dict(data: dict[str, Any], source: str = "") -> Scenario:
    """Build a `Scenario` from parsed TOML; errors name `source` and the dotted key."""
    try:
        top: dict[str, Any] = {}
        for key, value in data.items():
            if key in SECTIONS:
                top[key] = _build_section(SECTIONS[key], value, key)
            elif key in TOP_KEYS:
                tp = {"name": str, "n_uav": int, "seed": int}[key]
                top[key] = _coerce(key, value, tp)
            else:
                known = ", ".join((*TOP_KEYS, *SECTIONS))
                raise ScenarioError(key, value, f"a known top-level key or section ({known})")
        return Scenario(**top)
    except ScenarioError as err:
        raise err.at(source) from None


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped in the package (sweeps excluded)."""
    root = resources.files("skyfleet") / "scenarios"
    return sorted(
        p.name[:-5]
        for p in root.iterdir()
        if p.name.endswith(".toml") and not p.name.startswith("sweep_")
    )


def _read_toml(name_or_path: str | Path) -> tuple[dict[str, Any], str, str]:
    """Return (data, source label, stem) for a shipped name or a file path."""
    text: str
    p = Path(name_or_path)
    shipped = resources.files("skyfleet") / "scenarios" / f"{name_or_path}.toml"
    if isinstance(name_or_path, str) and "/" not in name_or_path and shipped.is_file():
        text, source, stem = (
            shipped.read_text(encoding="utf-8"),
            f"{name_or_path}.toml",
            str(name_or_path),
        )
    elif p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError("", None, "file not found", str(p)) from None
        except (IsADirectoryError, PermissionError, UnicodeDecodeError) as err:
            raise ScenarioError(
                "", None, f"cannot read file ({err.__class__.__name__})", str(p)
            ) from None
        source, stem = str(p), p.stem
    else:
        names = ", ".join(shipped_scenarios())
        raise ScenarioError(
            "--scenario", str(name_or_path), f"a shipped scenario ({names}) or a path to a .toml"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError("", None, f"TOML syntax error: {err}", source) from None
    return data, source, stem


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (value in TOML syntax; a bare word is taken as a string)."""
    if "=" not in text:
        raise ScenarioError("--set", text, "section.key=value")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key:
        raise ScenarioError("--set", text, "section.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for text in overrides:
        path, value = parse_override(text)
        if len(path) == 1:
            out[path[0]] = value
        elif len(path) == 2:
            section = out.setdefault(path[0], {})
            if not isinstance(section, dict):
                raise ScenarioError(".".join(path), value, f"[{path[0]}] to be a table")
            section[path[1]] = value
        else:
            raise ScenarioError("--set", text, "section.key=value with one dot")
    return out


def load_scenario(name_or_path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load a shipped scenario by name, or a TOML file by path, then apply ``--set`` overrides.

    A scenario file may say ``extends = "baseline"`` to start from another shipped scenario.
    """
    data, source, stem = _read_toml(name_or_path)
    data = _resolve_extends(data, source)
    data.setdefault("name", stem)
    if overrides:
        try:
            data = apply_overrides(data, overrides)
        except ScenarioError as err:
            raise err.at("--set") from None
        source = f"{source} (with --set)"
    return scenario_from_dict(data, source)


def scenario_overrides(name_or_path: str | Path) -> list[str]:
    """The values a scenario file sets itself (not those of the scenario it extends, nor its
    name) as ``--set`` strings, so they can be applied over another scenario: e.g. the
    `train_baseline` recipe over `high_load`."""
    data, _, _ = _read_toml(name_or_path)
    out = []
    for key, value in data.items():
        if key in ("extends", "name"):
            continue
        if isinstance(value, dict):
            out += [f"{key}.{k}={_toml_value(v)}" for k, v in value.items()]
        else:
            out.append(f"{key}={_toml_value(value)}")
    return out


def _resolve_extends(data: dict[str, Any], source: str, depth: int = 0) -> dict[str, Any]:
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    if not isinstance(base_name, str) or depth > 8:
        raise ScenarioError("extends", base_name, "the name of a shipped scenario", source)
    base, base_source, _ = _read_toml(base_name)
    base = _resolve_extends(base, base_source, depth + 1)
    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    merged.pop("name", None)
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key].update(value)
        else:
            merged[key] = value
    return merged


def _toml_value(v: Any) -> str:
    """One value as a one-line TOML literal (the right-hand side of ``key = value``)."""
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return tomli_w.dumps({"v": v}).removeprefix("v = ").strip()


def scenario_to_toml(sc: Scenario) -> str:
    """The resolved scenario as TOML that `load_scenario` reads back to an equal `Scenario`."""
    doc: dict[str, Any] = {k: getattr(sc, k) for k in TOP_KEYS}
    for section in SECTIONS:
        cfg = getattr(sc, section)
        doc[section] = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    return tomli_w.dumps(doc)


def load_sweep(name_or_path: str | Path) -> tuple[str, list[tuple[Any, Scenario]]]:
    """A sweep file (``[sweep]`` with ``base``, ``axis`` and ``values``): the axis label and one
    (value, Scenario) per point. ``axis`` is a dotted key, or a list of keys set to the same
    value (e.g. density_min and density_max for a fixed C)."""
    data, source, _ = _read_toml(
        f"sweep_{name_or_path}"
        if isinstance(name_or_path, str)
        and "/" not in name_or_path
        and not str(name_or_path).startswith("sweep_")
        else name_or_path
    )
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise ScenarioError("sweep", sw, "a [sweep] table with base, axis and values", source)
    base, axis, values = sw.get("base"), sw.get("axis"), sw.get("values")
    keys = [axis] if isinstance(axis, str) else axis
    if not isinstance(base, str):
        raise ScenarioError("sweep.base", base, "the name of a shipped scenario", source)
    if not (isinstance(keys, list) and keys and all(isinstance(k, str) for k in keys)):
        raise ScenarioError("sweep.axis", axis, "a dotted key or a list of them", source)
    if not (isinstance(values, list) and values):
        raise ScenarioError("sweep.values", values, "a non-empty list", source)
    points = []
    for v in values:
        sets = [f"{k}={_toml_value(v)}" for k in keys]
        try:
            points.append((v, load_scenario(base, sets)))
        except ScenarioError as err:
            raise ScenarioError(err.key, err.value, err.expected, source) from None
    label = keys[0] if len(keys) == 1 else "+".join(keys)
    return label, points


def sweep_names() -> list[str]:
    root = resources.files("skyfleet") / "scenarios"
    return sorted(
        p.name[len("sweep_") : -5]
        for p in root.iterdir()
        if p.name.startswith("sweep_") and p.name.endswith(".toml")
    )


__all__ = [
    "apply_overrides",
    "load_scenario",
    "load_sweep",
    "parse_override",
    "scenario_from_dict",
    "scenario_overrides",
    "scenario_to_toml",
    "shipped_scenarios",
    "sweep_names",
]
