"""Actors and critics of MADDPG (paper Sec. 4.3), built from TorchRL's `MultiAgentMLP`.

- Actor i: mu_i(o_i), decentralised (`centralized=False`): each aircraft's action depends on its
  own observation only; tanh bounds it to [a_min, a_max] = [-1, 1] (normalised yaw acceleration).
- Critic i: Q_i(x, a_1..a_N) with x = (o_1..o_N), Eqs. 18-20 (`centralized=True`); with
  `centralized_critic=False` each critic sees only its own aircraft (the IDDPG ablation).
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MultiAgentMLP, ValueOperator

from ..env.cluster import ACTION, NEIGHBOR_INDEX, OBS
from ..guidance.conflict_map import MAP

OBS_ACTION = ("agents", "obs_action")
Q_VALUE = ("agents", "state_action_value")

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}


def actor_spec_dict(obs_dim: int, n_agents: int, hidden: int, depth: int, share_params: bool,
                    activation: str, map_plans: int = 0, input_norm: bool = False) -> dict:
    """Everything needed to rebuild an actor (stored beside its weights in actors.pt): plain data only.
    map_plans: the width of the conflict map the actor reads beside its observation (0: none); input_norm: its
    inputs are standardised by a location and scale held in its state (set from the teacher's demonstrations)."""
    return {"obs_dim": int(obs_dim), "n_agents": int(n_agents), "hidden": int(hidden), "depth": int(depth),
            "share_params": bool(share_params), "activation": str(activation), "map_plans": int(map_plans),
            "input_norm": bool(input_norm)}


class Actor(nn.Module):
    """mu_i(o_i) = tanh(MLP(o_i)), bounded to [a_min, a_max] = [-1, 1] (Eq. 13), the MultiAgentMLP run on
    each aircraft's own observation only (with its conflict map, where it reads one: onboard, from its own
    observation and datalink)."""

    def __init__(self, mlp: MultiAgentMLP, width: int = 0):
        """width > 0: standardise the `width` inputs by the buffers `loc` and `scale` (set by `set_norm`)."""
        super().__init__()
        self.mlp = mlp
        self.norm = width > 0
        if self.norm:
            self.register_buffer("loc", torch.zeros(width))
            self.register_buffer("scale", torch.ones(width))

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        return torch.tanh(self.mlp(self.inputs(obs, conflict_map)))

    @staticmethod
    def features(obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        """What the network reads, before its standardisation: the observation, then the map where it has one."""
        return obs if conflict_map is None else torch.cat([obs, conflict_map.to(obs.dtype)], -1)

    def inputs(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        x = self.features(obs, conflict_map)
        return (x - self.loc) / self.scale if self.norm else x

    @torch.no_grad()
    def set_norm(self, x: torch.Tensor) -> None:
        """Standardise by the mean and standard deviation (floored at 1e-3) of the inputs x [..., width]."""
        x = x.reshape(-1, x.shape[-1])
        self.loc.copy_(x.mean(0))
        self.scale.copy_(x.std(0).clamp_min(1e-3))


class AnySize(nn.Module):
    """A parameter-shared Actor built for n_agents, applied to any number of aircraft: the rows [..., n, W] are
    regrouped in clusters of n_agents (padded by repeating the last row), which changes no action since each
    aircraft's action depends on its own row only. Gradients flow to the actor's parameters."""

    def __init__(self, actor: Actor, n_agents: int):
        super().__init__()
        self.actor, self.n = actor, int(n_agents)

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        xs = [obs] + ([] if conflict_map is None else [conflict_map])
        lead, rows = obs.shape[:-1], obs.shape[:-1].numel()
        pad = -rows % self.n
        flat = [x.reshape(rows, x.shape[-1]) for x in xs]
        flat = [torch.cat([x, x[-1:].expand(pad, -1)]) if pad else x for x in flat]
        out = self.actor(*[x.reshape(-1, self.n, x.shape[-1]) for x in flat])
        return out.reshape(rows + pad, -1)[:rows].reshape(*lead, -1)


def make_actor(spec: dict, device="cpu") -> TensorDictModule:
    """Deterministic actor: ("agents","observation") [.., N, obs_dim] (and ("agents","conflict_map")
    [.., N, map_plans]) -> ("agents","action") [.., N, 1]."""
    plans = int(spec.get("map_plans", 0))
    width = spec["obs_dim"] + plans
    mlp = MultiAgentMLP(
        n_agent_inputs=width, n_agent_outputs=1, n_agents=spec["n_agents"],
        centralized=False, share_params=spec["share_params"], device=device,
        depth=spec["depth"], num_cells=spec["hidden"], activation_class=ACTIVATIONS[spec["activation"]])
    actor = Actor(mlp, width if spec.get("input_norm", False) else 0).to(device)
    return TensorDictModule(actor, in_keys=[OBS, MAP] if plans else [OBS], out_keys=[ACTION])


class ObsActionInput(nn.Module):
    """(o_i, a_i) for each aircraft: its own observation and action."""

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, action], dim=-1)


class EgoJointInput(nn.Module):
    """For each aircraft i, the joint (o, a) of the whole cluster ordered from i's point of view:
    [z_i, z_{i+1}, ..., z_{i-1}] with z_j = (o_j, a_j). A critic fed with it is centralised (it sees
    every observation and action, Eqs. 18-20) yet one network can serve every aircraft: with
    MultiAgentMLP(centralized=True, share_params=True) all aircraft would get the same value, which
    is wrong for per-aircraft rewards, hence this module."""

    def __init__(self, n_agents: int):
        super().__init__()
        # a plain attribute, not a buffer: the loss would otherwise treat it as a (soft-updated) parameter
        self.idx = (torch.arange(n_agents).unsqueeze(1) + torch.arange(n_agents).unsqueeze(0)) % n_agents

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        z = torch.cat([obs, action], dim=-1)  # [..., N, D]
        return z[..., self.idx.to(z.device), :].flatten(-2)  # [..., N, N * D]




class NeighborActionInput(nn.Module):
    """For each aircraft i: (o_i, a_i, a_n1 .. a_nk), its own observation and action and the actions of
    the k neighbours its observation shows (nearest first). A critic fed with it still conditions on
    the other aircraft's actions (Eqs. 18-20) where they act on i's return, through the neighbours,
    at 48 + k inputs instead of the cluster's N x 48."""

    def forward(self, obs: torch.Tensor, action: torch.Tensor, neighbor_index: torch.Tensor) -> torch.Tensor:
        a = action.squeeze(-1)  # [..., N]
        idx = neighbor_index.long()  # [..., N, k]
        theirs = torch.gather(a.unsqueeze(-2).expand(*idx.shape[:-1], a.shape[-1]), -1, idx)  # [..., N, k]
        return torch.cat([obs, action, theirs], dim=-1)


def make_critic(obs_dim: int, n_agents: int, hidden: int, depth: int, centralized: bool, share_params: bool,
                activation: str, device="cpu", scope: str = "cluster", neighbors: int = 0) -> TensorDictSequential:
    """Q_i for every aircraft: ("agents", obs, action) -> ("agents","state_action_value") [.., N, 1].

    centralized and not share_params: N critics, each on the whole cluster (the paper).
    centralized and share_params: one critic on each aircraft's ego-ordered joint input.
    not centralized: each critic on its own aircraft only (IDDPG), shared or not.
    scope="neighbors" (centralized): each critic on its own (o, a) and its k neighbours' actions.
    Critics read ("agents", "observation"), never the datalink."""
    act = ACTIVATIONS[activation]
    if centralized and scope == "neighbors":
        if neighbors <= 0:
            raise ValueError("algo.critic_scope=neighbors needs env.neighbors >= 1")
        mlp = MultiAgentMLP(n_agent_inputs=obs_dim + 1 + neighbors, n_agent_outputs=1, n_agents=n_agents,
                            centralized=False, share_params=share_params, device=device, depth=depth,
                            num_cells=hidden, activation_class=act)
        cat = TensorDictModule(NeighborActionInput(), in_keys=[OBS, ACTION, NEIGHBOR_INDEX], out_keys=[OBS_ACTION])
    elif centralized and share_params:
        mlp = MultiAgentMLP(n_agent_inputs=n_agents * (obs_dim + 1), n_agent_outputs=1, n_agents=n_agents,
                            centralized=False, share_params=True, device=device, depth=depth, num_cells=hidden,
                            activation_class=act)
        cat = TensorDictModule(EgoJointInput(n_agents).to(device), in_keys=[OBS, ACTION], out_keys=[OBS_ACTION])
    else:
        mlp = MultiAgentMLP(n_agent_inputs=obs_dim + 1, n_agent_outputs=1, n_agents=n_agents,
                            centralized=centralized, share_params=share_params, device=device,
                            depth=depth, num_cells=hidden, activation_class=act)
        cat = TensorDictModule(ObsActionInput(), in_keys=[OBS, ACTION], out_keys=[OBS_ACTION])
    return TensorDictSequential(cat, ValueOperator(mlp, in_keys=[OBS_ACTION], out_keys=[Q_VALUE]))
