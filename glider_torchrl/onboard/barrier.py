"""The onboard barrier filter: separation from every aircraft the datalink shows within range.

The backup of a pair is both aircraft turning at full rate in one sense (u = u_max until the yaw rate reaches
omega = r_max, then held). Two aircraft at equal speed and rate then keep their heading difference dtheta, each
circles a fixed centre c at R = V / omega, and their offset is

    d(t) = (c_j - c_i) + 2 R sin(dtheta / 2) e(m0 + omega t)        (e(m) = (cos m, sin m))

The barrier is their closest approach over the backup, over the next `horizon_s` (to t_go at most), less D:

    h_ij = min over t in [t0, t0 + horizon] of |d(t)| - D,   D = collision_radius + margin_m

The ramp to full rate is sampled at 1 s and swept as straight segments. After it, |d|^2 = |dc|^2 + rho^2 +
2 |rho| |dc| cos(gamma), closed-form: the minimum is at gamma = pi where the window sweeps it, else at an end.
Each pair takes the better of both-left and both-right now; both aircraft compute the same geometry.

An action a is kept where, for every pair in range, either
- h_ij after a (held for dt, then the backup), with j on its backup, is at least (1 - alpha dt / 2) h_ij now:
  each aircraft of a pair takes half the fall the barrier condition allows; or
- a departs from the own backup path by at most half of h_ij over the window one decision longer: h is
  1-Lipschitz in each aircraft's position, so two such halves cannot close the pair.
Otherwise it flies the action of the grid nearest a that meets this for every pair; where none does, the
one whose worst pair comes closest (the backup's first decision, a = +-1, is on the grid). Relative motion is
wind-free (both aircraft drift alike); `margin_m` covers a decision's wind difference and the two aircraft of
a pair moving in the same decision.

Each aircraft filters its own action from its own state and its datalink tracks: decentralised.
Key: ("agents", "separation_override") [B, N, 1], the filter changed this aircraft's action at this decision.
"""

from __future__ import annotations

import math

import torch

from ..env.decoded import view
from ..env.observation import Layout
from ..guidance.law import swept_distance
from ..keys import LINK, OWN, SEPARATED
from ..sim.dynamics import yaw_at
from .layer import ActionLayer

# Gauss-Legendre nodes and weights on [0, 1]: 3 points integrate a 1 s chord of the heading to well under 1 m
_GL_X = (0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6))
_GL_W = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)


def backup_track(x, y, phi, r, u_hold, t_hold: float, n: int, h: float, v: float, u_max: float, r_max: float):
    """An aircraft's path, wind-free, holding u_hold (rad/s^2) for t_hold s (a multiple of h), then on the backup:
    positions px, py [..., n + 1] (m) at t = 0, h, ..., n h (s), and the centre cx, cy (m) and phase theta (rad) of
    the backup's circle, on which it flies from n h on (where its rate has reached omega = r_max):
    c + R (sin(theta + omega t), -cos(theta + omega t)). Heading closed-form (sim.dynamics.yaw_at), each chord
    by quadrature."""
    xs, ys = [x], [y]
    for k in range(n):  # over the prediction's time steps, never over aircraft
        u = u_hold if (k + 1) * h <= t_hold + 1e-9 else torch.full_like(r, u_max)
        dx = dy = 0.0
        for xn, wn in zip(_GL_X, _GL_W):
            ph, _ = yaw_at(phi, r, u, h * xn, r_max)
            dx, dy = dx + wn * torch.cos(ph), dy + wn * torch.sin(ph)
        x, y = x + h * v * dx, y + h * v * dy
        phi, r = yaw_at(phi, r, u, h, r_max)
        xs.append(x)
        ys.append(y)
    radius = v / r_max
    return (
        torch.stack(xs, -1),
        torch.stack(ys, -1),
        (x - radius * torch.sin(phi), y + radius * torch.cos(phi), phi - r_max * n * h),
    )


