"""The onboard geofence: no action whose recovery would come within `fence_m` of the task space's edge.

The action, held for one decision (dt), then the better full-rate turn back, is flown ahead for `fence_s`
(1 s steps, in the sensed wind, no further than t_f: the flight ends there). Where even the better
recovery would come within `fence_m` of an edge, the aircraft turns now, at full rate, to the target's side
if that turn keeps `fence_m`, else to the side that keeps the most margin. Checking the recovery after the
action (not from the current state) is what makes this the last moment: the action is held for dt before
the next decision can turn back.
"""

from __future__ import annotations

import math

import torch

from ..env.decoded import view
from ..env.observation import Layout
from ..keys import FENCE, OWN
from ..sim.dynamics import yaw_at
from .layer import ActionLayer


class Geofence(ActionLayer):
    """Writes ("agents", "geofence_override"): the geofence changed that aircraft's action this step."""

    flag_keys = (FENCE,)

    def __init__(self, layout: Layout, fence_m: float, fence_s: float):
        super().__init__()
        if fence_m <= 0 or fence_s < 1:
            raise ValueError(f"Geofence(fence_m={fence_m}, fence_s={fence_s}): fence_m > 0 m and fence_s >= 1 s")
        self.layout, self.cfg, self.fence_m, self.fence_s = layout, layout.cfg, float(fence_m), float(fence_s)

    def rewrite(self, td, a):
        new, override = self.decide(view(td, self.layout, None)[OWN], a)
        return new, {FENCE: override}

    def decide(self, st: dict, a: torch.Tensor):
        """The action flown [...] and whether the geofence changed it [...] bool (the transform's and the
        exported onboard step's, deploy.step)."""
        new = self.fence(st, a)
        return new, (new - a).abs() > 1e-6

    def fence(self, st: dict, a: torch.Tensor) -> torch.Tensor:
        """The normalised action [...] after the geofence, from the decoded own state (env.decoded: OWN)."""
        c, v, r_max = self.cfg, self.cfg.v_xy, self.cfg.yaw_rate_max
        # options: [the action, then left; the action, then right; left now; right now]
        side = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=a.dtype, device=a.device)
        holds = torch.tensor([True, True, False, False], device=a.device)
        # all 1 s prediction instants at once, on a trailing time axis [..., 4, S]: the heading is exact
        # in closed form (dynamics.yaw_at: the action held for dt, then the full-rate turn), the position
        # sums 1 s chords at the mid-step heading, in the estimated wind
        e = lambda t: t.unsqueeze(-1).unsqueeze(-1)  # noqa: E731  [...] -> [..., 1, 1]
        n_steps = int(math.ceil(self.fence_s))
        ts = torch.arange(1, n_steps + 1, dtype=a.dtype, device=a.device)  # s, end of each step
        n_hold = float(int(math.ceil(c.dt - 1e-9)))  # whole 1 s steps on which the action is held
        t_a = torch.where(holds.unsqueeze(-1), ts.clamp(max=n_hold), torch.zeros_like(ts))  # [4, S]
        phi_a, r_a = yaw_at(e(st["phi"]), e(st["r"]), e(a * c.u_max), t_a, r_max)
        phi_t, _ = yaw_at(phi_a, r_a, (side * c.u_max).unsqueeze(-1), ts - t_a, r_max)  # [..., 4, S]
        phi_0 = e(st["phi"]).expand(*phi_t.shape[:-1], 1)
        mid = 0.5 * (torch.cat([phi_0, phi_t[..., :-1]], -1) + phi_t)
        x = e(st["x"]) + torch.cumsum(v * torch.cos(mid) + e(st["wx"]), -1)
        y = e(st["y"]) + torch.cumsum(v * torch.sin(mid) + e(st["wy"]), -1)
        gap = torch.minimum(torch.minimum(x, c.space_x - x), torch.minimum(y, c.space_y - y))
        flying = (ts - 1.0) < e(st["t_go"])  # only while still flying (the flight ends at t_f)
        margin = torch.where(flying, gap, torch.full_like(gap, float("inf"))).amin(-1)  # [..., 4]
        need = margin[..., :2].amax(-1) < self.fence_m
        # the side of the target if its turn keeps fence_m (the other may lead into a corner, away from
        # the target, where the next override has no room left), else the side that keeps the most margin
        los = torch.atan2(st["yf"] - st["y"], st["xf"] - st["x"]) - st["phi"]
        toward = torch.where(torch.sin(los) >= 0, 0, 1)  # 0 = left, 1 = right
        now = margin[..., 2:]
        best = torch.where(
            now.gather(-1, toward.unsqueeze(-1)).squeeze(-1) >= self.fence_m, toward, torch.argmax(now, -1)
        )
        return torch.where(need, side[best], a)
