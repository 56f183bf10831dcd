"""Random initial conditions (Eq. 2) and reachable pre-assigned targets, vectorised over clusters.

A draw makes, for each cluster, N launch positions in the launch box with a minimum spacing,
headings in the heading range whose straight tracks keep `launch_clear_m` apart for the first
`launch_clear_s`, and one target per aircraft in the target box, at least `min_target_separation`
apart, whose shortest turn-then-straight path length lies in
[min_path_frac * v_xy t_f, v_xy t_f - wind.max t_f - reach_margin]: reachable in t_f whatever the wind.
Rejection sampling is done for all aircraft of all clusters at once; the retry loop runs over rounds only.
"""

from __future__ import annotations

import math

import torch

from ..checks import ConfigError
from .config import ScenarioConfig, WindConfig
from .dynamics import turn_then_straight_length

CANDIDATES = 32  # candidate targets per aircraft and attempt
MAX_ATTEMPTS = 200


def path_window(env: ScenarioConfig, wind: WindConfig) -> tuple[float, float]:
    """m, allowed range of the shortest path length to a target."""
    total = env.v_xy * env.t_f
    hi = total - wind.max * env.t_f - env.reach_margin
    lo = env.min_path_frac * total
    return lo, hi


def _uniform(gen, shape, lo, hi, device, dtype):
    return lo + (hi - lo) * torch.rand(shape, generator=gen, device=device, dtype=dtype)


def _pair_distance(x, y):
    """m, [b, n, n] distances between the points of each cluster."""
    return torch.hypot(x.unsqueeze(-1) - x.unsqueeze(-2), y.unsqueeze(-1) - y.unsqueeze(-2))


def straight_track_clearance(x, y, phi, speed: float, horizon_s: float):
    """m, [b, n, n] closest approach of every pair flying straight at `speed` (m/s) on headings phi (rad)
    from (x, y) (m) during [0, horizon_s] s: the relative motion is a straight line, so the closest
    approach is at t* = clamp(-r.w / |w|^2, 0, horizon_s) for relative position r and velocity w."""
    rx, ry = x.unsqueeze(-1) - x.unsqueeze(-2), y.unsqueeze(-1) - y.unsqueeze(-2)
    c, s = torch.cos(phi), torch.sin(phi)
    wx, wy = speed * (c.unsqueeze(-1) - c.unsqueeze(-2)), speed * (s.unsqueeze(-1) - s.unsqueeze(-2))
    t = (-(rx * wx + ry * wy) / (wx * wx + wy * wy).clamp_min(1e-9)).clamp(0.0, horizon_s)
    return torch.hypot(rx + t * wx, ry + t * wy)


