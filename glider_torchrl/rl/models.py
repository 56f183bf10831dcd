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

from ..guidance.conflict_map import choice_action
from ..keys import ACTION, LOCAL_INPUT, MAP, NEIGHBOR_INDEX, OBS, OBS_ACTION, Q_VALUE, REPLAYED_ACTION

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}  # what an actors.pt may name
ACTIVATION = "relu"  # the hidden layers of every network the trainer builds
# the bounded residual on the two-stage recipe's frozen clone (ResidualActor): 2 x 128 per aircraft
RESIDUAL_HIDDEN, RESIDUAL_DEPTH = 128, 2


def actor_spec_dict(
    obs_dim: int,
    n_agents: int,
    hidden: int,
    depth: int,
    share_params: bool,
    activation: str,
    map_plans: int = 0,
    input_norm: bool = False,
    layer_norm: bool = False,
    residual: dict | None = None,
    planner_authority: float = 0.0,
) -> dict:
    """Everything needed to rebuild an actor (stored beside its weights in actors.pt): plain data only.
    map_plans: the width of the conflict map the actor reads beside its observation (0: none); input_norm: its
    inputs are standardised by a location and scale held in its state (set from the teacher's demonstrations);
    layer_norm: a LayerNorm after each hidden layer; residual: {"hidden", "depth", "authority"} of a bounded
    residual network on top of this (frozen) actor (`ResidualActor`), None for the actor alone; planner_authority
    > 0: the network is a correction of the planner's own action, read from the map (`PlannerResidual`)."""
    spec = {
        "obs_dim": int(obs_dim),
        "n_agents": int(n_agents),
        "hidden": int(hidden),
        "depth": int(depth),
        "share_params": bool(share_params),
        "activation": str(activation),
        "map_plans": int(map_plans),
        "input_norm": bool(input_norm),
        "layer_norm": bool(layer_norm),
    }
    if planner_authority > 0:
        spec["planner_authority"] = float(planner_authority)
    if residual:
        spec["residual"] = {
            "hidden": int(residual["hidden"]),
            "depth": int(residual["depth"]),
            "authority": float(residual["authority"]),
        }
    return spec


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


