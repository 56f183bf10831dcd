"""Range checks shared by every config dataclass: an error names the field and its allowed range."""
from __future__ import annotations

import math
from dataclasses import fields
from typing import Any


class ConfigError(ValueError):
    """A configuration value is outside its allowed range."""


def check(cond: bool, name: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: allowed range is {allowed}")


def check_interval(name: str, pair, lo: float = -math.inf, hi: float = math.inf) -> None:
    check(len(pair) == 2, name, list(pair), "a pair [low, high]")
    a, b = float(pair[0]), float(pair[1])
    check(lo <= a <= b <= hi, name, list(pair), f"[low, high] with {lo} <= low <= high <= {hi}")


def from_mapping(cls, mapping) -> Any:
    """A config dataclass from a dict-like (e.g. an OmegaConf node); an unknown key is an error."""
    if isinstance(mapping, cls):
        return mapping
    names = {f.name for f in fields(cls)}
    mapping = dict(mapping or {})
    unknown = sorted(set(mapping) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(names)}")
    return cls(**{k: (list(v) if isinstance(v, (list, tuple)) or type(v).__name__ == "ListConfig" else v)
                  for k, v in mapping.items()})
