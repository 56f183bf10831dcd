"""MADDPG trainer (paper Algorithm 1), composed from TorchRL's building blocks.

One iteration = one episode of every cluster, collected by `Collector` with the exploring actors
(Eq. 13), stored in a `TensorDictReplayBuffer`, followed by `updates_per_iter` gradient steps of
`DDPGLoss` (TD(0) targets from target actors and target critics, Eqs. 15-20) and `SoftUpdate`
(Eq. 14). With a teacher (rl.teacher, `teacher=dagger`), the first iterations are DAgger rounds of the
classical planner instead, and the actor loss gains its Q-filtered cloning term. Read top to bottom:
build -> (resume) -> loop { DAgger round | collect, update; log, evaluate, save }.
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, replace
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from tqdm import tqdm

from ..env.cluster import GliderClusterEnv
from ..env.metrics import rollout_metrics
from ..guidance.conflict_map import MAP
from ..safety.stack import flight_stack, training_stack
from .best import BestActors, selection_score
from .checkpoint import ACTORS_FORMAT, atomic_save, safe_load
from .config import resolve_device
from .logging import log_scalars, make_logger, train_scalars
from .models import (ACTION, NEIGHBOR_INDEX, OBS, Q_VALUE, REPLAYED_ACTION, actor_spec_dict, init_last_layer,
                     make_actor, make_critic, reads_neighbors)
from .teacher import Teacher
from .progress import ProgressFile

STATE_FORMAT = "glider-torchrl/train_state/v1"
BUFFER_KEYS = [OBS, ACTION, ("next",) + OBS, ("next", "agents", "reward"), ("next", "agents", "done"),
               ("next", "agents", "terminated")]


class NonFiniteLossError(RuntimeError):
    pass


def make_envs(cfg, device):
    """The training env (the geofence and its override cost around the world), the evaluation env (the flight
    stack: planner switch, then geofence) on fixed scenarios of their own seed, and, where the switch flies,
    the same scenarios with the actors alone behind the geofence (what the actors keep apart themselves)."""
    scn = cfg.env.scenario()
    onboard = cfg.env.onboard()
    train_scn = replace(scn, clusters=max(1, min(scn.clusters, cfg.episodes)))  # no more clusters than episodes asked for
    train = training_stack(GliderClusterEnv(train_scn, cfg.wind, cfg.reward, device=device, seed=cfg.seed,
                                            datalink=onboard.conflict_map), onboard)

    def fixed_scenarios(datalink: bool) -> GliderClusterEnv:
        return GliderClusterEnv(replace(scn, clusters=cfg.eval.rounds), cfg.wind, cfg.reward, device=device,
                                seed=cfg.eval.seed, datalink=datalink)

    evaluation = flight_stack(fixed_scenarios(onboard.datalink), onboard)
    alone_onboard = replace(onboard, shield_switch_m=0.0)
    alone = flight_stack(fixed_scenarios(alone_onboard.datalink), alone_onboard) if onboard.switch else None
    return train, evaluation, alone


@torch.no_grad()
def evaluate_actors(actor, eval_env, alone_env, steps: int, seed: int, hit_km: float) -> dict:
    """The deterministic actors on the fixed evaluation scenarios of `seed`, in the default flight; where the
    planner switch flies, also the share of aircraft it flew and the actors' own figures with the geofence alone
    (alone_env)."""
    out = {}
    for suffix, env in (("", eval_env), ("_no_switch", alone_env)):
        if env is None:
            continue
        env.set_seed(seed)  # the same fixed scenarios every time
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(steps, actor, break_when_any_done=False)
        m = rollout_metrics(td, hit_km)
        if not suffix:
            out.update(m)
            if ("next", "agents", "switched") in td.keys(True):
                out["switch_share"] = float(td["next", "agents", "switched"][:, -1].float().mean())
        else:
            out.update({f"{k}{suffix}": m[k] for k in ("mean_miss_km", "hit_rate", "collisions", "out_of_area")})
    return out


def as_learned(batch: TensorDict, algo) -> TensorDict:
    """A sampled batch as the loss reads it: the reward times `algo.reward_scale` (the critics learn
    reward_scale x Q, which has the same greedy actions), and, for `algo.actor_gradient=own` (Eq. 18), the
    replayed joint action beside the one the actors will write, so that each critic sees the others' as replayed."""
    if algo.reward_scale != 1.0:
        batch.set(("next", "agents", "reward"), batch.get(("next", "agents", "reward")) * algo.reward_scale)
    if algo.actor_gradient == "own":
        batch.set(REPLAYED_ACTION, batch.get(ACTION))
    return batch


