"""Typed gains of the classical guidance: the range-excess law, its planner and its reflex layers.

Units: m, s, rad (deg where a name says so); plan costs in km. Each default carries its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..checks import check


@dataclass(frozen=True)
class LawGains:
    """The excess-matching law's loop (guidance.law.command)."""

    kp: float = 4.6  # heading error (rad) -> yaw-rate demand in units of r_max: 1 / (5 s * r_max)
    kd: float = 1.0  # yaw-rate error (units of r_max) -> normalised yaw acceleration; r_max / (u_max dt) = 1.08
    final_s: float = 2.0  # s: fly straight at the aim point when t_go is below this

    def validate(self) -> "LawGains":
        for n in ("kp", "kd"):
            check(getattr(self, n) > 0, n, getattr(self, n), "> 0")
        check(self.final_s >= 0, "final_s", self.final_s, ">= 0 s")
        return self


@dataclass(frozen=True)
class PlannerGains:
    """The predictor over turn-ons (guidance.planner.Planner): grid, and the cost of a plan."""

    turn_step_deg: float = 10.0  # spacing of the candidate turn-ons over [-max_turn_deg, max_turn_deg]
    max_turn_deg: float = 170.0  # largest candidate turn-on (below 180: the turn direction stays unambiguous)
    fine_step_deg: float = 2.5  # then candidates this far apart around the best one (0: none)
    reach_deg: float = 5.0  # a turn-on is complete within this of its heading
    boundary_m: float = 2500.0  # m, predicted ground track kept this far inside the task space ...
    w_boundary: float = 20.0  # ... at this cost (km per km of intrusion): above w_avoid, avoidance never pushes out
    avoid_m: float = 800.0  # m, predicted distance to a neighbour below which a plan costs ...
    w_avoid: float = 20.0  # ... this much (km per unit of (radius - distance) / radius); 0 m: no avoidance
    avoid_horizon_s: float = 20.0  # s, look-ahead of the neighbour check: 27 km of closing at 1360 m/s
    # neighbours predicted flying this law to their own targets (their intent, on the datalink), where
    # False predicts them on their observed yaw rates (circles: the arcs the law flies)
    intent: bool = False
    # a plan must pass each neighbour in the sense the nominal plan does: both aircraft of a pair then
    # widen the gap on the same side
    sense: bool = False
    sense_penalty: float = 2.0  # avoid_m: a pass on the other side counts this much nearer than it is
    avoid_fade_mps: float = 0.0  # m/s: a predicted pass t s ahead counts as t * this wider (0: every time alike)
    w_turn: float = 0.3  # plan cost (km) per rad of turn-on
    curv_soft: float = 0.6  # plans whose arcs need more than this fraction of the yaw-rate bound ...
    w_curv: float = 1.0  # ... cost this much (km per unit beyond it): a margin for later corrections

    def validate(self) -> "PlannerGains":
        check(
            0 < self.turn_step_deg <= self.max_turn_deg < 180,
            "turn_step_deg/max_turn_deg",
            (self.turn_step_deg, self.max_turn_deg),
            "0 < turn_step_deg <= max_turn_deg < 180 deg",
        )
        for n in (
            "fine_step_deg",
            "reach_deg",
            "boundary_m",
            "w_boundary",
            "avoid_m",
            "w_avoid",
            "w_turn",
            "curv_soft",
            "w_curv",
            "avoid_fade_mps",
            "sense_penalty",
        ):
            check(getattr(self, n) >= 0, n, getattr(self, n), ">= 0")
        check(self.avoid_horizon_s > 0, "avoid_horizon_s", self.avoid_horizon_s, "> 0 s")
        return self


# the strongest: each neighbour, from the datalink, predicted flying the law to its own target (its intent) to t_f,
# a 1 km check, and each conflict passed on the side the nominal paths pass
PLANNER = PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True)
# the named classical baselines of `python evaluate.py policy=baseline baseline=<name>`, the default first
BASELINES = {
    "planner": PLANNER,
    # the range-excess law on the observation alone: its 3 nearest neighbours on their yaw rates, 20 s ahead
    "law": PlannerGains(),
    # the planner for dense clusters: a pass t s ahead counts 10 t m wider, and one on the other side 1 km nearer
    # (not 2 km: in a launch box of 48 the sense of many passes binds, and every turn flips one); the separation
    # layer alone as its reflexes (BASELINE_REFLEXES): the fewest colliding pairs at 48 (docs/results.md)
    "dense": replace(PLANNER, avoid_fade_mps=10.0, sense_penalty=1.0),
}
BASELINE_NAMES = tuple(BASELINES)


@dataclass(frozen=True)
class ReflexGains:
    """The law's own reactive layers (guidance.reflexes), on by default in the classical baseline."""

    escape_m: float = 600.0  # m, a straight-line closest approach below this ... (0: off)
    escape_s: float = 8.0  # s, ... within this many seconds overrides the plan with a full-rate turn away
    sep_m: float = 800.0  # m, separation layer: a predicted approach below this ... (0: off)
    sep_horizon_s: float = 10.0  # s, ... within this horizon (both aircraft on their current turn rates) ...
    sep_step_s: float = 0.5  # s, (prediction step) ... replaces the plan by the gentlest turn that keeps sep_m,
    sep_rates: tuple = (0.25, 0.5, 1.0)  # ... among turns to these yaw rates (units of r_max), both sides

    def validate(self) -> "ReflexGains":
        for n in ("escape_m", "sep_m"):
            check(getattr(self, n) >= 0, n, getattr(self, n), ">= 0 m (0 = off)")
        for n in ("escape_s", "sep_horizon_s", "sep_step_s"):
            check(getattr(self, n) > 0, n, getattr(self, n), "> 0 s")
        return self


OFF = ReflexGains(escape_m=0.0, sep_m=0.0)  # no reflex layer: the planner alone
# each named baseline's reflexes, where not ReflexGains(): "dense" flies the separation layer alone at 0.6 km, which
# at 24 and 48 aircraft beat the escape reflex with the 0.8 km layer on miss, hits and pairs (docs/results.md)
BASELINE_REFLEXES = {"dense": ReflexGains(escape_m=0.0, sep_m=600.0)}
