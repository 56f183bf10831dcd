"""The aircraft's onboard layers as TorchRL transforms: the geofence, the planner switch, the separation
layer (the barrier filter, or the reflex layer), the override cost."""

from .barrier import Barrier
from .cost import OverrideCost
from .geofence import Geofence
from .separation import Separation
from .stack import OnboardConfig, flight_stack, training_stack
from .switch import PlannerSwitch

__all__ = [
    "Barrier",
    "Geofence",
    "OnboardConfig",
    "OverrideCost",
    "PlannerSwitch",
    "Separation",
    "flight_stack",
    "training_stack",
]
