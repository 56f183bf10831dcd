"""The MADDPG stage's parts (paper Algorithm 1, lines 10-14), composed from TorchRL's building blocks.

Centralised critics Q_i (`make_critic`), `DDPGLoss` with target actors and target critics (TD(0), Eqs. 15-20),
`SoftUpdate` (Eq. 14), Gaussian exploration (Eq. 13), a `TensorDictReplayBuffer` and the `Collector` that flies
the exploring actors through the training stack. The trainer builds them when the MADDPG stage starts (at once
without a teacher stage; after it otherwise), so the teacher stage builds none of them.
"""

from __future__ import annotations

import math
import warnings

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import RewardScaling
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.objectives.value import TD0Estimator

from ..keys import ACTION, DONE, MAP, MC_RETURN, NEIGHBOR_INDEX, OBS, Q_VALUE, REPLAYED_ACTION, REWARD, TERMINATED
from .models import ACTIVATION, make_critic, reads_neighbors

BUFFER_KEYS = [OBS, ACTION, ("next",) + OBS, ("next",) + REWARD, ("next",) + DONE, ("next",) + TERMINATED]


class NonFiniteLossError(RuntimeError):
    pass


def buffer_keys(algo, map_keys: list) -> list:
    """What a transition holds: the observation, action, reward and flags, the conflict map where the actors read
    it, the Monte-Carlo return where it bounds the critic's target, and, for the neighbour-action critic, which
    aircraft fill each neighbour slot, now and next."""
    return (
        BUFFER_KEYS
        + map_keys
        + ([MC_RETURN] if algo.q_lower_bound else [])
        + (
            [NEIGHBOR_INDEX, ("next",) + NEIGHBOR_INDEX]
            if reads_neighbors(algo.centralized_critic, algo.critic_scope)
            else []
        )
    )


def monte_carlo_return(data: TensorDict, gamma: float) -> torch.Tensor:
    """G_t = sum_k>=t gamma^(k-t) r_k per aircraft, [B, T, N, 1], over full episodes [B, T] (reset_at_each_iter:
    every batch is one whole episode per cluster, so the sum is exact to t_f)."""
    r = data.get(("next",) + REWARD)
    g = torch.zeros_like(r[:, 0])
    out = torch.empty_like(r)
    for t in range(r.shape[1] - 1, -1, -1):
        g = r[:, t] + gamma * g
        out[:, t] = g
    return out


class CalibratedTD0(TD0Estimator):
    """TD(0) whose target is at least the transition's Monte-Carlo return, where the batch carries one (Cal-QL,
    Nakamoto et al. 2023): the return the behaviour policy got is a lower bound of the value of a policy that
    improves on it, so a young critic cannot underrate the clone's actions and unlearn them."""

    def value_estimate(self, tensordict, target_params=None, next_value=None, **kwargs):
        target = super().value_estimate(tensordict, target_params=target_params, next_value=next_value, **kwargs)
        bound = tensordict.get(MC_RETURN, None)
        return target if bound is None else torch.maximum(target, bound.to(target.dtype))


def reward_scaling(algo) -> RewardScaling | None:
    """The replay buffer's transform on every sampled batch: the reward (and the Monte-Carlo return that bounds
    the critic's target) times `algo.reward_scale`, so the critics learn reward_scale x Q, which has the same
    greedy actions; None at 1."""
    if algo.reward_scale == 1.0:
        return None
    keys = [("next",) + REWARD] + ([MC_RETURN] if algo.q_lower_bound else [])
    return RewardScaling(loc=0.0, scale=algo.reward_scale, in_keys=keys, out_keys=keys)


def as_learned(batch: TensorDict, algo) -> TensorDict:
    """A sampled batch as the loss reads it: for `algo.actor_gradient=own` (Eq. 18), the replayed joint action
    beside the one the actors will write, so that each critic sees the others' as replayed."""
    if algo.actor_gradient == "own":
        batch.set(REPLAYED_ACTION, batch.get(ACTION))
    return batch


