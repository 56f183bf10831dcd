"""Typed configuration of the scenario and the wind: every choice the paper leaves open, made once.

Each default carries its one-line reason; `validate()` turns an out-of-range value into an error that
names the field and its allowed range. Units: m, s, rad (deg where a name says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..checks import check, check_interval

G0 = 9.80665  # m/s^2, standard gravity
PAPER_AGENTS = 12  # aircraft per cluster (paper Sec. 5); the one place this default is written


@dataclass
class ScenarioConfig:
    agents: int = PAPER_AGENTS  # aircraft per cluster
    clusters: int = 32  # clusters stepped together (batch size B): 32 episodes per training iteration
    v_xy: float = 680.0  # m/s, Mach 2 at 340 m/s (paper Sec. 5)
    v_z: float = 150.0  # m/s, sink rate: t_f = z0/v_z = 100 s gives 68 km of path, fits the 105 km space
    z0: float = 15000.0  # m, initial altitude (paper Sec. 5)
    dt: float = 2.0  # s, decision interval: 50 decisions per episode, a short horizon for gamma = 0.99
    u_max: float = 0.02  # rad/s^2, yaw acceleration bound: full yaw rate reached in about 2 s
    load_factor_max: float = 3.0  # g, lateral load factor: yaw rate <= n g / v_xy = 0.043 rad/s
    space_x: float = 105000.0  # m, task space length (paper Sec. 5)
    space_y: float = 75000.0  # m, task space width (paper Sec. 5)
    space_z: float = 30000.0  # m, task space height (paper Sec. 5)
    start_x: list = field(default_factory=lambda: [5000.0, 35000.0])  # m, launch box: the western third
    start_y: list = field(default_factory=lambda: [15000.0, 60000.0])  # m, a turn radius from the side edges
    heading_deg: list = field(default_factory=lambda: [-60.0, 60.0])  # launch heading about +x: into the space
    target_x: list = field(default_factory=lambda: [30000.0, 100000.0])  # m, target box, 5 km inside the east edge
    target_y: list = field(default_factory=lambda: [5000.0, 70000.0])  # m, target box, 5 km inside the edges
    # the shortest turn-then-straight path to a target, plus the worst wind drift wind.max t_f and
    # reach_margin, fits in v_xy t_f; and is at least min_path_frac of it
    min_path_frac: float = 0.75  # of v_xy t_f: at most 25% excess path, burnable inside the space
    reach_margin: float = 2000.0  # m, slack beyond the worst wind drift
    min_start_separation: float = 3000.0  # m, launch spacing between aircraft
    min_target_separation: float = 3000.0  # m, distinct targets: no two aircraft must meet at t_f
    # straight launch tracks of every pair stay launch_clear_m apart for launch_clear_s: no launch onto a
    # collision course that no control resolves (a full-rate turn opens only about 0.2 km in 5 s)
    launch_clear_m: float = 1000.0  # m, twice the collision radius
    launch_clear_s: float = 10.0  # s, the time two full-rate turns need to open about 2 km
    collision_radius: float = 500.0  # m, safety bubble: 0.7 s of flight at Mach 2
    neighbors: int = 3  # k nearest neighbours in each actor's observation
    neighbor_scale: float = 20000.0  # m, relative neighbour positions are divided by this
    wind_cue: bool = True  # observe ground velocity minus air velocity (onboard air data + GNSS)
    # the wind cue (and the aim point and arcs built on it): "sensed", ground velocity less air velocity now;
    # "mean", that sensed wind averaged over the decisions since launch: the gusts average out over the drift still
    # to come, and the planner's miss falls by a fifth (docs/results.md, "The wind cue")
    wind_estimate: str = "mean"
    arc_features: bool = True  # observe the two excess-burning arcs to the aim point and their flight director
    # who flies to which target (the paper's future work): "preassigned" draws one reachable target per aircraft
    # (the paper's setting); "random", "launch" and "dynamic" give each cluster a set of N targets (that draw,
    # shuffled: a reachable assignment exists, and no target comes to the aircraft it was drawn for), handed out
    # in that random order ("random"), by the onboard allocation at launch ("launch") or at launch and in
    # flight ("dynamic"; glider_torchrl.mission)
    assignment: str = "preassigned"
    # value of each target of the set, in set order (len agents, each > 0); []: every target worth 1. The
    # allocation then maximises the value reached
    target_values: list = field(default_factory=list)
    # stretches the task space and both boxes across the flight (y), every path's length kept: a larger cluster at a
    # chosen density (96 aircraft at 2 fly at the density of 48 in the paper's space)
    area_scale: float = 1.0
    record: bool = False  # keep whole trajectories (position, heading, yaw rate, action, wind)
    compile: bool = False  # torch.compile the step: faster at large B, costs a compile at start

    ASSIGNMENTS = ("preassigned", "random", "launch", "dynamic")
    WIND_ESTIMATES = ("sensed", "mean")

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

    @property
    def density(self) -> float:
        """Aircraft per 1000 km^2 of task space."""
        return int(self.agents) / (self.space_x * self.space_y) * 1e9

    def laid_out(self) -> "ScenarioConfig":
        """This scenario with space_y, start_y and target_y times `area_scale`, and area_scale then 1: what the env
        and every layer read. Idempotent."""
        k = float(self.area_scale)
        if k == 1.0:
            return self
        return replace(
            self,
            area_scale=1.0,
            space_y=k * self.space_y,
            start_y=[k * float(v) for v in self.start_y],
            target_y=[k * float(v) for v in self.target_y],
        )

    def validate(self) -> "ScenarioConfig":
        p = "env."
        check(int(self.agents) >= 1, "agents", self.agents, "integer >= 1")
        check(self.area_scale > 0, p + "area_scale", self.area_scale, "> 0 (1: the paper's task space)")
        check(int(self.clusters) >= 1, p + "clusters", self.clusters, "integer >= 1")
        check(self.v_xy > 0, p + "v_xy", self.v_xy, "> 0 m/s")
        check(self.v_z > 0, p + "v_z", self.v_z, "> 0 m/s")
        check(0 < self.z0 <= self.space_z, p + "z0", self.z0, f"(0, space_z={self.space_z}] m")
        check(self.dt > 0, p + "dt", self.dt, "> 0 s")
        check(
            abs(self.t_f / self.dt - self.steps) < 1e-6 and self.steps >= 1,
            p + "dt",
            self.dt,
            f"a divisor of t_f = z0/v_z = {self.t_f:g} s",
        )
        check(self.u_max > 0, p + "u_max", self.u_max, "> 0 rad/s^2")
        check(self.load_factor_max > 0, p + "load_factor_max", self.load_factor_max, "> 0 g")
        for n in ("space_x", "space_y", "space_z"):
            check(getattr(self, n) > 0, p + n, getattr(self, n), "> 0 m")
        check_interval(p + "start_x", self.start_x, 0.0, self.space_x)
        check_interval(p + "start_y", self.start_y, 0.0, self.space_y)
        check_interval(p + "target_x", self.target_x, 0.0, self.space_x)
        check_interval(p + "target_y", self.target_y, 0.0, self.space_y)
        check_interval(p + "heading_deg", self.heading_deg, -180.0, 180.0)
        check(0.0 <= self.min_path_frac < 1.0, p + "min_path_frac", self.min_path_frac, "[0, 1)")
        for n in (
            "reach_margin",
            "min_start_separation",
            "min_target_separation",
            "launch_clear_m",
            "collision_radius",
        ):
            check(getattr(self, n) >= 0, p + n, getattr(self, n), ">= 0 m")
        check(self.launch_clear_s >= 0, p + "launch_clear_s", self.launch_clear_s, ">= 0 s")
        # past agents-1, the slots repeat the farthest other aircraft (env.observation.nearest): a shared
        # actor trained with k neighbours flies a smaller cluster with the layout it was trained on
        check(
            int(self.neighbors) >= 0 and (int(self.agents) >= 2 or int(self.neighbors) == 0),
            p + "neighbors",
            self.neighbors,
            "integer >= 0, and 0 for a single aircraft",
        )
        check(self.neighbor_scale > 0, p + "neighbor_scale", self.neighbor_scale, "> 0 m")
        check(
            self.wind_estimate in self.WIND_ESTIMATES,
            p + "wind_estimate",
            self.wind_estimate,
            f"one of {list(self.WIND_ESTIMATES)}",
        )
        check(
            self.assignment in self.ASSIGNMENTS, p + "assignment", self.assignment, f"one of {list(self.ASSIGNMENTS)}"
        )
        values = list(self.target_values)
        check(
            not values or (len(values) == int(self.agents) and all(float(v) > 0 for v in values)),
            p + "target_values",
            values,
            f"[] or {int(self.agents)} values > 0 (one per target, env.agents)",
        )
        check(
            not values or self.assignment != "preassigned",
            p + "target_values",
            values,
            "[] with env.assignment=preassigned (values weigh the allocation of a target set)",
        )
        return self

    def values(self) -> list[float]:
        """The targets' values in set order (1 each by default)."""
        return [float(v) for v in self.target_values] or [1.0] * int(self.agents)


@dataclass
class WindConfig:
    mode: str = "gusty"  # the paper's Figs. 6-8(c) show wind speed varying in time: gusts on a mean wind
    max: float = 30.0  # m/s, maximum wind speed (paper Sec. 5)

    MODES = ("none", "constant", "gusty")

    def validate(self) -> "WindConfig":
        p = "wind."
        check(self.mode in self.MODES, p + "mode", self.mode, f"one of {list(self.MODES)}")
        check(self.max >= 0, p + "max", self.max, ">= 0 m/s")
        return self
