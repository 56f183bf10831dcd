"""The classical law's own reactive layers, on top of its planner's action (the baseline flies them).

- Escape reflex (`escape_m` > 0): a straight-line closest approach nearer than `escape_m` within `escape_s`
  overrides the plan with a full-rate turn away from that point.
- Separation layer (`sep_m` > 0): each neighbour predicted on its own yaw rate and the aircraft under its
  plan for `sep_horizon_s`; a closest approach below `sep_m` replaces the plan by the gentlest turn that
  keeps `sep_m`.

Inputs: the own state (`Layout.own_state`), the observation's neighbour tracks (`Layout.tracks`) and the
action [...]; everything is elementwise over the leading shape.
"""

from __future__ import annotations

import math

import torch

from ..sim.config import ScenarioConfig
from .gains import LawGains, ReflexGains
from .law import Law, closest_approach_time, swept_distance


class Reflexes:
    def __init__(self, cfg: ScenarioConfig, gains: ReflexGains = ReflexGains(), law: LawGains = LawGains()):
        self.cfg, self.g, self.law = cfg, gains.validate(), Law(cfg, law)

    def __call__(self, st: dict, nb: dict | None, a: torch.Tensor) -> torch.Tensor:
        if nb is None or nb["rel"].shape[-2] == 0:
            return a
        return self.separate(st, nb, self.escape(st, nb, a))

    def escape(self, st, nb, a):
        """A neighbour whose straight-line closest approach is nearer than `escape_m` within `escape_s` (and
        before t_f) makes the aircraft turn at full rate away from the side of that point (right when it is
        dead ahead); each aircraft's turn widens the miss, so both add up."""
        g = self.g
        if g.escape_m <= 0:
            return a
        rel, relv = nb["rel"], nb["relv"]
        t_cpa = closest_approach_time(rel[..., 0], rel[..., 1], relv[..., 0], relv[..., 1])
        cpa = rel + relv * t_cpa.unsqueeze(-1)
        d_cpa = torch.sqrt((cpa * cpa).sum(-1))
        horizon = torch.minimum(st["t_go"], torch.full_like(st["t_go"], g.escape_s)).unsqueeze(-1)
        threat = (d_cpa < g.escape_m) & (t_cpa > 0) & (t_cpa < horizon) & torch.isfinite(d_cpa)
        urgency = torch.where(threat, t_cpa, torch.full_like(t_cpa, float("inf")))
        j = torch.argmin(urgency, -1, keepdim=True)  # the most imminent threat
        my = torch.gather(cpa[..., 1], -1, j).squeeze(-1)
        dc = torch.gather(d_cpa, -1, j).squeeze(-1)
        away = torch.where((my > 0) | (dc <= 50.0), -torch.ones_like(my), torch.ones_like(my))
        return torch.where(threat.any(-1), self.law.turn_rate_action(away, st["r"]), a)

    def separate(self, st, nb, a):
        """Predict, in the aircraft's body frame, each neighbour on its own current yaw rate and the aircraft
        under its plan (this step's action for dt, then a steady rate) and under turns to the yaw rates
        `sep_rates` (units of r_max, both sides); the relative motion is wind-free (both drift alike). If
        under the plan the closest approach over the horizon falls below `sep_m` and nearer than now, fly the
        gentlest turn that keeps `sep_m` (ties to the right: rules of the air), or, if none does, the one
        that opens the gap most."""
        c, g, v, r_max = self.cfg, self.g, self.cfg.v_xy, self.cfg.yaw_rate_max
        if g.sep_m <= 0:
            return a
        rel, relv = nb["rel"], nb["relv"]
        r_j = nb["yaw_rate"]
        ok = torch.isfinite(rel).all(-1) & torch.isfinite(relv).all(-1) & torch.isfinite(r_j)
        rel, relv, r_j = rel.nan_to_num(0.0), relv.nan_to_num(0.0), r_j.nan_to_num(0.0)
        psi_j = torch.atan2(relv[..., 1], v + relv[..., 0])  # air velocities differ by relv
        qx, qy = rel[..., 0], rel[..., 1]  # neighbour position, own body frame at t = 0
        rates = []
        for rho in g.sep_rates:  # options [..., 1 + 2R]: the plan, then target rates -rho, +rho (right first)
            rates += [-float(rho), float(rho)]
        target = torch.tensor(rates, dtype=a.dtype, device=a.device) * r_max  # [2R]
        shape = a.shape + (1 + target.numel(),)
        r, psi = st["r"].unsqueeze(-1).expand(shape), torch.zeros(shape, dtype=a.dtype, device=a.device)
        px, py = torch.zeros_like(psi), torch.zeros_like(psi)
        qx, qy, psi_j, r_j = (t.unsqueeze(-2) for t in (qx, qy, psi_j, r_j))  # [..., 1, k]
        d_now = torch.hypot(qx, qy).squeeze(-2)
        h = float(g.sep_step_s)
        horizon = torch.minimum(st["t_go"], torch.full_like(st["t_go"], g.sep_horizon_s)).unsqueeze(-1)
        dmin = torch.full(shape + (rel.shape[-2],), float("inf"), dtype=a.dtype, device=a.device)
        u_plan = (a * c.u_max).unsqueeze(-1)
        for i in range(int(math.ceil(g.sep_horizon_s / h - 1e-9))):  # prediction instants, not aircraft
            t1 = (i + 1) * h
            plan_u = u_plan if t1 <= c.dt + 1e-9 else torch.zeros_like(u_plan)  # the plan holds a for dt
            turn_u = (target - r[..., 1:]).clamp(-c.u_max * h, c.u_max * h) / h
            r_new = (r + torch.cat([plan_u, turn_u], -1) * h).clamp(-r_max, r_max)
            psi_new = psi + 0.5 * h * (r + r_new)
            npx, npy = px + h * v * torch.cos(0.5 * (psi + psi_new)), py + h * v * torch.sin(0.5 * (psi + psi_new))
            nqx = qx + h * v * torch.cos(psi_j + 0.5 * r_j * h)
            nqy = qy + h * v * torch.sin(psi_j + 0.5 * r_j * h)
            r0x, r0y = qx - px.unsqueeze(-1), qy - py.unsqueeze(-1)  # [..., n_opt, k]
            drx, dry = nqx - npx.unsqueeze(-1) - r0x, nqy - npy.unsqueeze(-1) - r0y
            d = swept_distance(r0x, r0y, drx, dry)
            live = (torch.full_like(horizon, t1 - h) < horizon).unsqueeze(-1)  # [..., 1, 1]
            dmin = torch.where(live, torch.minimum(dmin, d), dmin)
            px, py, psi, r = npx, npy, psi_new, r_new
            qx, qy, psi_j = nqx, nqy, psi_j + r_j * h
        dmin = torch.where(ok.unsqueeze(-2), dmin, torch.full_like(dmin, float("inf"))).amin(-1)  # [..., n_opt]
        now = torch.where(ok, d_now, torch.full_like(d_now, float("inf"))).amin(-1)
        threat = (dmin[..., 0] < g.sep_m) & (dmin[..., 0] < now - 1.0)
        turns = dmin[..., 1:]
        safe = turns >= g.sep_m
        first_safe = torch.argmax(safe.to(torch.int8), -1)  # the gentlest safe turn (options are ordered)
        pick = torch.where(safe.any(-1), first_safe, torch.argmax(turns, -1))
        rate = target[pick] / r_max
        turn = threat & (turns.gather(-1, pick.unsqueeze(-1)).squeeze(-1) > dmin[..., 0] + 1.0)
        a_turn = (self.law.g.kd * (rate - st["r"] / r_max) * r_max / (c.u_max * c.dt)).clamp(-1.0, 1.0)
        return torch.where(turn, a_turn, a)