def preact_penalty(actor, batch: TensorDict) -> torch.Tensor:
    """mean(pre-tanh action^2): keeps the actor's pre-tanh output of order one, where tanh saturates its gradient
    vanishes and a DDPG actor pushed there by a young critic can stay stuck (here because DDPGLoss has no such term).
    For a residual actor, the residual's pre-tanh output."""
    m, obs, cmap = actor.module, batch.get(OBS), batch.get(MAP, None)
    pre = m.preact(obs, cmap) if hasattr(m, "preact") else m.mlp(m.inputs(obs, cmap))
    return pre.pow(2).mean()


def linear_schedules(optimizers, iterations: int, end_frac: float) -> list:
    """Both rates fall linearly from lr at the first iteration to end_frac x lr at the last, one step per
    iteration, and stay there (LambdaLR's closed form: a resumed or repeated run meets the same rates to the bit)."""
    last, span = max(iterations - 1, 0), max(iterations - 1, 1)
    return [
        torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0 - (1.0 - end_frac) * min(i, last) / span)
        for opt in optimizers
    ]


def step_schedules(schedules: list) -> None:
    """After an iteration: the next iteration's learning rates. Within the critic burn-in the actor's optimizer
    has not stepped yet, which torch warns of: its rate follows the iteration all the same."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Detected call of `lr_scheduler.step", category=UserWarning)
        for schedule in schedules:
            schedule.step()


def hard_update(updater: SoftUpdate) -> None:
    """Copy the live parameters into the targets (TorchRL warns "already initialized": the copy is the point)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        updater.init_()


class Stage:
    """What the MADDPG and MAPPO stages share: the collector of one episode per cluster, the optimizers' step, the
    learning-rate schedules and their saved state. A stage sets env, explore, device, frames_per_batch, loss,
    actor_params, critic_params, opt_actor, opt_critic, schedules and algo."""

    collector = None

    def start_collector(self) -> None:
        """reset_at_each_iter: each batch is exactly one episode per cluster, drawn from the env's generator at the
        start of the iteration, so a resumed run draws the same scenarios."""
        self.collector = Collector(
            self.env,
            self.explore,
            frames_per_batch=self.frames_per_batch,
            total_frames=-1,
            device=self.device,
            reset_at_each_iter=True,
            auto_register_policy_transforms=False,
        )

    def optimise(self, actor_step: bool) -> None:
        """After the backward pass: clip both gradients, step the critic and (actor_step) the actor, clear both."""
        if self.algo.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.actor_params, self.algo.grad_clip)
            torch.nn.utils.clip_grad_norm_(self.critic_params, self.algo.grad_clip)
        if actor_step:
            self.opt_actor.step()
        self.opt_critic.step()
        self.opt_actor.zero_grad(set_to_none=True)
        self.opt_critic.zero_grad(set_to_none=True)

    def step_schedules(self) -> None:
        step_schedules(self.schedules)

    def state_dict(self, save_buffer: bool) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "schedules": [s.state_dict() for s in self.schedules],
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.opt_actor.load_state_dict(state["opt_actor"])
        self.opt_critic.load_state_dict(state["opt_critic"])
        for schedule, saved in zip(self.schedules, state["schedules"]):
            schedule.load_state_dict(saved)


