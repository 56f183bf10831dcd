"""Per-aircraft reward of the paper, Eqs. 4-10, plus the safety penalty r_a.

Distances enter in km as in the paper; positions and speeds are in m and m/s. The functions are
elementwise on tensors of any shape. The defaults are the project's recipe (`reward=dense`);
`reward=paper` (conf/reward/paper.yaml) sets Eq. 6 and Eq. 10 back to the constants as printed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..checks import check


@dataclass
class RewardConfig:
    K1: float = 1.0  # weight of the path term r_d, Eq. 8
    K2: float = 0.1  # weight of the control term r_u, Eq. 8: small, accuracy comes first
    K: float = 10.0  # terminal bonus, Eq. 10: r_f = K - terminal_gain D_f for a hit
    M: float = -250.0  # terminal value of a miss (D_f > hit_km), Eq. 10: below the worst hit K - 50 * 5 = -240
    r_a: float = -2.0  # per step and aircraft, for a pair closer than the collision radius or leaving the space
    d_window_km: float = 1.0  # km, the "d < 1" window of Eq. 6
    d_gain: float = 1.0  # Eq. 6's 0.1 raised to 1 per km of path error removed: the terminal term's scale
    d_bonus: float = 2.0  # the 2 of Eq. 6
    hit_km: float = 5.0  # km, miss threshold (paper Sec. 5)
    # multiplies D_f in Eq. 10 (paper: 1): 50 per km, so precision outweighs the control term r_u within the
    # correction's range
    terminal_gain: float = 50.0
    # Eq. 6 pays the bonus instead of the progress term inside the window; true pays d_gain (d' - d) there
    # too, so that (d = D_f at t_f) the progress terms sum to d_gain (d_0 - D_f): a dense signal for the miss
    shaping_inside_window: bool = True
    # per step the onboard geofence overrides an aircraft's action (onboard.OverrideCost, in training):
    # the actor learns to keep clear of the edge itself
    w_override: float = 2.0

    def validate(self) -> "RewardConfig":
        p = "reward."
        check(self.r_a <= 0, p + "r_a", self.r_a, "<= 0 (a penalty)")
        check(self.d_window_km > 0, p + "d_window_km", self.d_window_km, "> 0 km")
        check(self.hit_km > 0, p + "hit_km", self.hit_km, "> 0 km")
        check(self.terminal_gain >= 0, p + "terminal_gain", self.terminal_gain, ">= 0")
        check(self.w_override >= 0, p + "w_override", self.w_override, ">= 0 (the weight of a penalty)")
        for f in ("K1", "K2", "K", "M", "d_gain", "d_bonus"):
            v = getattr(self, f)
            check(math.isfinite(v), p + f, v, "a finite number")
        # Eq. 10 must fall with the miss: a miss (M) may never pay more than the worst hit, K - terminal_gain hit_km
        worst_hit = self.K - self.terminal_gain * self.hit_km
        check(
            self.M <= worst_hit,
            p + "M",
            self.M,
            f"<= reward.K - reward.terminal_gain x reward.hit_km = {worst_hit:g} "
            f"(a miss must not pay more than the worst hit)",
        )
        return self


def horizontal_distance_km(x, y, xf, yf) -> torch.Tensor:
    """D_t, Eq. 4 (Eq. 9 at t_f), km."""
    return torch.sqrt((x - xf) ** 2 + (y - yf) ** 2) / 1000.0


def path_error_km(z, distance_km, v_xy: float, v_z: float) -> torch.Tensor:
    """d = |z_t / v_z * v_xy - D_t|, Eq. 5, km: remaining path minus distance to go."""
    return torch.abs(z / v_z * v_xy / 1000.0 - distance_km)


def path_reward(d, d_prev, cfg: RewardConfig) -> torch.Tensor:
    """r_d, Eq. 6: a bonus while inside the window, else the progress d_gain (d' - d); with
    cfg.shaping_inside_window the progress term is added to the bonus inside the window too."""
    inside = (d < cfg.d_window_km) & (d_prev < cfg.d_window_km)
    progress = cfg.d_gain * (d_prev - d)
    bonus = cfg.d_bonus + progress if cfg.shaping_inside_window else torch.full_like(d, cfg.d_bonus)
    return torch.where(inside, bonus, progress)


def control_reward(a, a_prev) -> torch.Tensor:
    """r_u = 1 - |a_t| - |a_t - a_{t-1}|, Eq. 7, on the normalised action in [-1, 1]."""
    return 1.0 - a.abs() - (a - a_prev).abs()


def terminal_reward(miss_km, cfg: RewardConfig) -> torch.Tensor:
    """r_f, Eq. 10: K - terminal_gain D_f for a hit (D_f <= hit_km), M for a miss."""
    return torch.where(miss_km <= cfg.hit_km, cfg.K - cfg.terminal_gain * miss_km, torch.full_like(miss_km, cfg.M))


def safety_penalty(collided_now, outside_now, cfg: RewardConfig) -> torch.Tensor:
    """r_a: at each step an aircraft is within the collision radius of another one or outside the task
    space (paper Sec. 4.1, last paragraph)."""
    return cfg.r_a * (collided_now | outside_now).to(torch.get_default_dtype())
