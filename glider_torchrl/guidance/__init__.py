"""Classical guidance: the range-excess law, its planner over turn-ons, its reflexes, the baseline policy."""

from .gains import LawGains, PlannerGains, ReflexGains
from .law import Law
from .planner import Planner
from .policy import ClassicalPolicy, baseline_policy
from .reflexes import Reflexes

__all__ = [
    "ClassicalPolicy",
    "Law",
    "LawGains",
    "Planner",
    "PlannerGains",
    "ReflexGains",
    "Reflexes",
    "baseline_policy",
]
