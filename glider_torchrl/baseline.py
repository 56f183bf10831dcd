"""A classical, non-learning guidance law for `GliderClusterEnv`: range-excess matching.

Each aircraft reads only its own row of ("agents", "observation") and computes, fully vectorised
over every leading dimension (clusters, aircraft, and the candidate headings below):

1. Remaining air path L = v_xy t_go (t_go = z / v_z) and the wind-corrected aim point
   A = target - w t_go, w = ground velocity - air velocity (the "wind_cue"; without the cue,
   ground_velocity - v_xy (cos phi, sin phi)). In a steady wind A is fixed in the air frame, so the
   task is: fly an air path of length exactly L that ends at A.
2. Range excess E = L - S(p, phi), S the turn-then-straight length to A at the planning radius
   R_p = `radius_factor` * (minimum turn radius) (`dynamics.turn_then_straight_length` geometry).
3. While E > E_b (`buffer_m`), burn the excess by flying straight: for candidate headings
   psi = phi + delta, the plan "turn to psi at R_p, fly straight for l, then turn-then-straight to A"
   must have length L; l* is the first root of L - R_p|delta| - l - S(p(l), psi) - E_b = 0 along
   the straight (it must come before A falls inside the turning circle, else the candidate is
   infeasible). Among feasible plans whose predicted ground track (wind drift added) stays
   `boundary_m` inside the task space, the one with the least turn |delta| is taken; so an aircraft
   on a feasible heading flies straight (delta = 0) and turns in exactly when its excess is used up.
   The deviation off the line of sight thus grows with the excess, on the side of least turn that
   keeps the whole remaining path inside the area.
4. When E <= E_b: the excess-matching spiral psi = LOS + s acos(D / L) (s: the side the nose is on)
   burns the buffer, and within `final_s` of t_f the aircraft flies straight at the aim point.
5. Separation: each observed neighbour whose closest point of approach (relative position and
   velocity features) falls below `avoid_m` within `avoid_horizon_s` pushes the heading command
   away from it (right if it is on the left, and vice versa).
6. Yaw-acceleration loop: a PD law on the heading error, written as a rate demand
   r_d = clamp(kp r_max wrap(psi - phi), +-r_max) (so the demand never exceeds the yaw-rate limit) and
   a = clamp(kd (r_d - r) / r_max, -1, 1), i.e. a = kp kd e - kd r / r_max below saturation.

The law needs only the observation; it never reads the env's state or the true wind.
"""
from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictModule

from .config import EnvConfig
from .env import WIND_SCALE

DEFAULT_GAINS = dict(
    kp=4.6,  # heading error (rad) -> yaw-rate demand in units of r_max: 1 / (5 s * r_max)
    kd=1.0,  # yaw-rate error (units of r_max) -> normalised yaw acceleration; r_max / (u_max dt) = 1.08
    turn_factor=1.05,  # turn-on radius / minimum turn radius (the yaw-acceleration lag widens turns)
    radius_factor=1.02,  # tightest planned arc radius / minimum turn radius
    ff_deg=15.0,  # the arc's own yaw rate is fed forward once the turn-on is within this
    final_s=2.0,  # s: fly straight at the aim point when t_go is below this
    boundary_m=2500.0,  # predicted ground track kept this far inside the task space
    max_turn_deg=180.0,  # largest candidate turn-on
    delta_step_deg=2.5,  # spacing of the candidate turn-ons
    w_boundary=1.0,  # plan cost per km of intrusion into the boundary margin
    w_turn=0.2,  # plan cost (km) per rad of turn-on
    w_reverse=3.0,  # plan cost (km) of reversing a turn in progress ...
    reverse_deg=10.0,  # ... by a turn-on larger than this
    kappa_soft=0.8,  # arcs tighter than this fraction of the minimum-radius curvature ...
    w_tight=5.0,  # ... cost this much (km) per unit of curvature fraction beyond it
    w_noroot=0.5,  # plan cost (km) of a candidate that is not an exact plan
    guard_m=1000.0,  # task-space guard: margin left when turned parallel to an edge
    guard_lag_s=2.5,
    guard_tie_deg=30.0,  # within this of straight at the edge, the guard keeps the current turn direction  # s, reaction allowance of the guard (decision interval + yaw-rate build-up)
    avoid_m=1200.0,  # closest-approach distance below which a neighbour is avoided
    avoid_horizon_s=12.0,  # s, look-ahead for the closest point of approach
    avoid_tie_m=50.0,  # below this predicted miss the side is a tie: turn right
    use_wind=1.0,  # 1: wind-corrected aim point; 0: ignore the wind estimate
)


