"""Episode metrics of the paper's test (Sec. 5) from a rollout of full episodes, and the one flight that every
evaluation flies (`fly_rounds`: the trainer's, evaluate.py's and the scripts').

A rollout TensorDict has shape [B, T] (B clusters, T = t_f/dt decisions). The terminal miss
D_f (Eq. 9, km) of each aircraft is its distance to target at the last step.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.stats import bootstrap
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..keys import DONE, INFO


@torch.no_grad()
def fly_rounds(env, policy, seed: int) -> TensorDictBase:
    """One round per cluster of `env` (a GliderClusterEnv or a TransformedEnv around one), from the scenarios its
    generator draws under `seed`, flown to t_f by the deterministic `policy`: the rollout [B, T]."""
    env.set_seed(seed)
    base = getattr(env, "base_env", env)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(base.max_steps, policy, break_when_any_done=False)


def terminal_info(rollout: TensorDictBase) -> dict:
    """Per-aircraft terminal values [B, N] from the last step of each cluster's episode."""
    info = rollout.get(("next",) + INFO)[:, -1]
    done = rollout.get(("next",) + DONE)[:, -1].squeeze(-1)
    if not bool(done.all()):
        raise ValueError("rollout does not end at t_f for every aircraft: roll out exactly env.max_steps steps")
    return {
        "miss_km": info["distance_km"].squeeze(-1),
        "collisions": info["collisions"].squeeze(-1),
        "out_of_area": info["out_of_area"].squeeze(-1),
        "min_separation_km": info["min_separation_km"].squeeze(-1),
        # the aircraft lost in flight (events.lose_aircraft); none in a rollout that carries no flag
        "lost": (info["lost"].squeeze(-1) > 0.5)
        if "lost" in info.keys()
        else torch.zeros(info["distance_km"].shape[:-1], dtype=torch.bool, device=info.device),
    }


TAIL_KM = 1.0  # km: a miss beyond it is the tail of the distribution (the body is the rest)


BOOTSTRAP_RESAMPLES = 2000  # resampled draws of the rounds: the interval's ends move by well under its width's 1%


def round_ci95(values: torch.Tensor, counted: torch.Tensor | None = None) -> list[float]:
    """The 95% interval of the mean of `values` [B, N] over the counted aircraft, resampling whole rounds: a
    round's aircraft share wind and neighbours, so they are not independent draws (scipy.stats.bootstrap, BCa,
    fixed seed). nan for fewer than 2 rounds."""
    counted = torch.ones_like(values, dtype=torch.bool) if counted is None else counted
    if values.shape[0] < 2:
        return [float("nan"), float("nan")]
    sums = torch.where(counted, values.double(), 0.0).sum(-1).cpu().numpy()
    counts = counted.sum(-1).double().cpu().numpy()
    if np.ptp(sums / np.maximum(counts, 1)) == 0:  # every round alike: the interval is the point
        return [float(sums.sum() / counts.sum())] * 2
    ci = bootstrap(
        (sums, counts),
        lambda s, c, axis: s.sum(axis) / c.sum(axis),
        paired=True,
        vectorized=True,
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=0.95,
        method="BCa",
        random_state=0,
    ).confidence_interval
    return [float(ci.low), float(ci.high)]


