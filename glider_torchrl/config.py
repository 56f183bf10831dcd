"""Typed configuration of the scenario, wind and reward.

These dataclasses are the single place where every choice the paper leaves open
is made; each default carries a one-line reason. Hydra uses them as the schemas
of the `env`, `wind` and `reward` config groups (see `glider_torchrl.schema`), so
a misspelt key fails at start, and `validate()` turns out-of-range values into an
error that names the field and its allowed range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

G0 = 9.80665  # m/s^2, standard gravity


class ConfigError(ValueError):
    """A configuration value is outside its allowed range."""


def _check(cond: bool, name: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: allowed range is {allowed}")


def _check_interval(name: str, pair, lo: float = -math.inf, hi: float = math.inf) -> None:
    _check(len(pair) == 2, name, list(pair), "a pair [low, high]")
    a, b = float(pair[0]), float(pair[1])
    _check(lo <= a <= b <= hi, name, list(pair), f"[low, high] with {lo} <= low <= high <= {hi}")


@dataclass
class EnvConfig:
    agents: int = 12  # aircraft per cluster (paper Sec. 5: 12)
    clusters: int = 16  # clusters stepped together (batch size B); a throughput choice
    v_xy: float = 680.0  # m/s, Mach 2 at 340 m/s (paper Sec. 5)
    v_z: float = 150.0  # m/s, sink rate; t_f = z0/v_z = 100 s gives 68 km of path, fits 105 km space
    z0: float = 15000.0  # m, initial altitude (paper Sec. 5)
    dt: float = 2.0  # s, decision interval: 50 decisions per episode, short horizon for gamma=0.99
    substeps: int = 1  # RK4 substeps per decision: heading turns <= 0.09 rad per step, one RK4 step is mm-accurate
    u_max: float = 0.02  # rad/s^2, yaw acceleration bound: full yaw rate reached in about 2 s
    load_factor_max: float = 3.0  # g, lateral load factor limit: yaw rate <= n g / v_xy = 0.043 rad/s
    space_x: float = 105000.0  # m, task space length (paper Sec. 5)
    space_y: float = 75000.0  # m, task space width (paper Sec. 5)
    space_z: float = 30000.0  # m, task space height (paper Sec. 5)
    start_x: list = field(default_factory=lambda: [5000.0, 35000.0])  # m, launch box: western third
    start_y: list = field(default_factory=lambda: [15000.0, 60000.0])  # m, launch box, 15 km (a turn radius) from the edges
    heading_deg: list = field(default_factory=lambda: [-60.0, 60.0])  # initial heading about +x: keeps targets reachable
    target_x: list = field(default_factory=lambda: [30000.0, 100000.0])  # m, target box, 5 km inside the east edge
    target_y: list = field(default_factory=lambda: [5000.0, 70000.0])  # m, target box, 5 km inside the edges
    # Targets are drawn so that the shortest turn-then-straight path, plus the worst wind drift
    # wind.max * t_f and `reach_margin`, fits in v_xy t_f; and at least `min_path_frac` of it,
    # so the excess path to burn stays within a few S-turns inside the task space.
    min_path_frac: float = 0.75  # of v_xy t_f: at most 25% excess path, so it can be burned inside the space
    reach_margin: float = 2000.0  # m, slack beyond the worst wind drift
    min_start_separation: float = 3000.0  # m, launch spacing between aircraft
    min_target_separation: float = 3000.0  # m, distinct targets, so no two aircraft must meet at t_f
    # No launch onto a collision course that the turn performance cannot resolve: the straight launch
    # tracks of every pair stay `launch_clear_m` apart for the first `launch_clear_s`. (Two aircraft whose
    # straight tracks pass within the collision radius 5 s after launch stay inside it even when both
    # turn away at full rate from t = 0: a full-rate turn opens only about 0.2 km in 5 s, 1.4 km in 10 s.)
    launch_clear_m: float = 1000.0  # m, twice the collision radius
    launch_clear_s: float = 10.0  # s, the time two full-rate turns need to open about 2 km
    collision_radius: float = 500.0  # m, safety bubble, 0.7 s of flight at Mach 2
    neighbors: int = 3  # k nearest neighbours in each observation
    neighbor_scale: float = 20000.0  # m, relative neighbour positions are divided by this
    wind_cue: bool = True  # observe ground velocity minus air velocity (onboard air data + GNSS)
    arc_features: bool = True  # observe the heading errors to the two excess-burning arcs to the aim point
    # observe, per neighbour, the straight-line closest approach (body frame, / conflict_scale, clipped to
    # +-1) and its time (/ conflict_horizon_s, in [0, 1]); and the nearest edge (distance / edge_scale,
    # clipped to 1, and its bearing): the geometry of a conflict as a near-linear input, where the raw
    # offsets / neighbor_scale put a 500 m pass at 0.025
    conflict_features: bool = False
    conflict_scale: float = 2000.0  # m
    conflict_horizon_s: float = 20.0  # s
    edge_features: bool = False
    edge_scale: float = 10000.0  # m
    # intent on the datalink: each neighbour's assigned target (normalised like target_xy), last in the
    # observation, so that a neighbour's path can be predicted to t_f and not only on its current turn
    neighbor_intent: bool = False
    # Onboard safety layers on every policy's action (the classical law's escape reflex, separation layer
    # and geofence, `glider_torchrl.baseline`): off, as in the paper, where the policy alone keeps apart
    shield: bool = False
    shield_fence_m: float = 1000.0  # m, geofence: the last turn back inside keeps this far from the edge
    shield_fence_s: float = 40.0  # s, how far ahead the geofence flies its recovery turn (up to t_f)
    shield_escape_m: float = 600.0  # m, escape reflex of the shield (0 = off); the law's escape_m
    shield_sep_m: float = 800.0  # m, separation layer of the shield (0 = off); the law's sep_m
    shield_dc_m: float = 0.0  # m, look-ahead deconfliction of the shield (0 = off); the law's dc_m
    shield_dc_s: float = 20.0  # s, its look-ahead; the law's dc_horizon_s
    # planner switch (0 = off): where the policy's action, then the classical law, comes within this (m) of a
    # neighbour over shield_switch_s (the neighbours flying the law to their targets, with neighbor_intent),
    # the classical planner's plan is flown that step; the law's switch with avoid_m, avoid_horizon_s
    shield_switch_m: float = 0.0
    shield_switch_s: float = 100.0  # s, up to t_f
    shield_switch_train: bool = False  # also in the training episodes (false: only in evaluation and flight)
    shield_switch_latch: bool = False  # once switched, the classical planner flies the aircraft to the end of its flight
    shield_compile: bool = False  # torch.compile the switch's per-decision predictor step: 3.5x faster on CPU, compiles at start
    # neighbours on the switch's datalink (nearest first): more than the policy's `neighbors` gives the
    # switch its own observation with that many; -1: every other aircraft of the cluster; 0: the policy's
    shield_neighbors: int = -1
    record: bool = False  # keep whole trajectories (position, heading, yaw rate, action, wind)
    compile: bool = False  # torch.compile the step: faster at large B, costs a compile at start

    @property
    def t_f(self) -> float:
        """s, fixed flight time, Eq. 3 with z_f = 0."""
        return self.z0 / self.v_z

    @property
    def steps(self) -> int:
        return int(round(self.t_f / self.dt))

    @property
    def yaw_rate_max(self) -> float:
        """rad/s, lateral load-factor limit: r = n g / v."""
        return self.load_factor_max * G0 / self.v_xy

    @property
    def turn_radius(self) -> float:
        """m, minimum turn radius v / r_max."""
        return self.v_xy / self.yaw_rate_max

    def validate(self) -> "EnvConfig":
        p = "env."
        _check(int(self.agents) >= 1, p + "agents", self.agents, "integer >= 1")
        _check(int(self.clusters) >= 1, p + "clusters", self.clusters, "integer >= 1")
        _check(self.v_xy > 0, p + "v_xy", self.v_xy, "> 0 m/s")
        _check(self.v_z > 0, p + "v_z", self.v_z, "> 0 m/s")
        _check(0 < self.z0 <= self.space_z, p + "z0", self.z0, f"(0, space_z={self.space_z}] m")
        _check(self.dt > 0, p + "dt", self.dt, "> 0 s")
        _check(abs(self.t_f / self.dt - self.steps) < 1e-6 and self.steps >= 1, p + "dt", self.dt,
               f"a divisor of t_f = z0/v_z = {self.t_f:g} s")
        _check(int(self.substeps) >= 1, p + "substeps", self.substeps, "integer >= 1")
        _check(self.u_max > 0, p + "u_max", self.u_max, "> 0 rad/s^2")
        _check(self.load_factor_max > 0, p + "load_factor_max", self.load_factor_max, "> 0 g")
        for n in ("space_x", "space_y", "space_z"):
            _check(getattr(self, n) > 0, p + n, getattr(self, n), "> 0 m")
        _check_interval(p + "start_x", self.start_x, 0.0, self.space_x)
        _check_interval(p + "start_y", self.start_y, 0.0, self.space_y)
        _check_interval(p + "target_x", self.target_x, 0.0, self.space_x)
        _check_interval(p + "target_y", self.target_y, 0.0, self.space_y)
        _check_interval(p + "heading_deg", self.heading_deg, -180.0, 180.0)
        _check(0.0 <= self.min_path_frac < 1.0, p + "min_path_frac", self.min_path_frac, "[0, 1)")
        _check(self.reach_margin >= 0, p + "reach_margin", self.reach_margin, ">= 0 m")
        _check(self.min_start_separation >= 0, p + "min_start_separation", self.min_start_separation, ">= 0 m")
        _check(self.min_target_separation >= 0, p + "min_target_separation", self.min_target_separation, ">= 0 m")
        _check(self.launch_clear_m >= 0, p + "launch_clear_m", self.launch_clear_m, ">= 0 m")
        _check(self.launch_clear_s >= 0, p + "launch_clear_s", self.launch_clear_s, ">= 0 s")
        _check(self.collision_radius >= 0, p + "collision_radius", self.collision_radius, ">= 0 m")
        _check(0 <= int(self.neighbors) <= int(self.agents) - 1, p + "neighbors", self.neighbors,
               f"[0, agents-1={int(self.agents) - 1}]")
        _check(-1 <= int(self.shield_neighbors) <= int(self.agents) - 1, p + "shield_neighbors", self.shield_neighbors,
               f"-1 (all) or [0, agents-1={int(self.agents) - 1}]")
        for f in ("shield_fence_m", "shield_escape_m", "shield_sep_m", "shield_dc_m", "shield_switch_m"):
            _check(getattr(self, f) >= 0, p + f, getattr(self, f), ">= 0 m (0 = that layer off)")
        _check(self.shield_fence_s >= 1, p + "shield_fence_s", self.shield_fence_s, ">= 1 s")
        _check(self.shield_dc_s >= 1, p + "shield_dc_s", self.shield_dc_s, ">= 1 s")
        _check(self.shield_switch_s >= 1, p + "shield_switch_s", self.shield_switch_s, ">= 1 s")
        _check(self.neighbor_scale > 0, p + "neighbor_scale", self.neighbor_scale, "> 0 m")
        for f in ("conflict_scale", "conflict_horizon_s", "edge_scale"):
            _check(getattr(self, f) > 0, p + f, getattr(self, f), "> 0")
        return self


@dataclass
class WindConfig:
    mode: str = "gusty"  # paper Figs. 6-8(c) show wind speed varying in time: gusts on a mean wind
    max: float = 30.0  # m/s, maximum wind speed (paper Sec. 5)
    gust_fraction: float = 0.4  # share of `max` that may be gusts; the mean wind takes the rest
    modes: int = 6  # random Fourier modes of the gust field
    wavelength_km: list = field(default_factory=lambda: [5.0, 50.0])  # spatial scales of the gusts
    period_s: list = field(default_factory=lambda: [20.0, 200.0])  # temporal scales of the gusts

    MODES = ("none", "constant", "gusty")

    def validate(self) -> "WindConfig":
        p = "wind."
        _check(self.mode in self.MODES, p + "mode", self.mode, f"one of {list(self.MODES)}")
        _check(self.max >= 0, p + "max", self.max, ">= 0 m/s")
        _check(0.0 <= self.gust_fraction <= 1.0, p + "gust_fraction", self.gust_fraction, "[0, 1]")
        _check(int(self.modes) >= 1, p + "modes", self.modes, "integer >= 1")
        _check_interval(p + "wavelength_km", self.wavelength_km, 1e-3)
        _check_interval(p + "period_s", self.period_s, 1e-3)
        return self


@dataclass
class RewardConfig:
    K1: float = 1.0  # weight of the path term r_d, Eq. 8
    K2: float = 0.1  # weight of the control term r_u, Eq. 8: small, accuracy comes first
    K: float = 10.0  # terminal bonus, Eq. 10: r_f = K - D_f for a hit
    M: float = -10.0  # terminal value for a miss (D_f > hit_km), Eq. 10
    r_a: float = -2.0  # per step and aircraft, for a pair closer than the collision radius or leaving the space
    d_window_km: float = 1.0  # the "d < 1" window of Eq. 6, km
    d_gain: float = 0.1  # the 0.1 of Eq. 6
    d_bonus: float = 2.0  # the 2 of Eq. 6
    hit_km: float = 5.0  # miss threshold, km (paper Sec. 5)
    terminal_gain: float = 1.0  # multiplies D_f in Eq. 10 (1 = paper); >1 sharpens precision below 1 km
    # Eq. 6 replaces the progress term by the bonus inside the window, so d < 1 km earns the same
    # whatever d is. With True the progress term d_gain (d' - d) is paid inside the window too: as
    # d = D_f at t_f, the progress terms sum to d_gain (d_0 - D_f), a dense signal for the miss itself.
    shaping_inside_window: bool = False
    # Safety shaping (not in the paper, whose r_a is paid only while a pair is inside the radius or an
    # aircraft is outside: at 1360 m/s of closing that is one 2 s step, too late to steer clear).
    # r_s = -w_conflict * clip(1 - d_cpa / conflict_m, 0, 1) - w_edge * clip(1 - margin / edge_m, 0, 1)
    # per step, with d_cpa the straight-line closest approach (m) to the nearest other aircraft within
    # conflict_s (s, and before t_f), and margin the distance (m) to the nearest edge of the task space.
    w_conflict: float = 0.0
    conflict_m: float = 1000.0
    conflict_s: float = 10.0
    w_edge: float = 0.0
    edge_m: float = 2000.0
    w_override: float = 0.0  # with env.shield=true, paid per step the shield overrides an aircraft's action

    def validate(self) -> "RewardConfig":
        p = "reward."
        _check(self.r_a <= 0, p + "r_a", self.r_a, "<= 0 (a penalty)")
        _check(self.d_window_km > 0, p + "d_window_km", self.d_window_km, "> 0 km")
        _check(self.hit_km > 0, p + "hit_km", self.hit_km, "> 0 km")
        _check(self.terminal_gain >= 0, p + "terminal_gain", self.terminal_gain, ">= 0")
        for f in ("w_conflict", "w_edge", "w_override"):
            _check(getattr(self, f) >= 0, p + f, getattr(self, f), ">= 0 (the weight of a penalty)")
        for f in ("conflict_m", "conflict_s", "edge_m"):
            _check(getattr(self, f) > 0, p + f, getattr(self, f), "> 0")
        for f in ("K1", "K2", "K", "M", "d_gain", "d_bonus"):
            v = getattr(self, f)
            _check(math.isfinite(v), p + f, v, "a finite number")
        return self


def from_mapping(cls, mapping) -> Any:
    """Build a config dataclass from a dict-like (e.g. an OmegaConf node), ignoring unknown keys
    only where the dataclass has no such field; unknown keys are an error."""
    if isinstance(mapping, cls):
        return mapping
    names = {f.name for f in fields(cls)}
    mapping = dict(mapping or {})
    unknown = sorted(set(mapping) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(names)}")
    return cls(**{k: (list(v) if isinstance(v, (list, tuple)) or type(v).__name__ == "ListConfig" else v)
                  for k, v in mapping.items()})
