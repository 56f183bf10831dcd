"""3-DOF glider kinematics, Eq. 1 of the paper, integrated over one decision step.

    x' = v_xy cos(phi) + w_x,   y' = v_xy sin(phi) + w_y,   z' = -v_z,   phi'' = u

Units: m, s, rad. The yaw acceleration u is held constant over a step (zero-order hold) and
the yaw rate is clamped to |r| <= r_max (lateral load-factor limit). Heading and yaw rate are
integrated exactly (piecewise: a parabola until the rate saturates, then a line); the horizontal
position by classical RK4 on substeps, which is exact for constant heading and constant wind and
4th-order accurate otherwise. Every function works on tensors of any batch shape [..., N].
"""

from __future__ import annotations

import math
from typing import Callable

import torch

WindFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def yaw_at(phi0: torch.Tensor, r0: torch.Tensor, u: torch.Tensor, tau, r_max: float):
    """Heading (rad) and yaw rate (rad/s) after `tau` seconds (a number, or a tensor that broadcasts
    against phi0) of constant yaw acceleration u (rad/s^2), from phi0, r0 with |r0| <= r_max, the rate
    clamped to [-r_max, r_max].

    Unclamped: r = r0 + u tau, phi = phi0 + r0 tau + u tau^2 / 2. If the rate saturates after t1, the
    heading lacks u (tau - t1)^2 / 2 = (r_free - r_max)^2 / (2 u) of that parabola, exactly."""
    r_free = r0 + u * tau
    r1 = r_free.clamp(-r_max, r_max)
    excess = r_free - r1  # rad/s, zero unless saturated (and always zero where u == 0)
    u_safe = torch.where(u == 0, 1.0, u)
    phi = phi0 + tau * (r0 + 0.5 * u * tau) - 0.5 * excess * excess / u_safe
    return phi, r1


def step(
    x,
    y,
    phi,
    r,
    u,
    t0: float | torch.Tensor,
    dt: float,
    substeps: int,
    v_xy: float,
    r_max: float,
    wind: WindFn,
    wind_start: tuple[torch.Tensor, torch.Tensor] | None = None,
):
    """Advance the horizontal state by one decision step of length dt (s).

    x, y: m; phi: rad; r: rad/s; u: rad/s^2, all [..., N]. t0: s at the start of the step
    (a scalar or a tensor broadcastable to x). wind(x, y, t) -> (w_x, w_y) in m/s; wind_start, if
    given, is wind(x, y, t0) already evaluated (the first RK4 stage). Returns x, y, phi, r at t0 + dt.
    """
    h = dt / substeps
    # the heading at the three RK4 nodes (start, middle, end of a substep) in one broadcast call
    taus = torch.tensor([0.0, 0.5 * h, h], dtype=x.dtype, device=x.device).view(3, *([1] * x.dim()))
    for k in range(substeps):  # loop over time substeps, never over aircraft
        ts = t0 + k * h
        phis, rates = yaw_at(phi, r, u, taus, r_max)
        vc, vs = v_xy * torch.cos(phis), v_xy * torch.sin(phis)  # [3, ..., N] m/s, air velocity
        wx, wy = wind_start if (k == 0 and wind_start is not None) else wind(x, y, ts)
        k1x, k1y = vc[0] + wx, vs[0] + wy
        wx, wy = wind(x + 0.5 * h * k1x, y + 0.5 * h * k1y, ts + 0.5 * h)
        k2x, k2y = vc[1] + wx, vs[1] + wy
        wx, wy = wind(x + 0.5 * h * k2x, y + 0.5 * h * k2y, ts + 0.5 * h)
        k3x, k3y = vc[1] + wx, vs[1] + wy
        wx, wy = wind(x + h * k3x, y + h * k3y, ts + h)
        k4x, k4y = vc[2] + wx, vs[2] + wy
        x = x + (h / 6.0) * (k1x + 2 * (k2x + k3x) + k4x)
        y = y + (h / 6.0) * (k1y + 2 * (k2y + k3y) + k4y)
        phi, r = phis[2], rates[2]
    return x, y, phi, r


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """rad, wrapped to (-pi, pi]."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def turn_then_straight_length(px, py, phi, tx, ty, radius: float) -> torch.Tensor:
    """m, length of the shortest path that turns at the minimum radius and then flies straight to
    the target (the Dubins CS path with a free final heading). inf where the target lies inside
    both turning circles."""
    best = None
    for s in (1.0, -1.0):  # left (counter-clockwise) then right turn
        cx = px - s * radius * torch.sin(phi)
        cy = py + s * radius * torch.cos(phi)
        dx, dy = tx - cx, ty - cy
        rho = torch.sqrt(dx * dx + dy * dy)
        ok = rho >= radius
        ratio = (radius / rho.clamp_min(1e-9)).clamp(max=1.0)
        tangent = torch.sqrt((rho * rho - radius * radius).clamp_min(0.0))
        theta_t = torch.atan2(dy, dx)
        theta_0 = torch.atan2(py - cy, px - cx)
        theta_q = theta_t - s * torch.acos(ratio)
        arc = torch.remainder(s * (theta_q - theta_0), 2 * torch.pi)
        length = torch.where(ok, radius * arc + tangent, torch.full_like(rho, float("inf")))
        best = length if best is None else torch.minimum(best, length)
    return best


def arc_half_angle(q: torch.Tensor, iters: int = 6) -> torch.Tensor:
    """rad: theta in [0, pi) with theta / sin(theta) = q (0 where q <= 1). A circular arc of length L
    between two points D apart leaves their chord at theta with theta / sin(theta) = L / D: the
    heading offset that burns a range excess L - D exactly. Newton on theta - q sin(theta), started
    above the root (the function is convex there, so the iterates decrease monotonically)."""
    q = q.clamp_min(1.0)
    e = 6.0 * (q - 1.0)
    if q.requires_grad:  # sqrt only where e > 0 (0 elsewhere, as sqrt(0)): a finite gradient at q <= 1, same values
        th = torch.where(e > 0, torch.sqrt(torch.where(e > 0, e, 1.0)), 0.0).clamp(max=math.pi - 1e-3)
    else:
        th = torch.sqrt(e).clamp(max=math.pi - 1e-3)
    for _ in range(iters):  # loop over Newton steps, not over aircraft
        h = th - q * torch.sin(th)
        dh = (1.0 - q * torch.cos(th)).clamp_min(1e-6)
        th = torch.where(h > 0, th - h / dh, th).clamp(0.0, math.pi - 1e-3)
    return th
