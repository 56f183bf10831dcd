"""Per-aircraft reward of the paper, Eqs. 4-10, plus the safety penalty r_a.

Distances enter in km as in the paper; positions and speeds are in m and m/s.
All functions are elementwise on tensors of any shape.
"""
from __future__ import annotations

import torch

from .config import RewardConfig


def horizontal_distance_km(x, y, xf, yf) -> torch.Tensor:
    """D_t, Eq. 4 (Eq. 9 at t_f), km."""
    return torch.sqrt((x - xf) ** 2 + (y - yf) ** 2) / 1000.0


def path_error_km(z, distance_km, v_xy: float, v_z: float) -> torch.Tensor:
    """d = |z_t / v_z * v_xy - D_t|, Eq. 5, km: remaining path minus distance to go."""
    return torch.abs(z / v_z * v_xy / 1000.0 - distance_km)


def path_reward(d, d_prev, cfg: RewardConfig) -> torch.Tensor:
    """r_d, Eq. 6: a bonus while inside the window, else the progress 0.1 (d' - d); with
    cfg.shaping_inside_window the progress term is added to the bonus inside the window too."""
    inside = (d < cfg.d_window_km) & (d_prev < cfg.d_window_km)
    progress = cfg.d_gain * (d_prev - d)
    bonus = cfg.d_bonus + progress if cfg.shaping_inside_window else torch.full_like(d, cfg.d_bonus)
    return torch.where(inside, bonus, progress)


def control_reward(a, a_prev) -> torch.Tensor:
    """r_u = 1 - |a_t| - |a_t - a_{t-1}|, Eq. 7, on the normalised action in [-1, 1]."""
    return 1.0 - a.abs() - (a - a_prev).abs()


def terminal_reward(miss_km, cfg: RewardConfig) -> torch.Tensor:
    """r_f, Eq. 10: K - D_f for a hit (D_f <= hit_km), M for a miss."""
    return torch.where(miss_km <= cfg.hit_km, cfg.K - cfg.terminal_gain * miss_km, torch.full_like(miss_km, cfg.M))


def safety_penalty(collided_now, outside_now, cfg: RewardConfig) -> torch.Tensor:
    """r_a: applied at each step an aircraft is within the collision radius of another one or
    outside the task space (paper Sec. 4.1, last paragraph)."""
    return cfg.r_a * (collided_now | outside_now).to(torch.get_default_dtype())


def safety_shaping(cpa_m, edge_margin_m, cfg: RewardConfig) -> torch.Tensor:
    """r_s (ours, reward.w_conflict / w_edge): a graded penalty before the fact, growing linearly to
    w_conflict as the predicted closest approach cpa_m (m) falls from conflict_m to 0, and to w_edge as
    the distance to the nearest edge edge_margin_m (m, negative outside) falls from edge_m to 0."""
    conflict = (1.0 - cpa_m / cfg.conflict_m).clamp(0.0, 1.0)
    edge = (1.0 - edge_margin_m / cfg.edge_m).clamp(0.0, 1.0)
    return -cfg.w_conflict * conflict - cfg.w_edge * edge
