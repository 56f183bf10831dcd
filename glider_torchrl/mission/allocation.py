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
    + conflict_km per pair of aircraft that pass within conflict_m (m) of each other, each flown along the
      straight chord to its target at the uniform speed that arrives at t_f (`closest_approach`)

and an assignment's cost is the sum of c over the aircraft that fly (not lost), U over the targets none covers,
and the conflicts. `allocate` solves the unary part exactly (scipy's linear_sum_assignment, rectangular when
aircraft are lost: it then covers the most valuable targets they reach), then removes conflicts by swapping
the targets of pairs while the whole cost falls (a batched 2-opt).
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..sim.config import ScenarioConfig
from ..sim.dynamics import turn_then_straight_length


def closest_approach(a0, a1, b0, b1):
    """m, closest approach of two aircraft that fly from a0 to a1 and from b0 to b1 ([..., 2] each, m) at
    uniform speeds over the same time (they arrive together, Eq. 3): the relative motion is a straight line,
    r(s) = r0 + s dr for s in [0, 1], closest at s* = clamp(-r0.dr / |dr|^2, 0, 1)."""
    r0 = b0 - a0
    dr = (b1 - b0) - (a1 - a0)
    s = (-(r0 * dr).sum(-1) / (dr * dr).sum(-1).clamp_min(1e-9)).clamp(0.0, 1.0)
    return torch.linalg.vector_norm(r0 + s.unsqueeze(-1) * dr, dim=-1)


def unary_costs(m: dict, cfg: ScenarioConfig, wind_max: float, hit_km: float, in_flight: bool = False):
    """c [P, N, M] and U [P, M] (km) of the mission broadcast m (Layout.mission, [P, ...]). in_flight: the
    path goes to the aim point target - wind t_go, the reach is v_xy t_go, and there is no excess term
    (see `allocate`)."""
    t_go = m["t_go"].unsqueeze(-1).unsqueeze(-1)  # s, [P, 1, 1]
    tx, ty = m["tx"].unsqueeze(-2), m["ty"].unsqueeze(-2)
    if in_flight:  # the air path to the aim point that cancels the drift of the wind the aircraft senses
        tx, ty = tx - m["wx"].unsqueeze(-1) * t_go, ty - m["wy"].unsqueeze(-1) * t_go
    x, y, phi = m["x"].unsqueeze(-1), m["y"].unsqueeze(-1), m["phi"].unsqueeze(-1)
    length = turn_then_straight_length(x, y, phi, tx, ty, cfg.turn_radius)  # m, the shortest turn-then-straight
    if in_flight:  # its own target inside the turning circle on its side: the straight distance (see `allocate`)
        side = torch.sign(torch.cos(phi) * (ty - y) - torch.sin(phi) * (tx - x))  # +1: on the left
        cx, cy = x - side * cfg.turn_radius * torch.sin(phi), y + side * cfg.turn_radius * torch.cos(phi)
        near = torch.hypot(tx - cx, ty - cy) < cfg.turn_radius
        own = torch.arange(length.shape[-1], device=length.device) == m["target"].unsqueeze(-1)  # [P, N, M]
        length = torch.where(near & own, torch.hypot(tx - x, ty - y), length)
    weight = (m["value"] / m["value"].mean(-1, keepdim=True))  # [P, M]
    reach = cfg.v_xy * t_go if in_flight else (cfg.v_xy - wind_max) * t_go - cfg.reach_margin
    short = ((length - reach).clamp_min(0.0) / 1000.0).clamp(max=hit_km)  # inf (inside both circles) -> hit_km
    c = weight.unsqueeze(-2) * short
    if not in_flight:
        c = c + (cfg.min_path_frac * cfg.v_xy * t_go - length).clamp_min(0.0) / 1000.0
    return c, weight * hit_km


def _tracks(m: dict, index: torch.Tensor):
    """Each aircraft's straight track to its target: start, end [P, N, 2] (m)."""
    start = torch.stack([m["x"], m["y"]], -1)
    end = torch.stack([m["tx"].gather(-1, index), m["ty"].gather(-1, index)], -1)
    return start, end


def conflicts(m: dict, index: torch.Tensor, conflict_m: float) -> torch.Tensor:
    """[P, N, N] bool: pairs of aircraft (neither lost) that pass within conflict_m on their chords to their
    targets (`closest_approach`)."""
    s, e = _tracks(m, index)
    d = closest_approach(s.unsqueeze(-2), e.unsqueeze(-2), s.unsqueeze(-3), e.unsqueeze(-3))
    alive = ~m["lost"]
    pair = alive.unsqueeze(-1) & alive.unsqueeze(-2) & ~torch.eye(index.shape[-1], dtype=torch.bool,
                                                                   device=index.device)
    return (d < conflict_m) & pair


def total_cost(m: dict, index: torch.Tensor, c: torch.Tensor, U: torch.Tensor, conflict_km: float,
               conflict_m: float) -> torch.Tensor:
    """[P] km: the cost of the assignment `index` [P, N] (lost aircraft cover nothing)."""
    alive = ~m["lost"]
    unary = (c.gather(-1, index.unsqueeze(-1)).squeeze(-1) * alive).sum(-1)
    covered = torch.zeros_like(U).scatter_add(-1, index, alive.to(U.dtype)) > 0
    pairs = conflicts(m, index, conflict_m).sum((-1, -2)) / 2
    return unary + (U * ~covered).sum(-1) + conflict_km * pairs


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


