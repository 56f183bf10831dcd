"""The onboard layers, composed around the env: one stack for training, one for flight and evaluation.

    training:            policy -> Geofence -> env, and OverrideCost on the reward
    flight / evaluation: policy -> PlannerSwitch -> Barrier (or Separation) -> Geofence -> env
and, with `onboard.conflict_map`, the ConflictMap after each reset and step, which the actors read beside their
observation; with env.assignment=launch | dynamic, first of all the onboard TargetAllocation (mission), so every
later layer and the actors see the allocated targets. `onboard.layers=false` flies the bare env (the paper's setting);
`onboard.switch_m=0` flies neither the switch nor a separation layer: the actors alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from torchrl.envs import Compose, TransformedEnv

from ..checks import check
from ..env.cluster import GliderClusterEnv
from ..env.decoded import Decode
from ..guidance.conflict_map import ConflictMap
from ..guidance.gains import BASELINE_REFLEXES, PlannerGains, ReflexGains
from ..guidance.policy import BASELINES
from ..mission.transform import TargetAllocation
from .barrier import Barrier
from .cost import OverrideCost
from .geofence import Geofence
from .separation import Separation
from .switch import PlannerSwitch

# the planners the map and the switch can be in the terms of: one round of planning, neighbours on their intent
MAP_BASELINES = tuple(n for n, g in BASELINES.items() if g.intent)


@dataclass
class OnboardConfig:
    """The aircraft's onboard layers (the `onboard` config node), flown around the env, never inside it."""

    # the layers that rewrite a learned policy's action, geofence and planner switch (false: the paper's setting,
    # the policy alone): the actors learn neither the boundary from r_a nor separation from any penalty tried
    layers: bool = True
    fence_m: float = 500.0  # m, geofence margin: the recovery after the held action is checked up to t_f
    fence_s: float = 60.0  # s, geofence look-ahead: long enough for a 150 deg turn to see a corner coming
    # m, planner switch (0 = off), flight only: with the separation layer, the nearest that keeps 12 and 24 aircraft
    # apart, so it flies the fewest aircraft (docs/results.md, "What was tried")
    switch_m: float = 600.0
    switch_s: float = 100.0  # s, the switch's look-ahead: to t_f
    # the separation layer, flown with the switch: "barrier", the barrier filter over every aircraft the datalink
    # shows within range (onboard.barrier); "reflex", the baseline's short-range layer on the observation's 3 nearest
    # slots; "auto", the reflex layer up to dense_per_1000km2 and the barrier above (each is the better there)
    separation: str = "auto"
    dense_per_1000km2: float = 4.5  # aircraft per 1000 km^2 of task space: between the densities of 24 and 48
    separation_m: float = 600.0  # m, the reflex layer's radius (the baseline's)
    separation_s: float = 10.0  # s, the reflex layer's look-ahead, both aircraft on their current turn rates
    barrier_margin_m: float = (
        200.0  # m, beyond the collision radius: the wind difference, the two aircraft moving at once
    )
    barrier_alpha: float = 0.5  # 1/s, the barrier's rate: h may fall by alpha dt of itself per decision, at most all
    barrier_range_m: float = 40000.0  # m, the aircraft it filters against: any that 100 s of circling can reach
    barrier_horizon_s: float = 15.0  # s, how far ahead the backup is checked (to t_f at most)
    compile: bool = True  # torch.compile the switch's and the map's predictor step: its ops dominate a decision
    # the planner's conflict map beside each actor's observation (guidance.conflict_map): from it a network
    # learns the planner's avoidance; on in training's schema (config.TrainConfig), off in the baseline's flight
    conflict_map: bool = False
    # the classical planner whose map the actors read (guidance.gains.BASELINES): in training the teacher's
    # (teacher.baseline), so the map shows the choice the actors correct or are taught; saved with the actors
    map_baseline: str = "planner"
    # the map also carries the planner's own action and turn-on: the base teacher=planner's actors correct
    planner_choice: bool = False
    # the onboard target allocation (env.assignment=launch | dynamic; glider_torchrl.mission.allocation)
    assign_every_s: float = 10.0  # s, dynamic: the allocation is solved again every 5 decisions, and at a loss
    # km, dynamic: the cost of one aircraft changing target in flight (hysteresis): the value reached is highest
    assign_switch_km: float = 1.0

    def validate(self) -> "OnboardConfig":
        for f in ("fence_m", "switch_m", "separation_m"):
            check(getattr(self, f) >= 0, "onboard." + f, getattr(self, f), ">= 0 m (0 = that layer off)")
        for f in ("fence_s", "switch_s", "separation_s"):
            check(getattr(self, f) >= 1, "onboard." + f, getattr(self, f), ">= 1 s")
        check(
            self.dense_per_1000km2 > 0,
            "onboard.dense_per_1000km2",
            self.dense_per_1000km2,
            "> 0 aircraft per 1000 km^2",
        )
        check(
            self.map_baseline in MAP_BASELINES,
            "onboard.map_baseline",
            self.map_baseline,
            " or ".join(MAP_BASELINES) + " (one round of planning on the neighbours' intent)",
        )
        check(
            self.conflict_map or not self.planner_choice,
            "onboard.planner_choice",
            self.planner_choice,
            "false without onboard.conflict_map (the choice is carried in the map)",
        )
        check(
            self.separation in ("auto", "barrier", "reflex", "none"),
            "onboard.separation",
            self.separation,
            "auto, barrier, reflex or none",
        )
        check(self.barrier_margin_m >= 0, "onboard.barrier_margin_m", self.barrier_margin_m, ">= 0 m")
        check(
            0 < self.barrier_alpha <= 0.5,
            "onboard.barrier_alpha",
            self.barrier_alpha,
            "(0, 0.5] 1/s (alpha dt <= 1 at dt = 2 s: the pair's h may fall to 0, not below)",
        )
        check(self.barrier_horizon_s >= 1, "onboard.barrier_horizon_s", self.barrier_horizon_s, ">= 1 s")
        check(self.barrier_range_m > 0, "onboard.barrier_range_m", self.barrier_range_m, "> 0 m")
        check(self.assign_every_s > 0, "onboard.assign_every_s", self.assign_every_s, "> 0 s")
        check(self.assign_switch_km >= 0, "onboard.assign_switch_km", self.assign_switch_km, ">= 0 km")
        return self

    @property
    def switch(self) -> bool:
        return self.layers and self.switch_m > 0

    def separation_kind(self, density: float) -> str:
        """The separation layer flown in a cluster of `density` aircraft per 1000 km^2: barrier, reflex or none
        (with the switch only: `switch_m=0` flies the actors alone)."""
        kind = self.separation
        if kind == "auto":
            kind = "barrier" if density > self.dense_per_1000km2 else "reflex"
        if not self.switch or (kind == "reflex" and self.separation_m <= 0):
            return "none"
        return kind

    @property
    def map_gains(self) -> PlannerGains:
        """The gains of the planner the map and the switch are in the terms of (BASELINES[map_baseline])."""
        return BASELINES[self.map_baseline]

    @property
    def datalink(self) -> bool:
        """The env must emit the datalink: the switch and the conflict map read it."""
        return self.switch or self.conflict_map