class Maddpg(Stage):
    """The critics, the loss, the target updater, both optimizers, the exploration, the buffer and the collector
    of the MADDPG stage, for the actors `actor` flying `env` (the training stack)."""

    def __init__(self, cfg, env, actor, device, rl_iterations: int, keys: list):
        a = self.algo = cfg.algo
        world = env.base_env
        plans = int(env.observation_spec[MAP].shape[-1]) if a.critic_map else 0
        self.critic = make_critic(
            world.obs_dim,
            world.n_agents,
            a.critic_hidden,
            a.critic_depth,
            a.centralized_critic,
            a.share_critic_params,
            ACTIVATION,
            device,
            scope=a.critic_scope,
            neighbors=int(world.cfg.neighbors),
            layer_norm=a.critic_layer_norm,
            map_plans=plans,
        )
        frames_per_batch = world.batch_size[0] * world.max_steps
        # Eq. 13: Gaussian noise on the action, clipped to the action bounds, sigma annealed over the first half
        self.noise = AdditiveGaussianModule(
            spec=env.full_action_spec_unbatched[ACTION],
            sigma_init=a.sigma_init,
            sigma_end=a.sigma_end,
            annealing_num_steps=max(1, int(0.5 * rl_iterations * frames_per_batch)),
            action_key=ACTION,
            device=device,
        )
        # DDPG loss per aircraft with target actors and target critics; TD(0) on per-aircraft terminated
        self.loss = DDPGLoss(
            actor_network=actor, value_network=self.critic, delay_actor=True, delay_value=True, loss_function="l2"
        )
        self.loss.set_keys(state_action_value=Q_VALUE, reward=REWARD, done=DONE, terminated=TERMINATED)
        if a.q_lower_bound:  # TorchRL's value-estimator API takes an estimator of our own
            est = CalibratedTD0(gamma=a.gamma, value_network=self.loss.actor_critic)
            est.set_keys(value=Q_VALUE, reward=REWARD, done=DONE, terminated=TERMINATED)
            self.loss.make_value_estimator(est)
        else:
            self.loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=a.tau)
        hard_update(self.target_updater)  # the target actors start from the actors flown (the clone, or the init)
        # a residual actor's frozen clone gets no gradient: only what trains is optimised
        self.actor_params = [p for p in self.loss.actor_network_params.flatten_keys().values() if p.requires_grad]
        self.critic_params = list(self.loss.value_network_params.flatten_keys().values())
        self.opt_actor = torch.optim.Adam(self.actor_params, lr=a.lr_actor)
        self.opt_critic = torch.optim.Adam(self.critic_params, lr=a.lr_critic)
        self.schedules = linear_schedules((self.opt_actor, self.opt_critic), rl_iterations, a.lr_end_frac)
        self.rl_iterations = rl_iterations
        self.keys = keys
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(a.buffer_size, device=device),
            sampler=RandomSampler(),
            batch_size=a.batch_size,
            transform=reward_scaling(a),
        )
        self.env, self.explore, self.device, self.frames_per_batch = (
            env,
            TensorDictSequential(actor, self.noise),
            device,
            frames_per_batch,
        )

    @property
    def sigma(self) -> float:
        """The exploration's std now (Eq. 13), in the action's units."""
        return float(self.noise.sigma)

    def store(self, data: TensorDict) -> None:
        """One iteration's episodes [B, T] into the buffer, with their Monte-Carlo returns where they bound Q; the
        exploration's std anneals by their frames."""
        self.noise.step(data.numel())
        if self.algo.q_lower_bound:
            data.set(MC_RETURN, monte_carlo_return(data, self.algo.gamma))
        self.buffer.extend(data.select(*self.keys).reshape(-1))

    def update(self, actor, actor_step: bool = True) -> dict:
        """One gradient step of both networks on a sampled batch; actor_step=False fits the critics only."""
        batch = as_learned(self.buffer.sample(), self.algo)
        losses = self.loss(batch)
        actor_loss, critic_loss = losses["loss_actor"], losses["loss_value"]
        if self.algo.actor_preact_reg > 0:
            actor_loss = actor_loss + self.algo.actor_preact_reg * preact_penalty(actor, batch)
        if not (torch.isfinite(actor_loss) and torch.isfinite(critic_loss)):
            raise NonFiniteLossError(f"non-finite loss (actor {float(actor_loss)}, critic {float(critic_loss)})")
        # DDPGLoss detaches the critic in the actor loss and the actors in the critic target,
        # so one backward pass fills the two disjoint parameter sets
        (actor_loss + critic_loss).backward()
        self.optimise(actor_step)
        self.target_updater.step()
        return {
            "loss_actor": float(actor_loss.detach()),
            "loss_critic": float(critic_loss.detach()),
            "q_mean": float(losses["pred_value"].detach().mean()),
        }

    def state_dict(self, save_buffer: bool) -> dict:
        state = super().state_dict(save_buffer) | {"noise": self.noise.state_dict()}
        if save_buffer and len(self.buffer):
            state["buffer"] = self.buffer.storage[: len(self.buffer)].to("cpu").to_dict()  # as stored, unscaled
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.noise.load_state_dict(state["noise"])
        if "buffer" in state:
            self.buffer.extend(
                TensorDict(state["buffer"], batch_size=[state["buffer"][OBS[0]][OBS[1]].shape[0]]).to(self.device)
            )

    @staticmethod
    def iterations(episodes: int, clusters: int) -> int:
        return math.ceil(episodes / clusters)