def circle_approach(ci, cj, t0, t1, radius: float, omega: float, farthest: bool = False):
    """m, the closest approach (farthest: the largest distance) of two aircraft on their backup circles (ci, cj:
    (cx, cy, theta)) over the window [t0, t1] (s, t1 >= t0), in closed form (module docstring). Broadcasts."""
    dcx, dcy = cj[0] - ci[0], cj[1] - ci[1]
    rho = 2.0 * radius * torch.sin(0.5 * (cj[2] - ci[2]))
    dc = torch.hypot(dcx, dcy)
    g0 = 0.5 * (ci[2] + cj[2]) + omega * t0 - torch.atan2(dcy, dcx) + torch.where(rho < 0, math.pi, 0.0)
    sweep = omega * (t1 - t0)
    if farthest:  # the largest cos(gamma) over the sweep: 1 where it crosses gamma = 0
        cos_ext = torch.where(
            torch.remainder(-g0, 2 * math.pi) <= sweep, 1.0, torch.maximum(torch.cos(g0), torch.cos(g0 + sweep))
        )
    else:
        cos_ext = torch.where(
            torch.remainder(math.pi - g0, 2 * math.pi) <= sweep,
            -1.0,
            torch.minimum(torch.cos(g0), torch.cos(g0 + sweep)),
        )
    rho = rho.abs()
    return torch.sqrt((dc * dc + rho * rho + 2.0 * rho * dc * cos_ext).clamp_min(0.0))


def path_approach(pi, pj, t0: float, h: float, t_go):
    """m, the closest approach of two sampled paths (px, py [..., n + 1] at 0, h, ..., n h s) from t0 on, while
    flying (t < t_go), each segment swept as a straight line (the curvature of a 1 s chord is under 10 m)."""
    rx, ry = pj[0] - pi[0], pj[1] - pi[1]
    n = rx.shape[-1] - 1
    k0 = int(round(t0 / h))
    d = swept_distance(
        rx[..., k0:n], ry[..., k0:n], rx[..., k0 + 1 :] - rx[..., k0:n], ry[..., k0 + 1 :] - ry[..., k0:n]
    )
    starts = torch.arange(k0, n, dtype=rx.dtype, device=rx.device) * h
    live = starts < t_go.unsqueeze(-1)
    return torch.where(live, d, torch.full_like(d, float("inf"))).amin(-1)