class ResidualActor(nn.Module):
    """a_i = clamp(c_i + authority * tanh(r_i), -1, 1) (Silver et al. 2018, residual policy learning): c_i the
    frozen base actor's action (the teacher stage's clone), r_i a residual network on the same standardised
    inputs whose output layer starts at zero, so the first MADDPG updates start exactly at the clone and can move
    each action by at most `authority` (a share of the normalised yaw-acceleration range [-1, 1])."""

    def __init__(self, base: Actor, residual: MultiAgentMLP, authority: float):
        super().__init__()
        self.base, self.residual, self.authority = base, residual, float(authority)
        for p in self.base.parameters():  # the clone is not trained here: MADDPG moves the residual only
            p.requires_grad_(False)

    @property
    def norm(self) -> bool:
        return self.base.norm

    def inputs(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        return self.base.inputs(obs, conflict_map)

    def preact(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        """The residual's pre-tanh output (what actor_preact_reg keeps of order one)."""
        return self.residual(self.inputs(obs, conflict_map))

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        with torch.no_grad():
            clone = self.base(obs, conflict_map)
        return (clone + self.authority * torch.tanh(self.preact(obs, conflict_map))).clamp(-1.0, 1.0)


class PlannerResidual(nn.Module):
    """a_i = clamp(p_i + authority * tanh(r_i(o_i, m_i)), -1, 1): p_i the classical planner's own action, run onboard
    on aircraft i's observation and datalink and carried in its map m_i (guidance.conflict_map, `choice`), r_i a
    network on the observation and the map whose output layer starts at zero, so training starts exactly at the
    planner's figures and can move each action by at most `authority` (a share of [-1, 1])."""

    norm = False

    def __init__(self, mlp: MultiAgentMLP, authority: float):
        super().__init__()
        self.mlp, self.authority = mlp, float(authority)
        init_last_layer(self.mlp, 0.0)

    inputs = staticmethod(Actor.features)

    def preact(self, obs: torch.Tensor, conflict_map: torch.Tensor) -> torch.Tensor:
        """The correction's pre-tanh output (what actor_preact_reg keeps of order one)."""
        return self.mlp(self.inputs(obs, conflict_map))

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor) -> torch.Tensor:
        base = choice_action(conflict_map).unsqueeze(-1).to(obs.dtype)
        return (base + self.authority * torch.tanh(self.preact(obs, conflict_map))).clamp(-1.0, 1.0)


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


def hidden_norm(layer_norm: bool, hidden: int) -> dict:
    """MLP keyword arguments for a LayerNorm after each hidden layer (none without layer_norm)."""
    return {"norm_class": nn.LayerNorm, "norm_kwargs": {"normalized_shape": hidden}} if layer_norm else {}


@torch.no_grad()
def init_last_layer(mlp: MultiAgentMLP, bound: float) -> None:
    """Draw the output layer's weights and biases of every network from U(-bound, bound) (DDPG's 3e-3): the
    first outputs are near zero, so a tanh actor starts far from saturation."""
    last = max({k[0] for k in mlp.params.keys(True, True)}, key=int)
    for leaf in ("weight", "bias"):
        mlp.params[last, leaf].uniform_(-bound, bound)


def make_actor(spec: dict, device="cpu") -> TensorDictModule:
    """Deterministic actor: ("agents","observation") [.., N, obs_dim] (and ("agents","conflict_map")
    [.., N, map_plans]) -> ("agents","action") [.., N, 1]; with spec["residual"], a `ResidualActor` on it."""
    plans = int(spec.get("map_plans", 0))
    width = spec["obs_dim"] + plans

    def mlp(hidden: int, depth: int, layer_norm: bool) -> MultiAgentMLP:
        return MultiAgentMLP(
            n_agent_inputs=width,
            n_agent_outputs=1,
            n_agents=spec["n_agents"],
            centralized=False,
            share_params=spec["share_params"],
            device=device,
            depth=depth,
            num_cells=hidden,
            activation_class=ACTIVATIONS[spec["activation"]],
            **hidden_norm(layer_norm, hidden),
        )

    if spec.get("planner_authority", 0) > 0:
        if not plans:
            raise ValueError("a correction of the planner reads the planner's action in the map: map_plans > 0")
        actor = PlannerResidual(
            mlp(spec["hidden"], spec["depth"], spec.get("layer_norm", False)), spec["planner_authority"]
        )
        return TensorDictModule(actor.to(device), in_keys=[OBS, MAP], out_keys=[ACTION])
    actor = Actor(
        mlp(spec["hidden"], spec["depth"], spec.get("layer_norm", False)), width if spec.get("input_norm", False) else 0
    )
    res = spec.get("residual")
    if res:
        residual = mlp(res["hidden"], res["depth"], False)
        init_last_layer(residual, 0.0)
        actor = ResidualActor(actor, residual, res["authority"])
    return TensorDictModule(actor.to(device), in_keys=[OBS, MAP] if plans else [OBS], out_keys=[ACTION])


def residual_on(base: TensorDictModule, spec: dict, device="cpu") -> tuple[TensorDictModule, dict]:
    """The actor `base` (built from `spec`) wrapped in a fresh `ResidualActor` of spec["residual"] (its output
    layer at zero: it flies exactly as `base`); returns the new actor and its spec."""
    actor = make_actor(spec, device)
    actor.module.base.load_state_dict(base.module.state_dict())
    return actor, spec


class ObsActionInput(nn.Module):
    """(o_i, a_i) for each aircraft: its own observation (and conflict map, where the critic reads it) and action."""

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return torch.cat(inputs, dim=-1)


def actions_seen(action: torch.Tensor, replayed: torch.Tensor | None) -> torch.Tensor:
    """[..., N(i), N(j)]: the action of aircraft j that critic i is fed. Without `replayed`, every aircraft's
    `action`. With it (the replayed actions, in the actor loss of `algo.actor_gradient=own`), aircraft i's own
    `action` (its actor's output) and the others' replayed ones: Eq. 18 evaluates Q_i at a_i = mu_i(o_i) with
    the other actions drawn from the buffer, so actor i's gradient comes from its own critic only."""
    a = action.squeeze(-1)  # [..., N]
    n = a.shape[-1]
    if replayed is None:
        return a.unsqueeze(-2).expand(*a.shape[:-1], n, n)
    eye = torch.eye(n, dtype=torch.bool, device=a.device)
    return torch.where(eye, a.unsqueeze(-2), replayed.squeeze(-1).unsqueeze(-2))


class JointInput(nn.Module):
    """For each aircraft i, the joint (o, a) of the whole cluster in callsign order, [z_1, ..., z_N] with
    z_j = (o_j, a_j): the input of the paper's critic Q_i(x, a_1..a_N), Eqs. 18-20, one network per aircraft.
    ego=True orders it from i's point of view, [z_i, z_{i+1}, ..., z_{i-1}], so that one network can serve every
    aircraft: with MultiAgentMLP(centralized=True, share_params=True) all aircraft would get the same value,
    which is wrong for per-aircraft rewards."""

    def __init__(self, n_agents: int, ego: bool):
        super().__init__()
        n = torch.arange(n_agents)
        # a plain attribute, not a buffer: the loss would otherwise treat it as a (soft-updated) parameter
        self.idx = (n.unsqueeze(1) + n.unsqueeze(0)) % n_agents if ego else n.expand(n_agents, n_agents)
        self.ego = ego

    def forward(self, obs: torch.Tensor, action: torch.Tensor, replayed: torch.Tensor | None = None) -> torch.Tensor:
        n = obs.shape[-2]
        if replayed is None:  # every critic is fed the same actions: no per-critic copy of the cluster
            z = torch.cat([obs, action], dim=-1)  # [..., N, D]
            joint = (
                z[..., self.idx.to(z.device), :]
                if self.ego
                else z.unsqueeze(-3).expand(*z.shape[:-2], n, n, z.shape[-1])
            )  # callsign order: a view
            return joint.flatten(-2)  # [..., N, N * D]
        seen = actions_seen(action, replayed)  # [..., N, N]
        z = torch.cat([obs.unsqueeze(-3).expand(*obs.shape[:-2], n, n, obs.shape[-1]), seen.unsqueeze(-1)], -1)
        idx = self.idx.to(z.device).expand(*z.shape[:-3], n, n)
        return torch.gather(z, -2, idx.unsqueeze(-1).expand(*idx.shape, z.shape[-1])).flatten(-2)  # [..., N, N*D]


class NeighborActionInput(nn.Module):
    """For each aircraft i: (o_i, a_i, a_n1 .. a_nk), its own observation and action and the actions of
    the k neighbours its observation shows (nearest first). A critic fed with it still conditions on
    the other aircraft's actions (Eqs. 18-20) where they act on i's return, through the neighbours,
    at 48 + k inputs instead of the cluster's N x 48."""

    def forward(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        neighbor_index: torch.Tensor,
        replayed: torch.Tensor | None = None,
        conflict_map: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """conflict_map: where the critic reads it (algo.critic_map), i's own map beside its observation: what
        its actor reads, so the critic can rate the avoidance the actor does."""
        seen = actions_seen(action, replayed)  # [..., N, N]: row i, what critic i is fed
        theirs = torch.gather(seen, -1, neighbor_index.long())  # [..., N, k]
        own = obs if conflict_map is None else torch.cat([obs, conflict_map.to(obs.dtype)], -1)
        return torch.cat([own, action, theirs], dim=-1)


class TwoStream(nn.Module):
    """Q_i = joint_i(z_1..z_N) + local_i(o_i, a_i, a_n1..a_nk): a function of every aircraft's observation and
    action (Eqs. 18-20), read through two networks per aircraft. The joint network's output layer starts at
    zero, so each critic starts as its local stream (which learns the own-aircraft terms of Eq. 4 from 51
    inputs) and the joint stream fits what the rest of the cluster adds."""

    def __init__(self, joint: MultiAgentMLP, local: MultiAgentMLP):
        super().__init__()
        self.joint, self.local = joint, local
        init_last_layer(self.joint, 0.0)

    def forward(self, joint_input: torch.Tensor, local_input: torch.Tensor) -> torch.Tensor:
        return self.joint(joint_input) + self.local(local_input)


def reads_neighbors(centralized: bool, scope: str) -> bool:
    """Whether the critic reads which aircraft fill each neighbour slot (("agents", "neighbor_index"))."""
    return centralized and scope in ("neighbors", "cluster_local")


def make_critic(
    obs_dim: int,
    n_agents: int,
    hidden: int,
    depth: int,
    centralized: bool,
    share_params: bool,
    activation: str,
    device="cpu",
    scope: str = "cluster",
    neighbors: int = 0,
    layer_norm: bool = False,
    map_plans: int = 0,
) -> TensorDictSequential:
    """Q_i for every aircraft: ("agents", obs, action) -> ("agents","state_action_value") [.., N, 1].

    centralized and not share_params: N critics, each on the whole cluster (the paper).
    centralized and share_params: one critic on each aircraft's ego-ordered joint input.
    not centralized: each critic on its own aircraft only (IDDPG), shared or not.
    scope="neighbors" (centralized): each critic on its own (o, a) and its k neighbours' actions.
    scope="cluster_local" (centralized): each critic on the whole cluster, plus a local stream (`TwoStream`).
    layer_norm: a LayerNorm after each hidden layer; map_plans > 0 (IDDPG, or scope="neighbors"): each critic also
    reads its own aircraft's conflict map, map_plans wide. Critics read ("agents", "observation"), never the
    datalink."""
    act = ACTIVATIONS[activation]
    norm = hidden_norm(layer_norm, hidden)
    if reads_neighbors(centralized, scope) and neighbors <= 0:
        raise ValueError(f"algo.critic_scope={scope} needs env.neighbors >= 1")

    def per_aircraft(width: int) -> MultiAgentMLP:  # one network per aircraft (or one shared), `width` inputs
        return MultiAgentMLP(
            n_agent_inputs=width,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralized=False,
            share_params=share_params,
            device=device,
            depth=depth,
            num_cells=hidden,
            activation_class=act,
            **norm,
        )

    if map_plans and centralized and scope != "neighbors":
        raise ValueError("algo.critic_map: a centralised critic reads the map only with critic_scope=neighbors")
    local_cat = TensorDictModule(
        NeighborActionInput(),
        in_keys=[OBS, ACTION, NEIGHBOR_INDEX, REPLAYED_ACTION] + ([MAP] if map_plans else []),
        out_keys=[LOCAL_INPUT if scope == "cluster_local" else OBS_ACTION],
    )
    joint_cat = TensorDictModule(
        JointInput(n_agents, ego=share_params), in_keys=[OBS, ACTION, REPLAYED_ACTION], out_keys=[OBS_ACTION]
    )
    if centralized and scope == "cluster_local":
        two = TwoStream(per_aircraft(n_agents * (obs_dim + 1)), per_aircraft(obs_dim + 1 + neighbors))
        return TensorDictSequential(
            joint_cat, local_cat, ValueOperator(two, in_keys=[OBS_ACTION, LOCAL_INPUT], out_keys=[Q_VALUE])
        )
    if centralized and scope == "neighbors":
        mlp, cat = per_aircraft(obs_dim + map_plans + 1 + neighbors), local_cat
    elif centralized:
        mlp, cat = per_aircraft(n_agents * (obs_dim + 1)), joint_cat
    else:  # IDDPG: its own (o, a) only, and its own map where it reads one
        mlp = per_aircraft(obs_dim + map_plans + 1)
        cat = TensorDictModule(
            ObsActionInput(), in_keys=[OBS] + ([MAP] if map_plans else []) + [ACTION], out_keys=[OBS_ACTION]
        )
    return TensorDictSequential(cat, ValueOperator(mlp, in_keys=[OBS_ACTION], out_keys=[Q_VALUE]))
