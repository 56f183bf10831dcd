"""The best miss a pair of aircraft can make from a state: the launch floor.

Two aircraft at equal speed with a bounded turn rate avoid each other best by full-rate turns (Merz 1973, the
game of two identical cars: the optimal controls are bang-bang, and a pair that can keep apart does so by
holding them through the closest approach). `best_miss` takes, for every pair, the best over both aircraft
holding a full-rate left turn, flying straight, or a full-rate right turn (each reached at the yaw
acceleration bound from its current rate) of the closest approach over `horizon_s`, wind-free (both drift
alike). It is the best of those nine, so a pair counted under the radius could at best be saved by a
control outside them; over a draw of launches it bounds the pairs no policy can keep apart.
"""

from __future__ import annotations

import torch

from .config import ScenarioConfig
from .dynamics import yaw_at

SENSES = (1.0, 0.0, -1.0)  # left, straight, right: the target yaw rate in units of r_max


def _paths(x, y, phi, r, cfg: ScenarioConfig, horizon_s: float, h: float):
    """Positions [S, ..., T + 1] of each aircraft under each sense, at 0, h, ..., horizon_s (1 s chords at the mid-step
    heading, closed-form in heading)."""
    r_max, u_max, v = cfg.yaw_rate_max, cfg.u_max, cfg.v_xy
    n = int(round(horizon_s / h))
    out = []
    for s in SENSES:
        target = torch.full_like(r, s * r_max)
        xs, ys, p, rr, xx, yy = [x], [y], phi, r, x, y
        for _ in range(n):  # over time steps, never over aircraft
            u = ((target - rr) / h).clamp(-u_max, u_max)  # the bound, or what reaches the target rate in the step
            mid, _ = yaw_at(p, rr, u, 0.5 * h, r_max)
            xx, yy = xx + h * v * torch.cos(mid), yy + h * v * torch.sin(mid)
            p, rr = yaw_at(p, rr, u, h, r_max)
            xs.append(xx)
            ys.append(yy)
        out.append((torch.stack(xs, -1), torch.stack(ys, -1)))
    return torch.stack([o[0] for o in out]), torch.stack([o[1] for o in out])


def best_miss(x, y, phi, cfg: ScenarioConfig, r=None, horizon_s: float = 30.0, h: float = 0.25) -> torch.Tensor:
    """m [B, N, N]: each pair's best closest approach over `horizon_s` (module docstring); inf on the diagonal.
    x, y (m), phi (rad), r (rad/s, default 0: a launch) [B, N]."""
    r = torch.zeros_like(x) if r is None else r
    px, py = _paths(x, y, phi, r, cfg, horizon_s, h)  # [S, B, N, T]
    B, N = x.shape
    best = torch.full((B, N, N), float("-inf"), dtype=x.dtype, device=x.device)
    for si in range(len(SENSES)):  # 3 x 3 joint strategies
        for sj in range(len(SENSES)):
            dx = px[sj].unsqueeze(1) - px[si].unsqueeze(2)  # [B, i, j, T]
            dy = py[sj].unsqueeze(1) - py[si].unsqueeze(2)
            best = torch.maximum(best, torch.hypot(dx, dy).amin(-1))
    return best + torch.diag_embed(torch.full((B, N), float("inf"), dtype=x.dtype, device=x.device))


def floor_pairs(x, y, phi, cfg: ScenarioConfig, radius_m: float, **kw) -> torch.Tensor:
    """[B]: the pairs of each cluster whose best miss (best_miss) is under radius_m: no policy keeps them apart."""
    m = best_miss(x, y, phi, cfg, **kw)
    return (torch.triu(m < radius_m, diagonal=1)).sum((-1, -2))