def sample(env: ScenarioConfig, wind: WindConfig, batch: int, gen: torch.Generator, device, dtype=torch.float32):
    """Returns a dict of [batch, N] tensors: x0, y0 (m), phi0 (rad), xf, yf (m).

    Sequential rejection, vectorised: each round redraws (launch, heading, target) only for the
    aircraft not yet accepted, and accepts a redrawn aircraft when it found a reachable target and
    keeps both spacings from every accepted aircraft and from every redrawn one of lower index. The
    accepted set is always pairwise separated, so the loop runs over rounds only, never over aircraft."""
    n = int(env.agents)
    lo, hi = path_window(env, wind)
    if hi <= lo:
        raise ConfigError(
            f"env: no reachable target: the path window [{lo:.0f}, {hi:.0f}] m is empty "
            f"(v_xy*t_f={env.v_xy * env.t_f:.0f} m minus wind.max*t_f={wind.max * env.t_f:.0f} m and "
            f"env.reach_margin={env.reach_margin:.0f} m must exceed env.min_path_frac*v_xy*t_f)"
        )
    out = {k: torch.zeros(batch, n, device=device, dtype=dtype) for k in ("x0", "y0", "phi0", "xf", "yf")}
    acc = torch.zeros(batch, n, dtype=torch.bool, device=device)
    h_lo, h_hi = (math.radians(float(v)) for v in env.heading_deg)
    radius = env.turn_radius
    lower = torch.ones(n, n, dtype=torch.bool, device=device).tril(-1)  # [i, j]: j < i
    for _ in range(MAX_ATTEMPTS):
        redo = ~acc
        m = int(redo.sum())
        if m == 0:
            return out
        x0 = _uniform(gen, (m,), *env.start_x, device, dtype)
        y0 = _uniform(gen, (m,), *env.start_y, device, dtype)
        phi0 = _uniform(gen, (m,), h_lo, h_hi, device, dtype)
        # candidate targets in polar coordinates about the launch point, within 90 deg of the heading
        dist = _uniform(gen, (m, CANDIDATES), lo, hi, device, dtype)
        bearing = phi0.unsqueeze(-1) + _uniform(gen, (m, CANDIDATES), -math.pi / 2, math.pi / 2, device, dtype)
        tx = x0.unsqueeze(-1) + dist * torch.cos(bearing)
        ty = y0.unsqueeze(-1) + dist * torch.sin(bearing)
        length = turn_then_straight_length(x0.unsqueeze(-1), y0.unsqueeze(-1), phi0.unsqueeze(-1), tx, ty, radius)
        ok = (
            (length >= lo)
            & (length <= hi)
            & (tx >= env.target_x[0])
            & (tx <= env.target_x[1])
            & (ty >= env.target_y[0])
            & (ty <= env.target_y[1])
        )
        first = torch.argmax(ok.to(torch.int8), dim=-1, keepdim=True)  # first valid candidate
        for k, v in (
            ("x0", x0),
            ("y0", y0),
            ("phi0", phi0),
            ("xf", tx.gather(-1, first).squeeze(-1)),
            ("yf", ty.gather(-1, first).squeeze(-1)),
        ):
            out[k][redo] = v
        found = torch.zeros_like(acc)
        found[redo] = ok.any(-1)
        conflict = (
            (_pair_distance(out["x0"], out["y0"]) < env.min_start_separation)
            | (_pair_distance(out["xf"], out["yf"]) < env.min_target_separation)
            | (
                straight_track_clearance(out["x0"], out["y0"], out["phi0"], env.v_xy, env.launch_clear_s)
                < env.launch_clear_m
            )
        )  # [b, i, j]
        conflict &= ~torch.eye(n, dtype=torch.bool, device=device)
        blocking = acc.unsqueeze(1) | (redo.unsqueeze(1) & lower)  # j accepted, or redrawn with j < i
        acc = acc | (redo & found & ~(conflict & blocking).any(-1))
    placed = acc.sum(-1)
    short = placed[placed < n]  # the clusters left short
    raise ConfigError(
        f"env: cannot place {n} aircraft per cluster: after {MAX_ATTEMPTS} rounds {short.numel()} of "
        f"{batch} clusters hold only {int(short.min())}-{int(short.max())}. Size: agents={n}; area: launch box "
        f"env.start_x x env.start_y {_km2(env.start_x, env.start_y):.0f} km^2, target box env.target_x x env.target_y "
        f"{_km2(env.target_x, env.target_y):.0f} km^2, {env.density:.1f} aircraft per 1000 km^2 of task space; rules: "
        f"launches env.min_start_separation={env.min_start_separation:.0f} m apart, targets "
        f"env.min_target_separation={env.min_target_separation:.0f} m apart, straight launch tracks "
        f"env.launch_clear_m={env.launch_clear_m:.0f} m apart for env.launch_clear_s={env.launch_clear_s:g} s, path "
        f"lengths in [{lo:.0f}, {hi:.0f}] m. Fewer aircraft, a larger space (env.area_scale) or looser rules place them"
    )


def _km2(xs, ys) -> float:
    return (float(xs[1]) - float(xs[0])) * (float(ys[1]) - float(ys[0])) / 1e6
