"""Who flies to which target: a minimum-cost assignment of a cluster's aircraft to its target set.

Every aircraft solves the same problem from the mission broadcast (env.observation.mission_layout: the
cluster's world states in callsign order and the target set), with the same deterministic code, so every
aircraft's copy of the assignment agrees; each then flies its own row. Batched over problems P (one per
aircraft of every cluster), over N aircraft and M = N targets.

The cost, in km of expected miss, of aircraft i flying to target j with t_go seconds left (fixed arrival time,
Eq. 3): with L_ij the shortest turn-then-straight path (m) from i's position and heading to j, the path it is
sure to fly whatever the wind, reach = (v_xy - wind_max) t_go - reach_margin, and the shortest path it
may fly and still burn the excess inside the space, lo = min_path_frac v_xy t_go (both as in the draw,
sim.scenario.path_window),

    c_ij = v_j / mean(v) * min(relu(L_ij - reach) / 1000, hit_km)   reachability in t_f: km it may fall short
         + relu(lo - L_ij) / 1000                                     path excess to burn past the draw's bound
    U_j  = v_j / mean(v) * hit_km                                     a target no aircraft covers: a full miss

and an assignment's cost is the sum of c over the aircraft that fly (not lost) and U over the targets none
covers. `allocate` solves it exactly (scipy's linear_sum_assignment, rectangular when aircraft are lost: it then
covers the most valuable targets they reach). The conflicts an assignment creates are left to the onboard
layers: a pairwise term on the chords to the targets, untangled by 2-opt swaps, left as many colliding pairs
(docs/results.md, "What was tried").
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..sim.config import ScenarioConfig
from ..sim.dynamics import turn_then_straight_length


def own_target(m: dict, M: int) -> torch.Tensor:
    """[P, N, M] bool: target j is the one aircraft i flies to now (the broadcast's)."""
    return torch.arange(M, device=m["target"].device) == m["target"].unsqueeze(-1)


def unary_costs(m: dict, cfg: ScenarioConfig, wind_max: float, hit_km: float, in_flight: bool = False):
    """c [P, N, M] and U [P, M] (km) of the mission broadcast m (Layout.mission, [P, ...]). in_flight: the
    path goes to the aim point target - wind t_go, the reach is v_xy t_go, and the excess term is a new
    target's only (see `allocate`)."""
    t_go = m["t_go"].unsqueeze(-1).unsqueeze(-1)  # s, [P, 1, 1]
    tx, ty = m["tx"].unsqueeze(-2), m["ty"].unsqueeze(-2)
    if in_flight:  # the air path to the aim point that cancels the drift of the wind the aircraft senses
        tx, ty = tx - m["wx"].unsqueeze(-1) * t_go, ty - m["wy"].unsqueeze(-1) * t_go
    x, y, phi = m["x"].unsqueeze(-1), m["y"].unsqueeze(-1), m["phi"].unsqueeze(-1)
    length = turn_then_straight_length(x, y, phi, tx, ty, cfg.turn_radius)  # m, the shortest turn-then-straight
    own = own_target(m, length.shape[-1])
    if in_flight:  # its own target inside the turning circle on its side: the straight distance (see `allocate`)
        side = torch.sign(torch.cos(phi) * (ty - y) - torch.sin(phi) * (tx - x))  # +1: on the left
        cx, cy = x - side * cfg.turn_radius * torch.sin(phi), y + side * cfg.turn_radius * torch.cos(phi)
        near = torch.hypot(tx - cx, ty - cy) < cfg.turn_radius
        length = torch.where(near & own, torch.hypot(tx - x, ty - y), length)
    weight = m["value"] / m["value"].mean(-1, keepdim=True)  # [P, M]
    reach = cfg.v_xy * t_go if in_flight else (cfg.v_xy - wind_max) * t_go - cfg.reach_margin
    short = ((length - reach).clamp_min(0.0) / 1000.0).clamp(max=hit_km)  # inf (inside both circles) -> hit_km
    c = weight.unsqueeze(-2) * short
    excess = (cfg.min_path_frac * cfg.v_xy * t_go - length).clamp_min(0.0) / 1000.0  # km past the draw's bound
    c = c + (excess * ~own if in_flight else excess)  # in flight, the excess of a new target only
    return c, weight * hit_km


def total_cost(m: dict, index: torch.Tensor, c: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
    """[P] km: the cost of the assignment `index` [P, N] (lost aircraft cover nothing)."""
    alive = ~m["lost"]
    unary = (c.gather(-1, index.unsqueeze(-1)).squeeze(-1) * alive).sum(-1)
    covered = torch.zeros_like(U).scatter_add(-1, index, alive.to(U.dtype)) > 0
    return unary + (U * ~covered).sum(-1)


def solve(c: torch.Tensor, U: torch.Tensor, lost: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """[P, N]: the minimum of sum c over the aircraft not lost plus U over the targets left uncovered, exactly
    (linear_sum_assignment on c - U, one problem at a time on the CPU). Lost aircraft keep `fallback`."""
    cost = (c - U.unsqueeze(-2)).detach().cpu().double().numpy()
    alive = (~lost).cpu().numpy()
    out = fallback.detach().cpu().numpy().copy()
    for p in range(cost.shape[0]):
        rows = np.flatnonzero(alive[p])
        if rows.size == 0:
            continue
        r, col = linear_sum_assignment(cost[p][rows])
        out[p, rows[r]] = col
        if rows.size < cost.shape[1]:  # lost aircraft keep a target no survivor flies to
            free = np.setdiff1d(np.arange(cost.shape[2]), col)
            dead = np.flatnonzero(~alive[p])
            out[p, dead] = free[: dead.size]
    return torch.as_tensor(out, device=c.device)


def allocate(
    m: dict, cfg: ScenarioConfig, wind_max: float, hit_km: float, in_flight: bool = False, switch_km: float = 0.0
):
    """The assignment [P, N] of every problem of the broadcast m, and its cost [P] (km); also the cost of the
    assignment the broadcast holds (the hysteresis of the in-flight allocation). switch_km: the cost of each
    aircraft that changes target (in flight: a change must pay for itself, and of the many assignments of
    equal cost the one that moves fewest aircraft wins).

    in_flight: the path is measured to each target's aim point (the drift of the wind each aircraft senses taken
    out), with no margins, and the excess counts for a new target only. By then the aircraft fly arcs that burn
    their excess to exactly v_xy t_go: the launch's margins would call every target short late in the flight,
    and the excess of its own target is being burned. An aircraft's own target inside its turning circle
    (15.7 km radius) on that side, where the shortest turn-then-straight path goes the long way round and the
    law's arcs reach it in far less, counts its straight distance; another target there keeps the long way, a
    path the aircraft surely can fly."""
    c, U = unary_costs(m, cfg, wind_max, hit_km, in_flight)
    if switch_km > 0:
        c = c + switch_km * ~own_target(m, c.shape[-1])
    index = solve(c, U, m["lost"], m["target"])
    return index, total_cost(m, index, c, U), total_cost(m, m["target"], c, U)