def preact_penalty(actor, batch: TensorDict) -> torch.Tensor:
    """mean(pre-tanh action^2): keeps the actor's pre-tanh output of order one, where tanh saturates its gradient
    vanishes and a DDPG actor pushed there by a young critic can stay stuck (here because DDPGLoss has no such term)."""
    return actor.module.mlp(actor.module.inputs(batch.get(OBS), batch.get(MAP, None))).pow(2).mean()


def hard_update(updater: SoftUpdate) -> None:
    """Copy the live parameters into the targets (TorchRL warns "already initialized": the copy is the point)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        updater.init_()


class Trainer:
    def __init__(self, cfg, run_dir: Path):
        """cfg: a validated glider_torchrl.config.TrainConfig."""
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.device = resolve_device(cfg.device)
        torch.manual_seed(cfg.seed)
        a = cfg.algo
        self.env, self.eval_env, self.alone_env = make_envs(cfg, self.device)
        world = self.env.base_env
        n, obs_dim = world.n_agents, world.obs_dim
        self.steps = world.max_steps
        self.clusters = world.batch_size[0]
        # the teacher's DAgger rounds are the first iterations, then one MADDPG iteration per `clusters` episodes
        self.teacher_iters = cfg.teacher.rounds + 1 if cfg.teacher.active else 0
        self.rl_iterations = math.ceil(cfg.episodes / self.clusters)
        self.iterations = self.teacher_iters + self.rl_iterations
        frames_per_batch = self.clusters * self.steps
        self.map_keys = [MAP, ("next",) + MAP] if MAP in self.env.observation_spec.keys(True) else []
        plans = int(self.env.observation_spec[MAP].shape[-1]) if self.map_keys else 0

        # actors mu_i(o_i) (with the conflict map, where the aircraft compute it) and critics Q_i(x, a_1..a_N)
        self.actor_spec = actor_spec_dict(obs_dim, n, a.actor_hidden, a.actor_depth, a.share_actor_params, a.activation,
                                          map_plans=plans, input_norm=cfg.teacher.active,
                                          layer_norm=a.actor_layer_norm)
        self.actor = make_actor(self.actor_spec, self.device)
        if a.actor_last_init > 0:
            init_last_layer(self.actor.module.mlp, a.actor_last_init)
        self.critic = make_critic(obs_dim, n, a.critic_hidden, a.critic_depth, a.centralized_critic,
                                  a.share_critic_params, a.activation, self.device, scope=a.critic_scope,
                                  neighbors=int(world.cfg.neighbors), layer_norm=a.critic_layer_norm)
        # Eq. 13: Gaussian noise on the action, clipped to the action bounds, sigma annealed
        self.noise = AdditiveGaussianModule(
            spec=self.env.full_action_spec_unbatched[ACTION], sigma_init=a.sigma_init, sigma_end=a.sigma_end,
            annealing_num_steps=max(1, int(a.anneal_frac * self.rl_iterations * frames_per_batch)),
            action_key=ACTION, device=self.device)
        self.explore = TensorDictSequential(self.actor, self.noise)

        # DDPG loss per aircraft with target actors and target critics; TD(0) on per-aircraft terminated
        self.loss = DDPGLoss(actor_network=self.actor, value_network=self.critic, delay_actor=True,
                             delay_value=True, loss_function="l2")
        self.loss.set_keys(state_action_value=Q_VALUE, reward=("agents", "reward"), done=("agents", "done"),
                           terminated=("agents", "terminated"))
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=a.tau)
        self.actor_params = list(self.loss.actor_network_params.flatten_keys().values())
        self.critic_params = list(self.loss.value_network_params.flatten_keys().values())
        self.opt_actor = torch.optim.Adam(self.actor_params, lr=a.lr_actor)
        self.opt_critic = torch.optim.Adam(self.critic_params, lr=a.lr_critic)

        # the neighbour-action critic also reads which aircraft fill each neighbour slot, now and next
        self.buffer_keys = BUFFER_KEYS + self.map_keys + (
            [NEIGHBOR_INDEX, ("next",) + NEIGHBOR_INDEX] if reads_neighbors(a.centralized_critic, a.critic_scope) else [])
        self.teacher = Teacher(cfg.teacher, cfg, self.device, a.batch_size) if cfg.teacher.active else None
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(a.buffer_size, device=self.device), sampler=RandomSampler(),
            batch_size=a.batch_size)
        self.counters = {"iteration": 0, "frames": 0, "episodes": 0, "updates": 0, "wall_time": 0.0}
        self.last_eval: dict | None = None
        self.best = BestActors(self.run_dir / "best_actors.pt", cfg.checkpoint.best_safety_km)
        self.progress = ProgressFile(self.run_dir / "progress.csv")
        if cfg.resume:
            self._load_state(self.run_dir / "train_state.pt")
        # reset_at_each_iter: each batch is exactly one episode per cluster, drawn from the env's
        # generator at the start of the iteration, so a resumed run draws the same scenarios.
        self.collector = Collector(self.env, self.explore, frames_per_batch=frames_per_batch, total_frames=-1,
                                   device=self.device, reset_at_each_iter=True,
                                   auto_register_policy_transforms=False)
        if cfg.resume:  # after the collector's first reset, so the next iteration draws what it would have
            world.rng.set_state(self._rng_states["env"])
            torch.set_rng_state(self._rng_states["torch"])
        self.logger = make_logger(cfg.logger, self.run_dir)

    # ------------------------------------------------------------------ one update (Algorithm 1, lines 10-14)
    def update(self) -> dict:
        batch = as_learned(self.buffer.sample(), self.cfg.algo)
        losses = self.loss(batch)
        actor_loss, critic_loss = losses["loss_actor"], losses["loss_value"]
        if self.cfg.algo.actor_preact_reg > 0:
            actor_loss = actor_loss + self.cfg.algo.actor_preact_reg * preact_penalty(self.actor, batch)
        extra = {}
        if self.teacher is not None and self.cfg.teacher.bc_weight > 0:
            actor_loss, extra["loss_bc"] = self.teacher.actor_loss(actor_loss, losses, self.actor, self.critic, Q_VALUE)
        if not (torch.isfinite(actor_loss) and torch.isfinite(critic_loss)):
            raise NonFiniteLossError(
                f"non-finite loss at update {self.counters['updates']} (actor {float(actor_loss)}, critic "
                f"{float(critic_loss)}); stopping. The last good checkpoint in {self.run_dir} is kept.")
        # DDPGLoss detaches the critic in the actor loss and the actors in the critic target,
        # so one backward pass fills the two disjoint parameter sets
        (actor_loss + critic_loss).backward()
        if self.cfg.algo.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.actor_params, self.cfg.algo.grad_clip)
            torch.nn.utils.clip_grad_norm_(self.critic_params, self.cfg.algo.grad_clip)
        if not self._critic_only():
            self.opt_actor.step()
        self.opt_critic.step()
        self.opt_actor.zero_grad(set_to_none=True)
        self.opt_critic.zero_grad(set_to_none=True)
        self.target_updater.step()
        self.counters["updates"] += 1
        return {"loss_actor": float(actor_loss.detach()), "loss_critic": float(critic_loss.detach()), **extra}

    def _critic_only(self) -> bool:
        """Within the teacher's critic warm-up: the MADDPG episodes so far fit the critics only."""
        rl_episodes = (self.counters["iteration"] - self.teacher_iters) * self.clusters
        return self.teacher is not None and rl_episodes <= self.cfg.teacher.critic_warmup_episodes

    def _set_learning_rates(self) -> None:
        """Linear decay from lr to lr_end_frac * lr over the iterations; computed from the iteration
        counter alone, so a resumed run continues on the same schedule."""
        a = self.cfg.algo
        k = self.counters["iteration"] - self.teacher_iters  # the MADDPG iteration, from 1
        frac = 1.0 - (1.0 - a.lr_end_frac) * (k - 1) / max(self.rl_iterations - 1, 1)
        for opt, lr in ((self.opt_actor, a.lr_actor), (self.opt_critic, a.lr_critic)):
            for group in opt.param_groups:
                group["lr"] = lr * frac

    def evaluate(self) -> dict:
        return evaluate_actors(self.actor, self.eval_env, self.alone_env, self.steps, self.cfg.eval.seed,
                               self.cfg.reward.hit_km)

    # ------------------------------------------------------------------ the loop
    def train(self) -> dict:
        cfg, c = self.cfg, self.counters
        warmup_iters = math.ceil(cfg.algo.warmup_episodes / self.clusters)
        bar = tqdm(total=self.iterations, initial=c["iteration"], disable=not cfg.progress, unit="it",
                   desc="train", dynamic_ncols=True)
        data_iter = iter(self.collector)
        try:
            while c["iteration"] < self.iterations:
                if c["iteration"] < self.teacher_iters:
                    self.dagger_round(bar)
                    continue
                t0 = time.perf_counter()
                data = next(data_iter)  # [clusters, steps]: one full episode per cluster
                t_collect = time.perf_counter() - t0
                self.noise.step(data.numel())
                self.buffer.extend(data.select(*self.buffer_keys).reshape(-1))
                c["frames"] += data.numel()
                c["episodes"] += self.clusters
                c["iteration"] += 1
                t1 = time.perf_counter()
                losses = []
                if c["iteration"] > warmup_iters and len(self.buffer) >= cfg.algo.batch_size:
                    self._set_learning_rates()
                    losses = [self.update() for _ in range(cfg.algo.updates_per_iter)]
                self.collector.update_policy_weights_()
                t_update = time.perf_counter() - t1
                c["wall_time"] += time.perf_counter() - t0
                scalars = train_scalars(data, losses, t_collect, t_update, cfg.reward.hit_km, float(self.noise.sigma), c)
                if cfg.eval.interval and c["iteration"] % cfg.eval.interval == 0:
                    self.last_eval = self.evaluate()
                    scalars.update({f"eval/{k}": v for k, v in self.last_eval.items() if isinstance(v, (int, float))})
                    self.best.offer(self.last_eval, self.actors_payload(), c["episodes"])
                self._log(scalars, bar)
        finally:
            bar.close()
            self.collector.shutdown()
        final = self.evaluate()
        final.update(episodes=c["episodes"], frames=c["frames"], updates=c["updates"], wall_time_s=c["wall_time"],
                     best_score=None if math.isinf(self.best.score) else self.best.score,
                     best_episodes=self.best.episodes,
                     final_score=selection_score(final, self.cfg.checkpoint.best_safety_km))
        (self.run_dir / "final.json").write_text(json.dumps(final, indent=2))
        log_scalars(self.logger, {f"final/{k}": v for k, v in final.items()}, c["episodes"])
        return final

    def dagger_round(self, bar) -> None:
        """One DAgger round (rl.teacher): the teacher (round 0) or the actors fly, the teacher labels, the actors
        are fitted to the aggregate; then the periodic evaluation, every round."""
        c, t0, k = self.counters, time.perf_counter(), self.counters["iteration"]
        data, mse, t_collect = self.teacher.round(k, self.actor, self.actor_params)
        hard_update(self.target_updater)  # MADDPG's target actors start from the clone, not its initialisation
        self.collector.update_policy_weights_()
        c["episodes"] += data.shape[0]
        c["iteration"] += 1
        c["wall_time"] += time.perf_counter() - t0
        scalars = train_scalars(data, [], t_collect, time.perf_counter() - t0 - t_collect, self.cfg.reward.hit_km,
                                float(self.noise.sigma), c)
        scalars.update({"loss/bc_mse": mse, "train/teacher_flies": float(k == 0), **self.teacher.timing})
        self.last_eval = self.evaluate()
        scalars.update({f"eval/{key}": v for key, v in self.last_eval.items() if isinstance(v, (int, float))})
        if k > 0:  # round 0's actors have not flown yet
            self.best.offer(self.last_eval, self.actors_payload(), c["episodes"])
        self._log(scalars, bar, save=True)

    def _log(self, scalars: dict, bar, save: bool = False) -> None:
        c = self.counters
        log_scalars(self.logger, scalars, c["episodes"])
        self.progress.append({"iteration": c["iteration"], "episodes": c["episodes"],
                              "wall_time_s": c["wall_time"], **scalars})
        bar.set_postfix(miss_km=f"{scalars['train/mean_miss_km']:.2f}", hit=f"{scalars['train/hit_rate']:.3f}",
                        eval_miss=f"{self.last_eval['mean_miss_km']:.2f}" if self.last_eval else "-")
        bar.update(1)
        if save or c["iteration"] % self.cfg.checkpoint.interval == 0 or c["iteration"] == self.iterations:
            self.save()

    # ------------------------------------------------------------------ checkpoints
    def actors_payload(self) -> dict:
        return {"format": ACTORS_FORMAT, "actor": dict(self.actor_spec),
                "state_dict": {k: v.detach().cpu() for k, v in self.actor.state_dict().items()},
                "layout": self.env.base_env.layout.to_list(),
                "layout_signature": self.env.base_env.layout.signature(),
                "env": asdict(self.cfg.env),  # the scenario and the onboard layers it flies with
                "wind": asdict(self.cfg.wind),
                "reward": asdict(self.cfg.reward), "algo": self.cfg.algo.name,
                "episodes": self.counters["episodes"], "seed": self.cfg.seed}

    def save(self) -> None:
        state = {"format": STATE_FORMAT, "loss": self.loss.state_dict(), "opt_actor": self.opt_actor.state_dict(),
                 "opt_critic": self.opt_critic.state_dict(), "noise": self.noise.state_dict(),
                 "counters": dict(self.counters) | {"best_score": self.best.score, "best_episodes": self.best.episodes},
                 "rng_torch": torch.get_rng_state(),
                 "rng_env": self.env.base_env.rng.get_state()}
        if self.teacher is not None:  # the DAgger rounds' scenarios continue where they stopped
            state["rng_teacher_env"] = self.teacher.rng_states()
        if torch.cuda.is_available():
            state["rng_cuda"] = torch.cuda.get_rng_state_all()
        if self.cfg.checkpoint.save_buffer and len(self.buffer):
            state["buffer"] = self.buffer[:].to("cpu").to_dict()
        if self.teacher is not None and len(self.teacher.demos):  # the aggregate: the cloning term reads it
            state["demos"] = self.teacher.demos[:].to("cpu").to_dict()
        atomic_save(state, self.run_dir / "train_state.pt")
        atomic_save(self.actors_payload(), self.run_dir / "actors.pt")

    def _load_state(self, path: Path) -> None:
        state = safe_load(path, map_location=self.device)
        if state.get("format") != STATE_FORMAT:
            raise RuntimeError(f"{path} is not a train_state.pt of this project (format {state.get('format')!r})")
        self.loss.load_state_dict(state["loss"])
        self.opt_actor.load_state_dict(state["opt_actor"])
        self.opt_critic.load_state_dict(state["opt_critic"])
        self.noise.load_state_dict(state["noise"])
        self.counters.update(state["counters"])
        # the best actors so far (counters of earlier versions kept them as best_score / best_episodes)
        self.best.score = self.counters.pop("best_score", math.inf)
        self.best.episodes = self.counters.pop("best_episodes", None)
        if "rng_cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        self._rng_states = {"torch": state["rng_torch"].cpu(), "env": state["rng_env"].cpu()}
        if self.teacher is not None and "rng_teacher_env" in state:  # a tensor: the run's size only (earlier files)
            rng = state["rng_teacher_env"]
            self.teacher.set_rng_states(rng if isinstance(rng, dict) else {str(self.teacher.n_train): rng})
        for key, buffer in (("buffer", self.buffer), ("demos", self.teacher.demos if self.teacher else None)):
            if key in state and buffer is not None:
                buffer.extend(TensorDict(state[key], batch_size=[state[key][OBS[0]][OBS[1]].shape[0]]).to(self.device))
        self.progress.truncate(self.counters["iteration"])  # drop rows logged after the checkpoint
