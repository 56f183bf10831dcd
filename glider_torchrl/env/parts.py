"""The batched tensor parts of the env: its keys and specs, the pair geometry of every cluster, the reset mask,
the packing of its outputs, and the compile of its step."""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from ..checks import ConfigError
from ..keys import AGENTS, INFO_KEYS

LOST_OFFSET_M = 1.0e6  # m, where a lost aircraft shows in the others' pair offsets: past every check and slot


def closest_pairs(x, y, diag_inf, radius: float, x0=None, y0=None, lost=None):
    """Pair geometry of every cluster, laid out [other j, cluster b, aircraft i]: the offsets rx, ry = p_j - p_i
    and distances pd (m, inf for an aircraft and itself) at (x, y), the distance of each aircraft to its nearest
    other one [B, N] and the pairs closer than `radius` [N, B, N]. With the positions x0, y0 at the start of
    the step, the last two are taken over the whole step: the closest approach of the relative motion on a
    straight line between the decision instants (at Mach 2 a pair closes up to 2.7 km in a 2 s step, so a
    check at the instants alone could miss a pass through the radius; the true paths bend off that line by
    under 20 m). lost [B, N]: pairs with a lost aircraft are parked LOST_OFFSET_M away."""
    gone = None if lost is None else lost.t().unsqueeze(-1) | lost.unsqueeze(0)  # [j, b, i]
    park = (lambda r: torch.where(gone, LOST_OFFSET_M, r)) if gone is not None else (lambda r: r)  # noqa: E731
    rx = park(x.t().unsqueeze(-1) - x.unsqueeze(0))  # [j, b, i]: x_j - x_i
    ry = park(y.t().unsqueeze(-1) - y.unsqueeze(0))
    # 1 m on an aircraft's own pair where a gradient flows: finite there, and the distance is inf anyway
    self_pair = (diag_inf > 0).to(x.dtype) if x.requires_grad else 0.0
    pd = torch.hypot(rx + self_pair, ry) + diag_inf
    if x0 is None:
        return rx, ry, pd, pd.amin(0), pd < radius
    rx0 = park(x0.t().unsqueeze(-1) - x0.unsqueeze(0))
    ry0 = park(y0.t().unsqueeze(-1) - y0.unsqueeze(0))
    drx, dry = rx - rx0, ry - ry0
    s = (-(rx0 * drx + ry0 * dry) / (drx * drx + dry * dry).clamp_min(1e-6)).clamp(0.0, 1.0)
    closest = torch.hypot(rx0 + s * drx + self_pair, ry0 + s * dry) + diag_inf
    return rx, ry, pd, closest.amin(0), closest < radius


def loss_event(lose, n: int, t_f: float):
    """(k, t_s) of a loss of k aircraft at t_s seconds, checked (None: no loss)."""
    if lose is None:
        return None
    k, t = int(lose[0]), float(lose[1])
    if not (1 <= k < n and 0 <= t < t_f):
        raise ConfigError(
            f"events.lose_aircraft={k}@{t:g} is invalid: allowed range is 1 <= k < agents={n} aircraft, "
            f"0 <= t < t_f={t_f:g} s"
        )
    return k, t


def make_specs(B: int, N: int, obs_dim: int, k: int, datalink, dev, mission=None):
    """Observation, action, reward and done specs of B clusters of N aircraft, agent-grouped."""
    info = Composite({key: Unbounded(shape=(B, N, 1), device=dev) for key in INFO_KEYS}, shape=(B, N), device=dev)
    agents = dict(observation=Unbounded(shape=(B, N, obs_dim), device=dev), info=info)
    if k > 0:  # which aircraft fill the neighbour slots (for critics, not actors)
        agents["neighbor_index"] = Unbounded(shape=(B, N, k), dtype=torch.long, device=dev)
    if datalink is not None:
        agents["datalink"] = Unbounded(shape=(B, N, datalink.width), device=dev)
    if mission is not None:
        agents["mission"] = Unbounded(shape=(B, N, mission.width), device=dev)
    group = lambda **v: Composite(agents=Composite(**v, shape=(B, N), device=dev), shape=(B,), device=dev)  # noqa: E731
    flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool, device=dev)  # noqa: E731
    done = Composite(
        done=flag(B, 1),
        terminated=flag(B, 1),
        agents=Composite(done=flag(B, N, 1), terminated=flag(B, N, 1), shape=(B, N), device=dev),
        shape=(B,),
        device=dev,
    )
    return (
        group(**agents),
        group(action=Bounded(-1.0, 1.0, shape=(B, N, 1), device=dev)),
        group(reward=Unbounded(shape=(B, N, 1), device=dev)),
        done,
    )


def reset_mask(tensordict: TensorDictBase | None, batch: int, device) -> torch.Tensor:
    """[B] bool: the clusters a reset call resets (all where it names none), from "_reset" or
    ("agents", "_reset")."""
    mask = None
    if tensordict is not None:
        for key in ("_reset", (AGENTS, "_reset")):
            m = tensordict.get(key, None)
            if m is not None:
                m = m.reshape(batch, -1).any(-1)
                mask = m if mask is None else mask | m
    return torch.ones(batch, dtype=torch.bool, device=device) if mask is None else mask


def compile_step(step, *args):
    """The first step with env.compile=true: compile `step` (inductor needs a C++ compiler on CPU) and run it.
    Returns its output and the function to step with from then on: the compiled one, or, where compiling fails
    (with a warning, once), `step` itself in eager mode, which gives the same numbers."""
    compiled = torch.compile(step, dynamic=False)
    try:
        return compiled(*args), compiled
    except Exception as e:  # noqa: BLE001  (any backend failure: missing compiler, unsupported op)
        warnings.warn(
            f"env.compile=true but torch.compile failed ({type(e).__name__}: {e}); stepping in eager mode",
            RuntimeWarning,
            stacklevel=4,
        )
        return step(*args), step


def wind_key(x, y, t, wind_version: tuple) -> tuple:
    """What the wind at the aircraft depends on: positions, time and the field (tensor version counters)."""
    return (id(x), id(y), x._version, y._version, t._version, id(t)) + tuple(wind_version)


def pack(out: dict, batch: tuple, device, neighbor_index=None, with_reward: bool = True) -> TensorDictBase:
    """The env's outputs (GliderClusterEnv._outputs) as its agent-grouped TensorDict; batch = (B, N)."""
    B, N = batch
    done = out["done"]
    agents = {
        "observation": out["observation"],
        "info": TensorDict(out["info"], batch_size=(B, N)),
        "done": done.clone(),
        "terminated": done.clone(),
    }
    if neighbor_index is not None:
        agents["neighbor_index"] = neighbor_index
    for key in ("datalink", "mission"):
        if key in out:
            agents[key] = out[key]
    if with_reward:
        agents["reward"] = out["reward"]
    root_done = done.all(-2)
    return TensorDict(
        {AGENTS: TensorDict(agents, batch_size=(B, N)), "done": root_done, "terminated": root_done.clone()},
        batch_size=(B,),
        device=device,
    )