class Barrier(ActionLayer):
    """The barrier filter (module docstring) as the flight stack's separation layer."""

    flag_keys = (SEPARATED,)

    def __init__(
        self,
        layout: Layout,
        datalink: Layout,
        margin_m: float,
        alpha: float,
        range_m: float,
        horizon_s: float,
        candidates: int = 9,
        pairs: int = 16,
    ):
        super().__init__()
        if datalink is None:
            raise ValueError(
                "the barrier filter reads the datalink: build the env with GliderClusterEnv(datalink=True)"
            )
        if margin_m < 0 or alpha <= 0 or range_m <= 0 or candidates < 2:
            raise ValueError(
                f"Barrier(margin_m={margin_m}, alpha={alpha}, range_m={range_m}, candidates="
                f"{candidates}): margin_m >= 0 m, alpha > 0 1/s, range_m > 0 m, candidates >= 2"
            )
        self.layout, self.datalink, self.cfg = layout, datalink, layout.cfg
        self.D = float(layout.cfg.collision_radius) + float(margin_m)
        self.kappa = min(0.5, 0.5 * float(alpha) * float(layout.cfg.dt))  # each aircraft's half of alpha dt
        self.range_m, self.horizon_s = float(range_m), float(horizon_s)
        self.grid = torch.linspace(-1.0, 1.0, int(candidates))  # includes a = 1: the backup's first decision
        self.pairs = int(pairs)
        self.unchecked = None
        c = layout.cfg
        self.n_hold = int(math.ceil(c.dt - 1e-9))  # 1 s steps or shorter, the decision's end on the grid
        self.h = float(c.dt) / self.n_hold
        ramp = 2.0 * c.yaw_rate_max / c.u_max  # s, the longest ramp to omega: from -omega
        self.n = self.n_hold + int(math.ceil(ramp / self.h - 1e-9))  # both on their circles from n h on

    def _approach(self, pi, ci, pj, cj, t0: float, t_go):
        """m, closest approach over [t0, t_go]: the sampled paths, then the circles from n h on."""
        tn = self.n * self.h
        near = path_approach(pi, pj, t0, self.h, t_go)
        t1 = t_go.clamp_min(tn)
        far = circle_approach(
            ci, cj, torch.full_like(t1, tn), t1, self.cfg.v_xy / self.cfg.yaw_rate_max, self.cfg.yaw_rate_max
        )
        return torch.minimum(near, torch.where(t_go > tn, far, torch.full_like(far, float("inf"))))

    def barriers(self, st: dict, nb: dict, a: torch.Tensor):
        """h now [..., k] of every pair in range (m; inf out of range), h after each option [..., O, P] of the P pairs
        checked, the floor each of those must keep [..., 1, P] (self.floor), and the options [..., O] (the action,
        then the grid). Each pair's backup is the better now of the two joint ones, both aircraft turning left or
        both right (the mirror image), which both aircraft of the pair compute alike.

        Only the `pairs` pairs nearest to failing are checked option by option: a pair's h after any option is
        at least its h over the longer window less the option's largest departure from the own backup path (the
        distance is 1-Lipschitz in the own position), and the pairs are ranked by that bound's slack. The pairs
        left out have a larger bound; `unchecked` says whether one of them could fail."""
        flip = lambda t: torch.stack([t[..., 0], -t[..., 1]], -1)  # noqa: E731  mirror about the body x axis
        left = self._sense(st, nb, a)
        right = self._sense(
            dict(st, r=-st["r"]), dict(nb, rel=flip(nb["rel"]), relv=flip(nb["relv"]), yaw_rate=-nb["yaw_rate"]), -a
        )
        lefts = left["h_now"] >= right["h_now"]  # [..., k]
        pick = lambda k: torch.where(lefts, left[k], right[k])  # noqa: E731
        h_now, need = pick("h_now"), self.floor(pick("h_now"))
        dev = torch.where(lefts, left["dev"].amax(-1, keepdim=True), right["dev"].amax(-1, keepdim=True))
        bound = pick("h_ext") - dev - need  # [..., k], inf out of range
        p = min(self.pairs, bound.shape[-1])
        order = torch.topk(bound, p, dim=-1, largest=False).indices  # [..., P]
        self.unchecked = (torch.gather(bound, -1, order[..., -1:]).squeeze(-1) < 0) if p < bound.shape[-1] else None
        h_opt, devs = [], []
        for side, mirrored in ((left, False), (right, True)):
            take = lambda t: torch.gather(t, -1, order)  # noqa: E731  [..., k] -> [..., P]
            takes = lambda t: torch.gather(t, -2, order.unsqueeze(-1).expand(*order.shape, t.shape[-1]))  # noqa: E731
            pj = [takes(t).unsqueeze(-3) for t in side["pj"]]  # [..., 1, P, n + 1]
            cj = [take(t).unsqueeze(-2) for t in side["cj"]]  # [..., 1, P]
            h = (
                self._approach(
                    [t.unsqueeze(-2) for t in side["po"]],
                    [t.unsqueeze(-1) for t in side["co"]],
                    pj,
                    cj,
                    float(self.cfg.dt),
                    side["t_end"],
                )
                - self.D
            )  # [..., O, P]
            d = side["dev"].unsqueeze(-1)  # [..., O, 1]
            if mirrored:  # the grid's options run the other way (the grid is symmetric about 0); the action stays first
                h = torch.cat([h[..., :1, :], h[..., 1:, :].flip(-2)], -2)
                d = torch.cat([d[..., :1, :], d[..., 1:, :].flip(-2)], -2)
            h_opt.append(h)
            devs.append(d)
        ok = torch.gather(torch.isfinite(h_now), -1, order).unsqueeze(-2)
        chosen = torch.gather(lefts, -1, order).unsqueeze(-2)
        inf = torch.full_like(h_opt[0], float("inf"))
        cbf = torch.where(
            ok, torch.where(chosen, h_opt[0], h_opt[1]) - torch.gather(need, -1, order).unsqueeze(-2), inf
        )
        # or: the option departs from the own backup path by at most half the pair's h over the longer window
        spare = 0.5 * torch.gather(pick("h_ext"), -1, order).unsqueeze(-2) - torch.where(chosen, devs[0], devs[1])
        return h_now, torch.maximum(cbf, torch.where(ok, spare, inf)), left["opts"]

    def _sense(self, st: dict, nb: dict, a: torch.Tensor) -> dict:
        """One joint backup (both turning left): the neighbours' tracks and circles, the own backup's, each
        option's, h now and over the window one decision longer [..., k] (inf out of range), and each option's
        largest departure from the own backup path [..., O] (m)."""
        c, v, r_max, u_max = self.cfg, self.cfg.v_xy, self.cfg.yaw_rate_max, self.cfg.u_max
        rel, relv, r_j = nb["rel"], nb["relv"], nb["yaw_rate"]
        ok = torch.isfinite(rel).all(-1) & torch.isfinite(relv).all(-1) & torch.isfinite(r_j)
        rel, relv, r_j = rel.nan_to_num(0.0), relv.nan_to_num(0.0), r_j.nan_to_num(0.0)
        ok = ok & (torch.hypot(rel[..., 0], rel[..., 1]) <= self.range_m)
        psi_j = torch.atan2(relv[..., 1], v + relv[..., 0])  # body frame: the air velocities differ by relv
        track = lambda x, y, phi, r, u, t_hold: backup_track(x, y, phi, r, u, t_hold, self.n, self.h, v, u_max, r_max)  # noqa: E731
        *pj, cj = track(rel[..., 0], rel[..., 1], psi_j, r_j, None, 0.0)  # [..., k]: on the backup from now
        zero = torch.zeros_like(st["r"])
        *pi, ci = track(zero, zero, zero, st["r"], None, 0.0)  # [...]
        opts = torch.cat([a.unsqueeze(-1), self.grid.to(a).expand(*a.shape, -1)], -1)  # [..., O]
        z = torch.zeros_like(opts)
        *po, co = track(z, z, z, st["r"].unsqueeze(-1).expand_as(opts), opts * u_max, float(c.dt))  # [..., O]
        mine = ([t.unsqueeze(-2) for t in pi], [t.unsqueeze(-1) for t in ci])  # against [..., k]
        t_now = st["t_go"].clamp(max=self.horizon_s).unsqueeze(-1)
        t_end = st["t_go"].clamp(max=self.horizon_s + float(c.dt)).unsqueeze(-1)
        inf = torch.full_like(pj[0][..., 0], float("inf"))
        h_now = torch.where(ok, self._approach(*mine, pj, cj, 0.0, t_now) - self.D, inf)
        h_ext = torch.where(ok, self._approach(*mine, pj, cj, 0.0, t_end) - self.D, inf)
        # departure over the longer window: on the sampled paths from dt on, then between the two circles
        k0 = self.n_hold
        on_path = torch.hypot(
            po[0][..., k0:] - pi[0].unsqueeze(-2)[..., k0:], po[1][..., k0:] - pi[1].unsqueeze(-2)[..., k0:]
        ).amax(-1)
        tn = self.n * self.h
        t1 = t_end.clamp_min(tn)
        on_circle = circle_approach(
            [t.unsqueeze(-1) for t in ci], co, torch.full_like(t1, tn), t1, v / r_max, r_max, farthest=True
        )
        on_circle = torch.where(t_end > tn, on_circle, torch.zeros_like(on_circle))
        return dict(
            pj=pj,
            cj=cj,
            po=po,
            co=co,
            opts=opts,
            h_now=h_now,
            h_ext=h_ext,
            t_end=t_end.unsqueeze(-1),
            dev=torch.maximum(on_path, on_circle),
        )

    def floor(self, h_now: torch.Tensor) -> torch.Tensor:
        """m, the least h each aircraft of a pair may leave after its decision: half of the pair's allowed fall,
        alpha dt h, is its own."""
        return (1.0 - self.kappa) * h_now

    def slack(self, st: dict, nb: dict, a: torch.Tensor):
        """m [..., 1 + candidates]: by how much each option (the action, then the grid) meets the condition for its
        worst pair in range (>= 0: met for every pair); and the options."""
        _, met, opts = self.barriers(st, nb, a)
        return met.amin(-1), opts

    def decide(self, st: dict, nb: dict, a: torch.Tensor):
        """The action flown [...] and whether the filter changed it [...] bool. The one decision of the
        transform and of the exported onboard step (deploy.step)."""
        slack, opts = self.slack(st, nb, a)
        meets = slack >= 0  # [..., O]
        dist = (opts[..., 1:] - a.unsqueeze(-1)).abs()
        nearest = torch.where(meets[..., 1:], dist, torch.full_like(dist, float("inf"))).argmin(-1)
        best = slack[..., 1:].argmax(-1)
        pick = torch.where(meets[..., 1:].any(-1), nearest, best)
        out = torch.where(meets[..., 0], a, self.grid.to(a)[pick])
        return out, out != a

    def rewrite(self, td, a):
        v = view(td, self.layout, self.datalink)
        out, changed = self.decide(v[OWN], v[LINK], a)
        return out, {SEPARATED: changed}
