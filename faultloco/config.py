"""YAML configs with explicit inheritance and ``a.b.c=value`` overrides.

A file may name the files it builds on with ``inherit: [other.yaml, ...]`` (paths relative to the file);
they are merged in order, then the file's own keys on top. Overrides may only change keys that exist, so a
typo is an error naming the key and the file instead of a silently ignored setting.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import yaml

from faultloco.paths import CONFIGS_DIR


class ConfigError(ValueError):
    """A config file or override is wrong; the message names the key and the file."""


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: ``1e-6`` is a number, not the string PyYAML 1.1 makes of it."""


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list("-+0123456789"),
)


def parse_yaml(text) -> Any:
    """A YAML document (a string or an open file) through ``ConfigLoader``."""
    return yaml.load(text, Loader=ConfigLoader)


def deep_merge(base: dict, top: dict) -> dict:
    """Recursive merge: dicts merge key by key, anything else in ``top`` replaces ``base``."""
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_yaml(path: str | Path) -> dict:
    """Load one YAML file with its ``inherit`` chain resolved."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    with open(path) as f:
        data = parse_yaml(f) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    parents = data.pop("inherit", []) or []
    if isinstance(parents, str):
        parents = [parents]
    merged: dict = {}
    for parent in parents:
        merged = deep_merge(merged, load_yaml(path.parent / parent))
    return deep_merge(merged, data)


def _names_in(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.yaml") if not p.stem.startswith("_"))


def task_names() -> list[str]:
    """Tasks are the YAML files in configs/tasks that define a ``sim`` section."""
    names = []
    for name in _names_in(CONFIGS_DIR / "tasks"):
        if "sim" in load_yaml(CONFIGS_DIR / "tasks" / f"{name}.yaml"):
            names.append(name)
    return names


def agent_names() -> list[str]:
    return _names_in(CONFIGS_DIR / "agents")


def load_named(kind: str, name: str) -> dict:
    """Load ``configs/<kind>s/<name>.yaml``; an unknown name lists the valid ones."""
    folder = CONFIGS_DIR / f"{kind}s"
    path = folder / f"{name}.yaml"
    if not path.is_file():
        valid = task_names() if kind == "task" else _names_in(folder)
        raise ConfigError(f"unknown {kind} {name!r}; valid {kind}s: {valid}")
    cfg = load_yaml(path)
    if kind == "task" and "sim" not in cfg:
        raise ConfigError(f"unknown task {name!r}; valid tasks: {task_names()}")
    return cfg


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key.sub=value")
    key, raw = text.split("=", 1)
    if not key:
        raise ConfigError(f"override {text!r} has an empty key")
    return key.split("."), parse_yaml(raw) if raw != "" else ""


def apply_overrides(cfg: dict, overrides: dict[str, Any] | list[str], source: str = "config",
                    newer: dict | None = None) -> dict:
    """Set existing keys; an unknown key raises ConfigError naming it and what exists at that level.

    ``newer`` (a resumed run's shipped config) also admits keys the run's saved config predates: an override may set
    a key that exists at the same place in ``newer`` (its subtree is copied in first); every other value stays the
    run's own."""
    out = copy.deepcopy(cfg)
    items = [parse_override(o) for o in overrides] if isinstance(overrides, list) else [
        (k.split("."), v) for k, v in overrides.items()
    ]
    for path, value in items:
        node, ref = out, newer
        for depth, part in enumerate(path):
            known = isinstance(ref, dict) and part in ref  # a shipped key whose value is null counts too
            ref = ref.get(part) if known else None
            if isinstance(node, dict) and part not in node and known:
                node[part] = copy.deepcopy(ref)  # a key added to the shipped config after the run was made
            if not isinstance(node, dict) or part not in node:
                where = ".".join(path[:depth]) or "<top>"
                keys = sorted(node) if isinstance(node, dict) else []
                raise ConfigError(
                    f"unknown key {'.'.join(path)!r} in {source}: {part!r} is not under {where} "
                    f"(valid there: {keys})"
                )
            if depth == len(path) - 1:
                node[part] = value
            else:
                node = node[part]
    return out


def merge_defaults(defaults: dict, cfg: dict | None, where: str) -> dict:
    """``defaults`` overridden by ``cfg`` (recursively); an unknown key is a ConfigError naming the section."""
    out = copy.deepcopy(defaults)
    for key, value in (cfg or {}).items():
        if key not in defaults:
            raise ConfigError(f"unknown key {where}.{key}; valid keys: {', '.join(defaults)}")
        if isinstance(defaults[key], dict) and isinstance(value, dict):
            out[key] = merge_defaults(defaults[key], value, f"{where}.{key}")
        else:
            out[key] = value
    return out


def check_keys(section: dict, valid: set[str] | list[str], where: str) -> None:
    """Raise ConfigError if ``section`` has keys outside ``valid``."""
    unknown = set(section) - set(valid)
    if unknown:
        raise ConfigError(f"unknown key(s) {sorted(unknown)} in {where}; valid keys: {sorted(valid)}")
