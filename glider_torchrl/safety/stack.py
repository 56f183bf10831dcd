"""The onboard layers, composed around the env: one stack for training, one for flight and evaluation.

    training:            policy -> Geofence -> env, and OverrideCost on the reward
    flight / evaluation: policy -> PlannerSwitch -> Geofence -> env
`env.shield=false` flies the bare env (the paper's setting); `env.shield_switch_m=0` flies no switch.
"""
from __future__ import annotations

from dataclasses import dataclass

from torchrl.envs import Compose, TransformedEnv

from ..checks import check
from ..env.cluster import GliderClusterEnv
from .cost import OverrideCost
from .geofence import Geofence
from .switch import PlannerSwitch


@dataclass
class OnboardConfig:
    """The aircraft's onboard layers (configured under env.*, flown around the env, never inside it)."""
    # the onboard layers on every learned policy's action; false: the paper's setting, the policy alone. The
    # actors do not learn the boundary from r_a (38-40 of 1200 aircraft out) nor separation from any penalty tried
    shield: bool = True
    shield_fence_m: float = 500.0  # m, geofence margin: the recovery after the held action is checked up to t_f
    shield_fence_s: float = 60.0  # s, geofence look-ahead: a 150 deg turn sees a corner coming (40 s did not)
    # m, planner switch (0 = off), flight only: 1000 m left 0 colliding pairs on the paper's test, 800 m 1-2
    shield_switch_m: float = 1000.0
    shield_switch_s: float = 100.0  # s, the switch's look-ahead: to t_f
    shield_compile: bool = True  # torch.compile the switch's predictor step: 3.5x faster decisions on CPU

    def validate(self) -> "OnboardConfig":
        for f in ("shield_fence_m", "shield_switch_m"):
            check(getattr(self, f) >= 0, "env." + f, getattr(self, f), ">= 0 m (0 = that layer off)")
        for f in ("shield_fence_s", "shield_switch_s"):
            check(getattr(self, f) >= 1, "env." + f, getattr(self, f), ">= 1 s")
        return self

    @property
    def switch(self) -> bool:
        return self.shield and self.shield_switch_m > 0


def training_stack(env: GliderClusterEnv, onboard: OnboardConfig) -> TransformedEnv:
    """The env of the training episodes: the geofence on every action, and its override cost."""
    layers = []
    if onboard.shield and onboard.shield_fence_m > 0:
        layers = [Geofence(env.layout, onboard.shield_fence_m, onboard.shield_fence_s),
                  OverrideCost(env.reward_cfg.w_override)]
    return TransformedEnv(env, Compose(*layers))


def flight_stack(env: GliderClusterEnv, onboard: OnboardConfig) -> TransformedEnv:
    """The env of flight and evaluation: the planner switch, then the geofence (the inverse pass runs the
    last transform first). The switch needs the env built with `datalink=onboard.switch`."""
    layers = []
    if onboard.shield and onboard.shield_fence_m > 0:
        layers.append(Geofence(env.layout, onboard.shield_fence_m, onboard.shield_fence_s))
    if onboard.switch:
        layers.append(PlannerSwitch(env.layout, env.datalink, onboard.shield_switch_m, onboard.shield_switch_s,
                                    compile=onboard.shield_compile))
    return TransformedEnv(env, Compose(*layers))
