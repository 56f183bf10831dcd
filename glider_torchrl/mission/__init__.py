"""The onboard target allocation: who flies to which target of the cluster's set (env.assignment)."""

from .allocation import allocate
from .transform import TargetAllocation

__all__ = ["TargetAllocation", "allocate"]
