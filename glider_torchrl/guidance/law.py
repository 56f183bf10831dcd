"""The range-excess law: fly an air path of exactly the remaining length that ends at the aim point.

1. Remaining air path L = v_xy t_go (t_go = z / v_z) and the wind-corrected aim point A = target - w t_go,
   w the wind cue (ground velocity - air velocity, averaged since launch: env.wind_estimate). In a steady wind
   A is fixed in the air frame, so the task is an air path of length exactly L that ends at A. Its range
   excess is E = L - D.
2. Excess matching: the circular arc of length L from the aircraft to A leaves the line of sight (LOS) at
   theta with theta / sin(theta) = L / D (sim.dynamics.arc_half_angle). Commanded heading psi = LOS + s theta,
   s the side the nose is on, with the arc's own turn rate 2 v sin(theta) / D fed forward. When L <= D, or
   within `final_s` of t_f, the aircraft flies straight at A.
3. Yaw-acceleration loop: a yaw-rate demand r_d = clamp(kp e + r_ff / r_max, -1, 1) on the heading error
   e = wrap(psi - phi), tracked by a = clamp(kd (r_d - r / r_max), -1, 1).

Everything is elementwise over any leading shape; the law reads only what the aircraft senses.
"""

from __future__ import annotations

import torch

from ..sim.config import ScenarioConfig
from ..sim.dynamics import arc_half_angle, yaw_at
from .gains import LawGains


def wrap(a: torch.Tensor) -> torch.Tensor:
    """rad, wrapped to (-pi, pi]."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def swept_closest(r0x, r0y, drx, dry):
    """The closest relative position (m) over a prediction step of a relative position moving on a
    straight line from (r0x, r0y) by (drx, dry)."""
    sc = (-(r0x * drx + r0y * dry) / (drx * drx + dry * dry).clamp_min(1e-6)).clamp(0.0, 1.0)
    return r0x + sc * drx, r0y + sc * dry


def swept_distance(r0x, r0y, drx, dry):
    """m, closest approach over a prediction step (see swept_closest)."""
    return torch.hypot(*swept_closest(r0x, r0y, drx, dry))


def closest_approach_time(rx, ry, rvx, rvy) -> torch.Tensor:
    """s, >= 0: when a relative position (rx, ry) (m) moving on a straight line at (rvx, rvy) (m/s)
    comes closest to the origin (0 for a pair already drawing apart)."""
    return (-(rx * rvx + ry * rvy) / (rvx * rvx + rvy * rvy).clamp_min(1e-6)).clamp(min=0.0)


class Law:
    """The law of 2.-3. and the kinematics it predicts with (the env's Eq. 1 in a steady wind)."""

    def __init__(self, cfg: ScenarioConfig, gains: LawGains = LawGains()):
        self.cfg, self.g = cfg, gains.validate()

    def command(self, x, y, phi, r, t_go, xf, yf, wx, wy, head, turning):
        """Normalised action at one state (m, rad, rad/s, s; wind m/s); where `turning`, the loop flies the
        turn-on heading `head` (rad) instead of the arc. Also returns the heading error (rad) and the arc's
        feed-forward turn rate (units of r_max)."""
        g, v, r_max = self.g, self.cfg.v_xy, self.cfg.yaw_rate_max
        L = v * t_go
        dx, dy = xf - wx * t_go - x, yf - wy * t_go - y  # to the aim point
        D = torch.sqrt(dx * dx + dy * dy).clamp_min(1.0)
        eps = wrap(torch.atan2(dy, dx) - phi)  # LOS off the nose
        theta = arc_half_angle(L / D)
        s = torch.where(eps >= 0, -torch.ones_like(eps), torch.ones_like(eps))  # side of the LOS the nose is on
        err = wrap(eps + s * theta)
        ff = -s * 2 * v * torch.sin(theta) / D / r_max  # the arc's turn rate, units of r_max
        straight = (t_go <= g.final_s) | (L <= D)
        err = torch.where(straight, eps, err)
        ff = torch.where(straight, torch.zeros_like(ff), ff)
        err = torch.where(turning, wrap(head - phi), err)
        ff = torch.where(turning, torch.zeros_like(ff), ff)
        r_d = (g.kp * err + ff).clamp(-1.0, 1.0)
        return (g.kd * (r_d - r / r_max)).clamp(-1.0, 1.0), err, ff

    def advance(self, x, y, phi, r, a, wx, wy, live):
        """One decision (dt) of the env's kinematics under the normalised action a, in a steady wind (exact
        yaw, Simpson's rule for the position); frozen where not `live` (landed)."""
        c, v, r_max = self.cfg, self.cfg.v_xy, self.cfg.yaw_rate_max
        u = a * c.u_max
        ph_m, _ = yaw_at(phi, r, u, 0.5 * c.dt, r_max)
        ph_e, r_e = yaw_at(phi, r, u, c.dt, r_max)
        cx = (torch.cos(phi) + 4 * torch.cos(ph_m) + torch.cos(ph_e)) / 6.0
        sy = (torch.sin(phi) + 4 * torch.sin(ph_m) + torch.sin(ph_e)) / 6.0
        x = torch.where(live, x + c.dt * (v * cx + wx), x)
        y = torch.where(live, y + c.dt * (v * sy + wy), y)
        return x, y, torch.where(live, ph_e, phi), torch.where(live, r_e, r)

    def turn_rate_action(self, rate, r):
        """Normalised action that tracks the yaw-rate demand `rate` (units of r_max) from the yaw rate r (rad/s)."""
        return (self.g.kd * (rate - r / self.cfg.yaw_rate_max)).clamp(-1.0, 1.0)
