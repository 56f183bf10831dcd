"""MAPPO on the correction of the planner (`algo=mappo`), composed from TorchRL's parts, as
`sota-implementations/multiagent/mappo_ippo.py` composes them.

The policy is the default recipe's correction, made stochastic: aircraft i draws u_i ~ N(r_theta(o_i, m_i), sigma)
before the tanh, and flies a_i = clamp(p_i + authority tanh(u_i), -1, 1), p_i the planner's own action carried in
its map (models.PlannerResidual). Its mean flies in evaluation, so the deterministic actors are the default
recipe's, saved and flown the same way, and the first iteration flies the planner plus exploration.
`ClipPPOLoss` with GAE over each aircraft's own reward (per-aircraft credit, gamma near 1 over the fixed t_f)
trains it; the critic V_i is centralised (MAPPO): every aircraft's observation and map. The parts have the
interface the trainer's loop drives (rl.maddpg.Maddpg's): store, update, step_schedules, state_dict.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torch.distributions import Normal
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import RewardScaling
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from ..guidance.conflict_map import choice_action
from ..keys import ACTION, AGENTS, DONE, MAP, OBS, REWARD, TERMINATED
from .maddpg import NonFiniteLossError, Stage, linear_schedules, preact_penalty
from .models import ACTIVATION, ACTIVATIONS, hidden_norm

CORRECTION = (AGENTS, "correction")  # u_i, the pre-tanh correction drawn
LOG_PROB = (AGENTS, "correction_log_prob")
LOC, SCALE = (AGENTS, "loc"), (AGENTS, "scale")
STATE_VALUE = (AGENTS, "state_value")
CLIP_EPSILON = 0.2  # PPO's ratio clip (Schulman et al. 2017; mappo_ippo's)
GAE_LAMBDA = 0.95  # GAE's lambda: a short bias against the variance of a 100 s return


class LocScale(nn.Module):
    """The Gaussian's parameters: the correction's pre-tanh output as the mean, one learnt std for all aircraft."""

    def __init__(self, residual, std: float):
        super().__init__()
        self.residual = residual
        self.log_std = nn.Parameter(torch.full((1,), math.log(std)))

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor):
        loc = self.residual.preact(obs, conflict_map)
        return loc, self.log_std.exp().expand_as(loc)


class Corrected(nn.Module):
    """a = clamp(p + authority tanh(u), -1, 1), p the planner's action in the map."""

    def __init__(self, authority: float):
        super().__init__()
        self.authority = float(authority)

    def forward(self, u: torch.Tensor, conflict_map: torch.Tensor) -> torch.Tensor:
        base = choice_action(conflict_map).unsqueeze(-1).to(u.dtype)
        return (base + self.authority * torch.tanh(u)).clamp(-1.0, 1.0)


class CentralValue(nn.Module):
    """V_i(o_1, m_1, ..., o_N, m_N): one shared network per aircraft on the whole cluster's inputs (MAPPO)."""

    def __init__(self, mlp: MultiAgentMLP):
        super().__init__()
        self.mlp = mlp

    def forward(self, obs: torch.Tensor, conflict_map: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([obs, conflict_map], -1))