def untangle(m: dict, index: torch.Tensor, c: torch.Tensor, conflict_km: float, conflict_m: float,
             max_swaps: int | None = None) -> torch.Tensor:
    """Swap the targets of the pair of aircraft (neither lost) whose swap lowers the assignment's cost most, in
    every problem at once, until no swap lowers it (a 2-opt local search; at most N^2 swaps). Each pass works
    on the problems the last one improved only."""
    P, N = index.shape
    iu, ku = torch.triu_indices(N, N, 1, device=index.device)  # candidate pairs (i < k)
    S = iu.numel()
    others = torch.ones(S, N, dtype=c.dtype, device=c.device)  # the aircraft other than the pair
    others[torch.arange(S), iu] = 0.0
    others[torch.arange(S), ku] = 0.0
    index = index.clone()
    active = torch.arange(P, device=index.device)
    for _ in range(N * N if max_swaps is None else max_swaps):
        if active.numel() == 0:
            break
        sub = {k: m[k][active] for k in ("x", "y", "tx", "ty", "lost")}
        idx, cc, alive = index[active], c[active], ~sub["lost"]
        rows = torch.arange(active.numel(), device=index.device)
        start = torch.stack([sub["x"], sub["y"]], -1)
        tgt = torch.stack([sub["tx"], sub["ty"]], -1)  # [A, M, 2]
        s, e = _tracks(sub, idx)
        conf = conflicts(sub, idx, conflict_m).to(c.dtype)  # [A, N, N]
        # tracks after the swap of pair (i, k): i to k's target, k to i's
        e_i = tgt.gather(1, idx[:, ku].unsqueeze(-1).expand(-1, -1, 2))  # [A, S, 2]
        e_k = tgt.gather(1, idx[:, iu].unsqueeze(-1).expand(-1, -1, 2))
        s_i, s_k = start[:, iu], start[:, ku]

        def against_all(a0, a1):  # [A, S, N]: the new track's conflicts with every current track
            d = closest_approach(a0.unsqueeze(-2), a1.unsqueeze(-2), s.unsqueeze(1), e.unsqueeze(1))
            return ((d < conflict_m) & alive.unsqueeze(1)).to(c.dtype)

        new = ((against_all(s_i, e_i) + against_all(s_k, e_k)) * others).sum(-1) \
            + (closest_approach(s_i, e_i, s_k, e_k) < conflict_m).to(c.dtype)
        old = ((conf[:, iu] + conf[:, ku]) * others).sum(-1) + conf[:, iu, ku]
        ci = lambda i, j: cc[rows.unsqueeze(-1), i, idx[:, j]]  # noqa: E731  c of aircraft i to j's target
        du = ci(iu, ku) + ci(ku, iu) - ci(iu, iu) - ci(ku, ku)
        delta = du + conflict_km * (new - old)
        delta = torch.where(alive[:, iu] & alive[:, ku], delta, torch.zeros_like(delta))
        best, s_best = delta.min(-1)
        go = best < -1e-6
        p = active[go]
        i, k = iu[s_best[go]], ku[s_best[go]]
        a_i, a_k = index[p, i].clone(), index[p, k].clone()
        index[p, i], index[p, k] = a_k, a_i
        active = p
    return index


def allocate(m: dict, cfg: ScenarioConfig, wind_max: float, hit_km: float, conflict_km: float,
             conflict_m: float, in_flight: bool = False, switch_km: float = 0.0):
    """The assignment [P, N] of every problem of the broadcast m, and its cost [P] (km); also the cost of the
    assignment the broadcast holds (the hysteresis of the in-flight allocation). switch_km: the cost of each
    aircraft that changes target (in flight: a change must pay for itself, and of the many assignments of
    equal cost the one that moves fewest aircraft wins).

    in_flight: the cost keeps the reach and the value, with the path measured to each target's aim point (the
    drift of the wind each aircraft senses taken out), and no margins, excess or chord conflicts. By then the
    aircraft fly arcs that burn their excess to exactly v_xy t_go: the launch's margins would call every target
    short late in the flight, and its chords no longer are the tracks (the onboard layers keep the separation).
    An aircraft's own target inside its turning circle (15.7 km radius) on that side, where the shortest
    turn-then-straight path goes the long way round and the law's arcs reach it in far less, counts its
    straight distance; another target there keeps the long way, a path the aircraft surely can fly."""
    c, U = unary_costs(m, cfg, wind_max, hit_km, in_flight)
    conflict_km = 0.0 if in_flight else conflict_km
    if switch_km > 0:
        keep = torch.arange(c.shape[-1], device=c.device) == m["target"].unsqueeze(-1)  # [P, N, M]
        c = c + switch_km * ~keep
    index = solve(c, U, m["lost"], m["target"])
    if conflict_km > 0:
        index = untangle(m, index, c, conflict_km, conflict_m)
    cost = total_cost(m, index, c, U, conflict_km, conflict_m)
    current = total_cost(m, m["target"], c, U, conflict_km, conflict_m)
    return index, cost, current