def _slices(layout):
    out, i = {}, 0
    for name, size in layout:
        out[name] = slice(i, i + size)
        i += size
    return out, i


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def near_turn_then_straight(px, py, h, tx, ty, radius: float):
    """Turn towards the side the target is on at `radius`, then straight to it (m): returns
    (length, valid, side (+1 left / -1 right), arc angle (rad), circle centre x, y). Invalid where the
    target lies inside that turning circle (it cannot be reached without turning away first)."""
    dx, dy = tx - px, ty - py
    bearing = _wrap(torch.atan2(dy, dx) - h)
    side = torch.where(bearing >= 0, torch.ones_like(bearing), -torch.ones_like(bearing))
    cx = px - side * radius * torch.sin(h)
    cy = py + side * radius * torch.cos(h)
    ex, ey = tx - cx, ty - cy
    rho = torch.sqrt(ex * ex + ey * ey)
    valid = rho >= radius
    ratio = (radius / rho.clamp_min(1e-6)).clamp(max=1.0)
    tangent = torch.sqrt((rho * rho - radius * radius).clamp_min(0.0))
    theta_q = torch.atan2(ey, ex) - side * torch.acos(ratio)
    theta_0 = torch.atan2(py - cy, px - cx)
    arc = torch.remainder(side * (theta_q - theta_0), 2 * math.pi)
    arc = torch.where(arc > 2 * math.pi - 1e-3, torch.zeros_like(arc), arc)  # round-off of a target dead ahead
    return radius * arc + tangent, valid, side, arc, cx, cy


