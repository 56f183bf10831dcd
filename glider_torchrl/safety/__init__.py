"""The aircraft's onboard layers as TorchRL transforms: the geofence, the planner switch, the separation
layer, the override cost."""
from .cost import OverrideCost
from .geofence import Geofence
from .separation import Separation
from .stack import OnboardConfig, flight_stack, training_stack
from .switch import PlannerSwitch

__all__ = ["Geofence", "OnboardConfig", "OverrideCost", "PlannerSwitch", "Separation", "flight_stack", "training_stack"]
