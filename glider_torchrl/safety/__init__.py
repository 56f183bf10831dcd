"""The aircraft's onboard layers as TorchRL transforms: the geofence, the planner switch, the override cost."""
from .cost import OverrideCost
from .geofence import Geofence
from .stack import OnboardConfig, flight_stack, training_stack
from .switch import PlannerSwitch

__all__ = ["Geofence", "OnboardConfig", "OverrideCost", "PlannerSwitch", "flight_stack", "training_stack"]
