"""Range checks shared by every config dataclass: an error names the field and its allowed range."""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException


class ConfigError(ValueError):
    """A configuration value is outside its allowed range."""


def check(cond: bool, name: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: allowed range is {allowed}")


def check_interval(name: str, pair, lo: float = -math.inf, hi: float = math.inf) -> None:
    check(len(pair) == 2, name, list(pair), "a pair [low, high]")
    a, b = float(pair[0]), float(pair[1])
    check(lo <= a <= b <= hi, name, list(pair), f"[low, high] with {lo} <= low <= high <= {hi}")


def from_mapping(cls, mapping, ignore_unknown: bool = False) -> Any:
    """A config dataclass from a dict-like, an OmegaConf node or another config dataclass, through OmegaConf's
    structured merge (each value checked against the field's type). An unknown key is an error, or, with
    ignore_unknown, left out (a saved config of another version, a dataclass with more fields)."""
    if isinstance(mapping, cls) and (type(mapping) is cls or not ignore_unknown):  # an EnvConfig is a ScenarioConfig
        return mapping
    if is_dataclass(mapping):
        mapping = {f.name: getattr(mapping, f.name) for f in fields(mapping)}
    data = OmegaConf.to_container(mapping) if OmegaConf.is_config(mapping) else dict(mapping or {})
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown and not ignore_unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(names)}")
    data = {k: list(v) if isinstance(v, tuple) else v for k, v in data.items() if k in names}
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), data))
    except OmegaConfBaseException as e:  # its message names the key and the expected type
        raise ConfigError(f"{cls.__name__}: {e}") from e