class RangeExcessGuidance:
    """Observation [..., N, obs_dim] -> normalised yaw acceleration [..., N, 1] in [-1, 1]."""

    def __init__(self, env_cfg: EnvConfig, layout: list[tuple[str, int]], **gains):
        unknown = sorted(set(gains) - set(DEFAULT_GAINS))
        if unknown:
            raise ValueError(f"unknown gain(s) {unknown}; allowed: {sorted(DEFAULT_GAINS)}")
        self.cfg = env_cfg
        self.gains = {**DEFAULT_GAINS, **gains}
        self.sl, self.obs_dim = _slices(layout)
        for need in ("position_xyz", "heading_cos_sin", "target_xy", "yaw_rate", "ground_velocity",
                     "time_to_go"):
            if need not in self.sl:
                raise ValueError(f"observation layout lacks {need!r}")
        nd = self.sl.get("neighbor_distance")
        self.k = 0 if nd is None else nd.stop - nd.start
        # candidate turns: fine near zero, 5 deg steps beyond
        mx = float(self.gains["max_turn_deg"])
        st = float(self.gains["delta_step_deg"])
        n = int(round(mx / st))
        self.deltas = torch.arange(-n, n + 1, dtype=torch.float32).mul(st * math.pi / 180.0)

    def _f(self, obs, name):
        return obs[..., self.sl[name]]

    def _margin(self, px, py):
        c = self.cfg
        return torch.minimum(torch.minimum(px, c.space_x - px), torch.minimum(py, c.space_y - py))

    # ------------------------------------------------------------------ step 3: turn-on + arc plans
    def _geom(self, d, x, y, phi, L, ax, ay, wx, wy):
        """Plans "turn by d (rad) at the turn-on radius, then the circular arc to A": for d [..., K]
        and the state [...]: dict of [..., K] tensors (m, rad, 1/m)."""
        g, c, v = self.gains, self.cfg, self.cfg.v_xy
        Rt = g["turn_factor"] * c.turn_radius
        e = lambda t: t.unsqueeze(-1)  # noqa: E731
        x, y, phi, L, ax, ay, wx, wy = map(e, (x, y, phi, L, ax, ay, wx, wy))
        psi = phi + d
        ad = d.abs()
        chord = 2 * Rt * torch.sin(0.5 * ad)
        p1x, p1y = x + chord * torch.cos(phi + 0.5 * d), y + chord * torch.sin(phi + 0.5 * d)
        sig1 = Rt * ad
        L1 = L - sig1
        dx, dy = ax - p1x, ay - p1y
        D1 = torch.sqrt(dx * dx + dy * dy).clamp_min(1.0)
        beta = _wrap(torch.atan2(dy, dx) - psi)  # A off the new heading, > 0 on the left
        b = beta.abs().clamp(max=math.pi - 1e-3)
        sinb = torch.sin(b)
        ratio = torch.where(b > 1e-3, b / sinb.clamp_min(1e-9), 1.0 + b * b / 6.0)  # b / sin b
        lam = D1 * ratio  # length of the arc tangent to psi at p1 that ends at A
        kap = 2 * sinb / D1  # its curvature
        side = torch.where(beta >= 0, torch.ones_like(beta), -torch.ones_like(beta))
        # predicted ground track: mid turn-on, end of the turn-on, points along the arc (+ drift)
        pts = [(x + 2 * Rt * torch.sin(0.25 * ad) * torch.cos(phi + 0.25 * d),
                y + 2 * Rt * torch.sin(0.25 * ad) * torch.sin(phi + 0.25 * d), 0.5 * sig1), (p1x, p1y, sig1)]
        span = torch.minimum(L1.clamp_min(0.0), lam)
        for fr in (0.25, 0.5, 0.75, 1.0):
            sg = span * fr
            h = 0.5 * kap * sg
            ch = sg * torch.where(h > 1e-4, torch.sin(h) / h.clamp_min(1e-9), 1.0 - h * h / 6.0)
            pts.append((p1x + ch * torch.cos(psi + side * h), p1y + ch * torch.sin(psi + side * h), sig1 + sg))
        margin = torch.stack([self._margin(px + wx * sg / v, py + wy * sg / v) for px, py, sg in pts], -1).amin(-1)
        # depth of A inside the tightest allowed turning circle (the arc cannot be flown)
        Ra = g["radius_factor"] * c.turn_radius
        cx = p1x - side * Ra * torch.sin(psi)
        cy = p1y + side * Ra * torch.cos(psi)
        depth = (Ra - torch.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)).clamp_min(0.0)
        return dict(L1=L1, gap=L1 - lam, kap=kap, side=side, beta=beta, margin=margin, depth=depth)

    def _plan(self, x, y, phi, r_n, L, ax, ay, wx, wy):
        """Heading change to the chosen plan's arc, and the arc's signed curvature (1/m)."""
        g = self.gains
        d = self.deltas.to(x.device, x.dtype)  # [J], ascending
        grid = self._geom(d, x, y, phi, L, ax, ay, wx, wy)
        gap, beta = grid["gap"], grid["beta"]
        # roots of gap(d) = 0 between neighbouring candidates: the arc after the turn-on has
        # exactly the remaining length (skip jumps where A passes behind the new heading)
        pos = gap >= 0
        change = (pos[..., 1:] != pos[..., :-1]) & ((beta[..., 1:] - beta[..., :-1]).abs() < 0.5 * math.pi) \
            & (grid["L1"][..., 1:] > 0) & (grid["L1"][..., :-1] > 0)
        t = (gap[..., :-1] / (gap[..., :-1] - gap[..., 1:]).where(change, torch.ones_like(gap[..., 1:]))).clamp(0, 1)
        d_root = d[:-1] + t * (d[1:] - d[:-1])
        root = self._geom(d_root, x, y, phi, L, ax, ay, wx, wy)
        rn = r_n.unsqueeze(-1)

        def cost(dd, geo, extra):
            deficit = (g["boundary_m"] - geo["margin"]).clamp_min(0.0) / 1000.0
            reverse = ((torch.sign(dd) * rn < 0) & (rn.abs() > 0.3)
                       & (dd.abs() > math.radians(g["reverse_deg"]))).to(dd.dtype)
            tight = (geo["kap"] * self.cfg.turn_radius - g["kappa_soft"]).clamp_min(0.0)
            return (extra + geo["depth"] / 1000.0 + g["w_boundary"] * deficit + g["w_turn"] * dd.abs()
                    + g["w_reverse"] * reverse + g["w_tight"] * tight)

        c_root = torch.where(change, cost(d_root, root, 0.0), torch.full_like(t, float("inf")))
        c_grid = cost(d.expand_as(gap), grid, g["w_noroot"] + gap.abs() / 1000.0)
        allc = torch.cat([c_root, c_grid], -1)
        best = torch.argmin(allc, -1, keepdim=True)
        dd = torch.cat([d_root, d.expand_as(gap)], -1)
        kk = torch.cat([root["kap"] * root["side"], grid["kap"] * grid["side"]], -1)
        return torch.gather(dd, -1, best).squeeze(-1), torch.gather(kk, -1, best).squeeze(-1)

    # ------------------------------------------------------------------ the law
    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        c, g = self.cfg, self.gains
        obs = observation
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {obs.shape[-1]} features; the layout has {self.obs_dim}")
        v, r_max = c.v_xy, c.yaw_rate_max
        pos = self._f(obs, "position_xyz")
        x = (pos[..., 0] + 1) * 0.5 * c.space_x
        y = (pos[..., 1] + 1) * 0.5 * c.space_y
        hd = self._f(obs, "heading_cos_sin")
        phi = torch.atan2(hd[..., 1], hd[..., 0])
        tgt = self._f(obs, "target_xy")
        xf = (tgt[..., 0] + 1) * 0.5 * c.space_x
        yf = (tgt[..., 1] + 1) * 0.5 * c.space_y
        r_n = self._f(obs, "yaw_rate")[..., 0]  # r / r_max
        t_go = (self._f(obs, "time_to_go")[..., 0] * c.t_f).clamp_min(0.0)
        if "wind_cue" in self.sl:
            w = self._f(obs, "wind_cue") * WIND_SCALE
            wx, wy = w[..., 0], w[..., 1]
        else:
            gv = self._f(obs, "ground_velocity") * v
            wx, wy = gv[..., 0] - v * hd[..., 0], gv[..., 1] - v * hd[..., 1]
        wx, wy = wx * g["use_wind"], wy * g["use_wind"]

        # 1-2: remaining path, aim point, excess over the turn-then-straight path
        L = v * t_go
        ax, ay = xf - wx * t_go, yf - wy * t_go
        dx, dy = ax - x, ay - y
        D = torch.sqrt(dx * dx + dy * dy)
        eps = _wrap(torch.atan2(dy, dx) - phi)  # line-of-sight angle off the nose
        # 3: turn on to the arc of length L that ends at A
        delta, kap = self._plan(x, y, phi, r_n, L, ax, ay, wx, wy)
        ff = (1.0 - delta.abs() / math.radians(g["ff_deg"])).clamp(0.0, 1.0) * kap * v / r_max  # arc's own rate
        kap_max = 1.0 / (g["radius_factor"] * c.turn_radius)
        # 4: end game: straight at the aim point
        final = t_go <= g["final_s"]
        psi_err = torch.where(final | (L <= D), eps, delta)  # and pure pursuit when the path falls short
        ff = torch.where(final, torch.zeros_like(ff), ff.clamp(-kap_max * v / r_max, kap_max * v / r_max))

        # 5: yaw-rate demand of the guidance (units of r_max): PD on the heading error + the arc's rate
        r_d = (g["kp"] * psi_err + ff).clamp(-1.0, 1.0)

        # 6: task-space guard: turn away at full rate when the ground track would otherwise cross an
        # edge before it can be turned parallel to it (and before t_f)
        gv = self._f(obs, "ground_velocity") * v
        gx, gy = gv[..., 0], gv[..., 1]
        gs = torch.sqrt(gx * gx + gy * gy).clamp_min(1.0)
        psi_g = torch.atan2(gy, gx)
        Rg = c.turn_radius * (gs / v) ** 2  # ground turn radius ~ v_g^2 / (v r)
        best_slack = torch.full_like(x, float("inf"))
        guard_dir = torch.zeros_like(x)
        for dist, nx, ny in ((x, -1.0, 0.0), (c.space_x - x, 1.0, 0.0), (y, 0.0, -1.0), (c.space_y - y, 0.0, 1.0)):
            vn = gx * nx + gy * ny  # m/s towards this edge
            rel = _wrap(psi_g - math.atan2(ny, nx))  # ground track off the outward normal
            theta = (0.5 * math.pi - rel.abs()).clamp_min(0.0)  # angle to the edge line
            slack = dist - Rg * (1 - torch.cos(theta)) - vn.clamp_min(0.0) * g["guard_lag_s"]
            need = (vn > 0) & (dist < vn * t_go + g["guard_m"]) & (slack < g["guard_m"])
            slack = torch.where(need, slack, torch.full_like(slack, float("inf")))
            take = slack < best_slack
            # turn the shorter way to parallel; near a tie keep the turn in progress (or the demand)
            prefer = torch.where(r_n.abs() > 0.2, torch.sign(r_n), torch.sign(r_d + 1e-6))
            way = torch.where(rel.abs() > math.radians(g["guard_tie_deg"]), torch.sign(rel + 1e-9), prefer)
            guard_dir = torch.where(take, way, guard_dir)
            best_slack = torch.minimum(best_slack, slack)
        guarded = torch.isfinite(best_slack)
        if getattr(self, "debug", None) is not None:
            self.debug.update(guarded=guarded, delta=delta, kap=kap)
        r_d = torch.where(guarded, guard_dir, r_d)

        # 7: separation: a neighbour whose closest point of approach (straight-line extrapolation of
        # the relative position and velocity features) is nearer than `avoid_m` within
        # `avoid_horizon_s` makes the aircraft turn at full rate away from the side that point is on
        # (to the right when it is dead ahead); each aircraft's turn widens the miss, so both add up
        if self.k > 0 and g["avoid_m"] > 0:
            rel = self._f(obs, "neighbor_rel_pos").unflatten(-1, (self.k, 2)) * c.neighbor_scale  # body frame, m
            relv = self._f(obs, "neighbor_rel_vel").unflatten(-1, (self.k, 2)) * v  # body frame, m/s
            vv = (relv * relv).sum(-1).clamp_min(1e-6)
            t_cpa = (-(rel * relv).sum(-1) / vv).clamp_min(0.0)
            cpa = rel + relv * t_cpa.unsqueeze(-1)
            d_cpa = torch.sqrt((cpa * cpa).sum(-1))
            horizon = torch.minimum(t_go, torch.full_like(t_go, g["avoid_horizon_s"])).unsqueeze(-1)
            threat = (d_cpa < g["avoid_m"]) & (t_cpa > 0) & (t_cpa < horizon) & torch.isfinite(d_cpa)
            urgency = torch.where(threat, t_cpa, torch.full_like(t_cpa, float("inf")))
            j = torch.argmin(urgency, -1, keepdim=True)  # the most imminent threat
            my = torch.gather(cpa[..., 1], -1, j).squeeze(-1)
            dc = torch.gather(d_cpa, -1, j).squeeze(-1)
            away = torch.where((my > 0) | (dc <= g["avoid_tie_m"]), -1.0, 1.0).to(x.dtype)
            r_d = torch.where(threat.any(-1), away, r_d)
            if getattr(self, "debug", None) is not None:
                self.debug.update(avoid=threat.any(-1))

        # 8: yaw-acceleration loop on the rate demand (the demand never exceeds the yaw-rate bound)
        a = g["kd"] * (r_d - r_n)
        return a.clamp(-1.0, 1.0).unsqueeze(-1)


class _LawModule(torch.nn.Module):
    def __init__(self, law: RangeExcessGuidance):
        super().__init__()
        self.law = law

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.law(observation)


def make_baseline_policy(env, **gains) -> TensorDictModule:
    """A TensorDictModule reading ("agents", "observation") and writing ("agents", "action"),
    so that `env.rollout(env.max_steps, make_baseline_policy(env))` works."""
    law = RangeExcessGuidance(env.cfg, env.layout, **gains)
    return TensorDictModule(_LawModule(law), in_keys=[("agents", "observation")],
                            out_keys=[("agents", "action")])