def same_gains(onboard: OnboardConfig) -> bool:
    """The switch's planner (the map's planner at the switch's radius and horizon) is the map's: the switch can
    read its choice from the map."""
    base = onboard.map_gains
    return replace(base, avoid_m=onboard.switch_m, avoid_horizon_s=onboard.switch_s) == base


def conflict_map(env: GliderClusterEnv, onboard: OnboardConfig) -> list:
    """The conflict map in the terms of the planner `onboard.map_baseline` (the actors' teacher's gains)."""
    choice = BASELINE_REFLEXES.get(onboard.map_baseline, ReflexGains()) if onboard.planner_choice else None
    return (
        [ConflictMap(env.layout, env.datalink, onboard.map_gains, compile=onboard.compile, choice=choice)]
        if onboard.conflict_map
        else []
    )


def allocation(env: GliderClusterEnv, onboard: OnboardConfig) -> list:
    """The onboard target allocation where the scenario hands out a target set by it (env.assignment)."""
    mode = env.cfg.assignment
    if mode not in ("launch", "dynamic"):
        return []
    return [
        TargetAllocation(
            env.mission,
            env.wind_cfg.max,
            env.reward_cfg.hit_km,
            mode == "dynamic",
            onboard.assign_every_s,
            onboard.assign_switch_km,
        )
    ]


def decoded(env: GliderClusterEnv, layers: list) -> list:
    """The decoded view (env.decoded) before the layers that read it, where there are any. The stacks put it
    after the allocation, which retargets (the view shows the allocated target)."""
    return [Decode(env.layout, env.datalink)] + layers if layers else []


def training_stack(env: GliderClusterEnv, onboard: OnboardConfig) -> TransformedEnv:
    """The env of the training episodes: the geofence on every action, and its override cost."""
    layers = conflict_map(env, onboard)
    if onboard.layers and onboard.fence_m > 0:
        layers += [Geofence(env.layout, onboard.fence_m, onboard.fence_s), OverrideCost(env.reward_cfg.w_override)]
    return TransformedEnv(env, Compose(*allocation(env, onboard), *decoded(env, layers)))


def separation_layer(env: GliderClusterEnv, onboard: OnboardConfig):
    """The flight stack's separation layer at the env's density (onboard.separation_kind), or None."""
    kind = onboard.separation_kind(env.cfg.density)
    if kind == "none":
        return None
    if kind == "barrier":
        return Barrier(
            env.layout,
            env.datalink,
            onboard.barrier_margin_m,
            onboard.barrier_alpha,
            onboard.barrier_range_m,
            onboard.barrier_horizon_s,
        )
    return Separation(env.layout, onboard.separation_m, onboard.separation_s)


def flight_stack(env: GliderClusterEnv, onboard: OnboardConfig) -> TransformedEnv:
    """The env of flight and evaluation: the planner switch, then the separation layer, then the geofence (the
    inverse pass runs the last transform first). The switch and the map need the env built with
    `datalink=onboard.datalink`."""
    layers = conflict_map(env, onboard)
    if onboard.layers and onboard.fence_m > 0:
        layers.append(Geofence(env.layout, onboard.fence_m, onboard.fence_s))
    sep = separation_layer(env, onboard)
    if sep is not None:
        layers.append(sep)
    if onboard.switch:
        layers.append(
            PlannerSwitch(
                env.layout,
                env.datalink,
                onboard.switch_m,
                onboard.switch_s,
                compile=onboard.compile,
                read_map=onboard.conflict_map and same_gains(onboard),
                gains=onboard.map_gains,
            )
        )
    return TransformedEnv(env, Compose(*allocation(env, onboard), *decoded(env, layers)))