class Mappo(Stage):
    """The policy, centralised critic, `ClipPPOLoss`, its optimizers and schedules, the on-policy buffer and the
    collector, for the correction `actor` (a PlannerResidual actor) flying `env` (the training stack)."""

    def __init__(self, cfg, env, actor, device, rl_iterations: int, keys: list):
        a = self.algo = cfg.algo
        world = env.base_env
        residual = actor.module
        plans = int(env.observation_spec[MAP].shape[-1])
        # the std is in the pre-tanh units: sigma_init of the action range near the planner's action
        loc_scale = TensorDictModule(
            LocScale(residual, a.sigma_init / residual.authority), in_keys=[OBS, MAP], out_keys=[LOC, SCALE]
        )
        self.policy = ProbabilisticActor(
            loc_scale,
            in_keys={"loc": LOC, "scale": SCALE},
            out_keys=[CORRECTION],
            distribution_class=Normal,
            return_log_prob=True,
            log_prob_key=LOG_PROB,
        )
        fly = TensorDictModule(Corrected(residual.authority), in_keys=[CORRECTION, MAP], out_keys=[ACTION])
        self.explore = TensorDictSequential(self.policy, fly)
        critic = MultiAgentMLP(
            n_agent_inputs=world.obs_dim + plans,
            n_agent_outputs=1,
            n_agents=world.n_agents,
            centralized=True,
            share_params=True,
            device=device,
            depth=a.critic_depth,
            num_cells=a.critic_hidden,
            activation_class=ACTIVATIONS[ACTIVATION],
            **hidden_norm(a.critic_layer_norm, a.critic_hidden),
        )
        self.critic = ValueOperator(CentralValue(critic), in_keys=[OBS, MAP], out_keys=[STATE_VALUE])
        self.loss = ClipPPOLoss(
            actor_network=self.policy,
            critic_network=self.critic,
            clip_epsilon=CLIP_EPSILON,
            entropy_bonus=False,  # the learnt std alone sets the exploration
            normalize_advantage=True,
            normalize_advantage_exclude_dims=(-2,),  # each aircraft's advantages normalised over the batch
            loss_critic_type="l2",
        )
        self.loss.set_keys(
            reward=REWARD,
            action=CORRECTION,
            sample_log_prob=LOG_PROB,
            value=STATE_VALUE,
            done=DONE,
            terminated=TERMINATED,
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=a.gamma, lmbda=GAE_LAMBDA)
        self.actor_params = list(self.loss.actor_network_params.flatten_keys().values())
        self.critic_params = list(self.loss.critic_network_params.flatten_keys().values())
        self.opt_actor = torch.optim.Adam(self.actor_params, lr=a.lr_actor)
        self.opt_critic = torch.optim.Adam(self.critic_params, lr=a.lr_critic)
        self.schedules = linear_schedules((self.opt_actor, self.opt_critic), rl_iterations, a.lr_end_frac)
        self.scale = RewardScaling(loc=0.0, scale=a.reward_scale, in_keys=[("next",) + REWARD])
        self.frames_per_batch = world.batch_size[0] * world.max_steps
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(self.frames_per_batch, device=device),
            sampler=SamplerWithoutReplacement(),
            batch_size=a.batch_size,
        )
        self.keys = [OBS, MAP, CORRECTION, LOG_PROB, "advantage", "value_target"]
        self.env, self.device = env, device

    @property
    def sigma(self) -> float:
        """The exploration's std, in the action's units near the planner's action."""
        scale = self.policy.module[0].module
        return float(scale.log_std.detach().exp()) * scale.residual.authority

    @torch.no_grad()
    def store(self, data: TensorDict) -> None:
        """The iteration's episodes [B, T]: GAE's advantages and value targets on the scaled reward, then the
        buffer holds them alone (on-policy)."""
        data = self.scale(data.clone(False))
        self.loss.value_estimator(
            data, params=self.loss.critic_network_params, target_params=self.loss.target_critic_network_params
        )
        self.buffer.empty()
        self.buffer.extend(data.select(*self.keys).reshape(-1))

    def update(self, actor, actor_step: bool = True) -> dict:
        """One minibatch step of the clipped objective and the critic's fit; actor_step=False fits the critic
        only (the burn-in)."""
        batch = self.buffer.sample()
        out = self.loss(batch)
        actor_loss, critic_loss = out["loss_objective"], out["loss_critic"]
        if self.algo.actor_preact_reg > 0:
            actor_loss = actor_loss + self.algo.actor_preact_reg * preact_penalty(actor, batch)
        if not (torch.isfinite(actor_loss) and torch.isfinite(critic_loss)):
            raise NonFiniteLossError(f"non-finite loss (actor {float(actor_loss)}, critic {float(critic_loss)})")
        ((actor_loss if actor_step else 0.0) + critic_loss).backward()
        self.optimise(actor_step)
        return {
            "loss_actor": float(actor_loss.detach()),
            "loss_critic": float(critic_loss.detach()),
            "q_mean": float(batch.get("value_target").mean()),
        }