def summarize(
    miss_km: torch.Tensor,
    collisions: torch.Tensor,
    out_of_area: torch.Tensor,
    min_separation_km: torch.Tensor,
    hit_km: float = 5.0,
    lost: torch.Tensor | None = None,
) -> dict:
    """The paper's table and more, from per-aircraft terminal values [B, N].

    collisions: per aircraft, the number of other aircraft it came within the collision radius of;
    the report counts pairs (sum / 2). out_of_area: 1 where an aircraft ever left the task space. lost: the
    aircraft lost in flight (events.lose_aircraft), left out of the miss figures.
    """
    m = (miss_km if lost is None else miss_km[~lost]).reshape(-1).double()
    n = m.numel()
    hits = float((m <= hit_km).sum())
    mean = float(m.mean())
    counted = torch.ones_like(miss_km, dtype=torch.bool) if lost is None else ~lost
    tail = m > TAIL_KM
    return {
        "rounds": int(miss_km.shape[0]),
        "agents": int(miss_km.shape[1]),
        "mean_miss_km": mean,
        "median_miss_km": float(m.median()),
        "p95_miss_km": float(torch.quantile(m, 0.95)),
        "min_miss_km": float(m.min()),
        "max_miss_km": float(m.max()),
        "hit_rate": hits / n,
        "hit_rate_1km": float((m <= 1.0).sum()) / n,
        # the tail: the share of aircraft missing by more than TAIL_KM, what they add to the mean miss (their sum
        # over all aircraft), and the mean of the rest; mean_miss_km = tail_add_km + (1 - tail_share) body_mean_km
        "tail_share": float(tail.sum()) / n,
        "tail_add_km": float(m[tail].sum()) / n,
        "body_mean_km": float(m[~tail].mean()) if bool((~tail).any()) else None,
        "collisions": int(round(float(collisions.sum()) / 2)),
        "min_separation_km": float(min_separation_km.min()),
        # each aircraft's closest approach to any other over the flight: its 1st and 5th percentiles and median (km)
        "closest_approach_p1_km": float(torch.quantile(min_separation_km.reshape(-1).double(), 0.01)),
        "closest_approach_p5_km": float(torch.quantile(min_separation_km.reshape(-1).double(), 0.05)),
        "closest_approach_median_km": float(min_separation_km.reshape(-1).double().median()),
        "out_of_area": int(out_of_area.sum()),
        "mean_miss_km_ci95": round_ci95(miss_km, counted),
        "hit_rate_ci95": round_ci95((miss_km <= hit_km).double(), counted),
    }


def mission_summary(
    position: torch.Tensor,
    lost: torch.Tensor,
    targets: torch.Tensor,
    values: torch.Tensor,
    index: torch.Tensor,
    hit_km: float = 5.0,
) -> dict:
    """The mission's figures at t_f from the aircraft's final positions [B, N, 2] (m), which were lost [B, N],
    the target set [B, M, 2] (m) and its values [B, M], and the set member each aircraft flew to [B, N]:

    mission_success   share of the targets within hit_km of some aircraft that was not lost
    value_success     the same, weighted by the targets' values
    value_uncovered   share of the value whose target no surviving aircraft flew to
    covered_mean_miss_km  mean distance of each covered target to the aircraft that flew to it"""
    alive = ~lost
    d = torch.linalg.vector_norm(position.unsqueeze(-2) - targets.unsqueeze(-3), dim=-1) / 1000.0  # [B, N, M] km
    reached = ((d <= hit_km) & alive.unsqueeze(-1)).any(-2)  # [B, M]
    covered = torch.zeros_like(values).scatter_add(-1, index, alive.to(values.dtype)) > 0
    own = d.gather(-1, index.unsqueeze(-1)).squeeze(-1)[alive]
    total = float(values.sum())
    return {
        "mission_success": float(reached.double().mean()),
        "value_success": float((values * reached).sum()) / total,
        "value_uncovered": float((values * ~covered).sum()) / total,
        "covered_mean_miss_km": float(own.double().mean()) if own.numel() else float("nan"),
        "lost_aircraft": int(lost.sum()),
    }


def control_effort(rollout: TensorDictBase) -> float:
    """What Eq. 7 prices, as flown: mean |a_t| + |a_t - a_{t-1}| per aircraft and decision, 1 - r_u (the env's
    r_u is computed from the action it flew, after every onboard layer)."""
    return float(1.0 - rollout.get(("next",) + INFO + ("r_u",)).double().mean())


def action_effort(action: torch.Tensor) -> dict:
    """Eq. 7's two terms as flown, from the actions [T, ...] of one flight from launch (a_{-1} = 0, as the env's):
    mean |a| and mean |a - a_prev| per aircraft and decision, and their sum."""
    a = action.double()
    rate = torch.diff(a, dim=0, prepend=torch.zeros_like(a[:1])).abs().mean()
    size = a.abs().mean()
    return {"control_abs": float(size), "control_rate": float(rate), "control_effort": float(size + rate)}


def rollout_metrics(rollout: TensorDictBase, hit_km: float = 5.0) -> dict:
    out = summarize(**terminal_info(rollout), hit_km=hit_km)
    if ("next",) + INFO + ("r_u",) in rollout.keys(True):
        out["control_effort"] = control_effort(rollout)
    return out
