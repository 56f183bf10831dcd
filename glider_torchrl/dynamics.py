"""3-DOF glider kinematics, Eq. 1 of the paper, integrated over one decision step.

    x' = v_xy cos(phi) + w_x,   y' = v_xy sin(phi) + w_y,   z' = -v_z,   phi'' = u

Units: m, s, rad. The yaw acceleration u is held constant over a step (zero-order hold) and
the yaw rate is clamped to |r| <= r_max (lateral load-factor limit). Heading and yaw rate are
integrated exactly (piecewise: a parabola until the rate saturates, then a line); the horizontal
position by classical RK4 on substeps, which is exact for constant heading and constant wind and
4th-order accurate otherwise. Every function works on tensors of any batch shape [..., N].
"""
from __future__ import annotations

from typing import Callable

import torch

WindFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def yaw_at(phi0: torch.Tensor, r0: torch.Tensor, u: torch.Tensor, tau, r_max: float):
    """Heading (rad) and yaw rate (rad/s) after `tau` seconds of constant yaw acceleration u (rad/s^2),
    starting from phi0, r0 with |r0| <= r_max, the rate clamped to [-r_max, r_max]."""
    bound = torch.where(u >= 0, torch.full_like(u, r_max), torch.full_like(u, -r_max))
    u_safe = torch.where(u == 0, torch.ones_like(u), u)
    t_sat = torch.where(u == 0, torch.full_like(u, float("inf")), (bound - r0) / u_safe).clamp_min(0.0)
    tau = torch.as_tensor(tau, dtype=phi0.dtype, device=phi0.device)
    t1 = torch.minimum(tau.expand_as(t_sat), t_sat)  # time spent accelerating
    r1 = r0 + u * t1
    phi = phi0 + r0 * t1 + 0.5 * u * t1 * t1 + r1 * (tau - t1)
    return phi, r1


def step(x, y, phi, r, u, t0: float | torch.Tensor, dt: float, substeps: int, v_xy: float, r_max: float,
         wind: WindFn):
    """Advance the horizontal state by one decision step of length dt (s).

    x, y: m; phi: rad; r: rad/s; u: rad/s^2, all [..., N]. t0: s at the start of the step
    (a scalar or a tensor broadcastable to x). wind(x, y, t) -> (w_x, w_y) in m/s.
    Returns x, y, phi, r at t0 + dt.
    """
    h = dt / substeps
    for k in range(substeps):  # loop over time substeps, never over aircraft
        ts = t0 + k * h
        phi_m, _ = yaw_at(phi, r, u, 0.5 * h, r_max)
        phi_e, r_e = yaw_at(phi, r, u, h, r_max)
        cm, sm = torch.cos(phi_m), torch.sin(phi_m)

        def f(px, py, c, s, t):
            wx, wy = wind(px, py, t)
            return v_xy * c + wx, v_xy * s + wy

        k1x, k1y = f(x, y, torch.cos(phi), torch.sin(phi), ts)
        k2x, k2y = f(x + 0.5 * h * k1x, y + 0.5 * h * k1y, cm, sm, ts + 0.5 * h)
        k3x, k3y = f(x + 0.5 * h * k2x, y + 0.5 * h * k2y, cm, sm, ts + 0.5 * h)
        k4x, k4y = f(x + h * k3x, y + h * k3y, torch.cos(phi_e), torch.sin(phi_e), ts + h)
        x = x + (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
        y = y + (h / 6.0) * (k1y + 2 * k2y + 2 * k3y + k4y)
        phi, r = phi_e, r_e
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
