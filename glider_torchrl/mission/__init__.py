"""The onboard target allocation: who flies to which target of the cluster's set (env.assignment)."""
from .allocation import allocate
from .transform import RETARGETED, TargetAllocation

__all__ = ["RETARGETED", "TargetAllocation", "allocate"]
