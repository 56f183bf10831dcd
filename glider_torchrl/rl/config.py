"""Typed configuration of the learner: MADDPG's constants, the run's evaluations, checkpoints and logger.

The defaults are the project's recipe, `python train.py` (a correction of the planner, trained by MADDPG);
`algo=maddpg_paper` and `algo=iddpg` (conf/algo/) hold only what they change, and the other recipes are presets
(conf/experiment/). Each default carries its reason (docs/results.md has the evidence).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from ..checks import check
from ..guidance.gains import BASELINE_NAMES


@dataclass
class AlgoConfig:
    name: str = "maddpg"
    centralized_critic: bool = True  # Q_i(x, a_1..a_N), Eqs. 18-20; False = the IDDPG ablation
    share_actor_params: bool = True  # identical aircraft: one actor network, run per aircraft on its own observation
    share_critic_params: bool = True  # one centralised critic shared by the aircraft: 12x the data per weight
    # what a centralised critic sees: "neighbors" = its own (o, a) and the actions of the k neighbours in its
    # observation (learns in 1/3 of the episodes of the whole-cluster input); "cluster" = Eqs. 18-20 as printed;
    # "cluster_local" = the whole cluster plus a local stream on the "neighbors" input (models.TwoStream)
    critic_scope: str = "neighbors"
    # what drives actor i (Eq. 18): "own" = its own critic Q_i at a_i = mu_i(o_i), the others' actions as replayed
    # (the paper); "team" = DDPGLoss's default, every critic's value with every action the actors' current one
    actor_gradient: str = "own"
    gamma: float = 0.99  # Table 1
    tau: float = 0.01  # Table 1, Eq. 14
    # Table 1: 1e-3; a slow actor: faster, the critic's noisy action gradient moves the body away from the planner
    lr_actor: float = 3e-5
    lr_critic: float = 5e-4  # Table 1
    lr_end_frac: float = 0.1  # both rates fall linearly to this fraction over the run (1: constant, Table 1)
    buffer_size: int = 500000  # Table 1, transitions (one cluster step each)
    batch_size: int = 256  # Table 1
    updates_per_iter: int = 64  # gradient steps after each iteration (32 episodes, 1600 transitions)
    actor_hidden: int = 128  # the correction, 2 x 128
    actor_depth: int = 2
    critic_hidden: int = 256
    critic_depth: int = 2
    sigma_init: float = 0.1  # exploration std (normalised action), Eq. 13: on the scale of the correction's authority
    sigma_end: float = 0.02
    grad_clip: float = 1.0  # max gradient norm, 0 disables
    # weight of mean(pre-tanh action^2) in the actor loss (DDPGLoss has no such term): the correction is pulled to
    # zero, so it moves off the planner only for a clear gain (from scratch, 0.02 keeps tanh out of saturation)
    actor_preact_reg: float = 1.0
    actor_layer_norm: bool = False  # a LayerNorm after each hidden layer of the actor
    # a LayerNorm after each hidden layer of the critic: against a cold critic's extrapolation (RLPD, DAWN)
    critic_layer_norm: bool = True
    reward_scale: float = 0.1  # the critics' targets use reward_scale x r (Eq. 8): Q of order 5, which Adam moves
    actor_last_init: float = 0.0  # > 0: the actor's output layer drawn from U(-x, x); 0: PyTorch's default
    # the correction of the planner moves its action by at most this share of [-1, 1] (models.PlannerResidual): room
    # for the reward to trade; after a teacher stage, the residual on the frozen clone (models.ResidualActor);
    # 0 (from scratch, or a clone fine-tuned whole): none
    residual_authority: float = 0.3
    # the neighbour-action critic also reads its aircraft's conflict map, what the actor reads, the planner's action
    # included (needs onboard.conflict_map)
    critic_map: bool = True
    # Cal-QL: the critic's TD(0) target is at least the Monte-Carlo return of the episode flown (rl.maddpg), so it
    # is warm when the actor moves
    q_lower_bound: bool = True

    def validate(self) -> "AlgoConfig":
        p = "algo."
        check(0 < self.gamma <= 1, p + "gamma", self.gamma, "(0, 1]")
        check(0 < self.tau <= 1, p + "tau", self.tau, "(0, 1]")
        check(self.lr_actor > 0, p + "lr_actor", self.lr_actor, "> 0")
        check(self.lr_critic > 0, p + "lr_critic", self.lr_critic, "> 0")
        check(0 < self.lr_end_frac <= 1, p + "lr_end_frac", self.lr_end_frac, "(0, 1]")
        check(self.buffer_size >= 1, p + "buffer_size", self.buffer_size, ">= 1")
        check(1 <= self.batch_size, p + "batch_size", self.batch_size, ">= 1")
        check(self.updates_per_iter >= 0, p + "updates_per_iter", self.updates_per_iter, ">= 0")
        for n in ("actor_hidden", "actor_depth", "critic_hidden", "critic_depth"):
            check(getattr(self, n) >= 1, p + n, getattr(self, n), ">= 1")
        check(
            self.critic_scope in ("cluster", "neighbors", "cluster_local"),
            p + "critic_scope",
            self.critic_scope,
            "one of ['cluster', 'neighbors', 'cluster_local']",
        )
        check(
            self.actor_gradient in ("own", "team"), p + "actor_gradient", self.actor_gradient, "one of ['own', 'team']"
        )
        check(
            self.sigma_init >= 0 and self.sigma_end >= 0,
            p + "sigma_init/sigma_end",
            (self.sigma_init, self.sigma_end),
            ">= 0",
        )
        check(self.grad_clip >= 0, p + "grad_clip", self.grad_clip, ">= 0")
        check(self.reward_scale > 0, p + "reward_scale", self.reward_scale, "> 0")
        check(self.actor_last_init >= 0, p + "actor_last_init", self.actor_last_init, ">= 0")
        check(self.actor_preact_reg >= 0, p + "actor_preact_reg", self.actor_preact_reg, ">= 0")
        check(
            0 <= self.residual_authority <= 1,
            p + "residual_authority",
            self.residual_authority,
            "[0, 1] (a share of the normalised action range; 0: no residual)",
        )
        check(
            not self.critic_map or not self.centralized_critic or self.critic_scope == "neighbors",
            p + "critic_map",
            self.critic_map,
            "false for a centralised critic unless critic_scope=neighbors "
            "(its own aircraft's map beside the whole cluster is not built)",
        )
        return self


@dataclass
class TeacherConfig:
    """The `teacher` group: `teacher=planner` (the recipe: MADDPG trains a correction of the planner flown onboard),
    `teacher=dagger` (the actors imitate the planner first: experiment=two_stage, experiment=dense) or
    `teacher=none` (MADDPG on the actors' own weights: experiment=scratch, experiment=paper)."""

    name: str = "planner"  # planner | dagger | none
    baseline: str = "planner"  # the teacher: the strongest classical planner (guidance.gains.BASELINES)
    rounds: int = 4  # DAgger rounds on the actors' own states after the teacher's round
    clusters: int = 128  # clusters flown per round: 6400 labelled decisions of 12 aircraft
    epochs: int = 20  # passes over the aggregate after each round
    lr: float = 1e-3  # Adam, cloning; x 0.6 after each round (the aggregate grows, the fit settles)
    batch: int = 128  # cluster decisions per cloning step (1536 aircraft samples at 12 aircraft)
    # MADDPG episodes after the teacher whose updates fit the critics only: a young critic's gradient would undo
    # the clone (the critic burn-in)
    critic_warmup_episodes: int = 320
    # cluster sizes a DAgger round is flown at, one drawn per round (seeded); [] flies the run's `agents`. The
    # clusters per round scale by agents / N, so each round labels as many aircraft decisions
    agents: list = field(default_factory=list)
    # an actors.pt (or run dir) of a teacher stage already trained, for this run's aircraft and map: its clone
    # starts the MADDPG stage and no DAgger round is flown (e.g. one clone under several reward weights)
    clone: Optional[str] = None
    # DART (Laskey et al. 2017): every round's pilot flies its action plus white noise of this std (normalised action)
    # at each decision, and the teacher labels the states so reached: the clone learns to recover from departures
    noise: float = 0.2

    def validate(self) -> "TeacherConfig":
        p = "teacher."
        check(self.name in ("planner", "dagger", "none"), p + "name", self.name, "planner, dagger or none")
        check(self.baseline in BASELINE_NAMES, p + "baseline", self.baseline, " or ".join(BASELINE_NAMES))
        check(self.rounds >= 0, p + "rounds", self.rounds, ">= 0")
        check(self.clusters >= 1, p + "clusters", self.clusters, ">= 1")
        check(self.epochs >= 1, p + "epochs", self.epochs, ">= 1")
        check(self.lr > 0, p + "lr", self.lr, "> 0")
        check(0 <= self.noise <= 1, p + "noise", self.noise, "[0, 1] (std, normalised action)")
        check(self.batch >= 1, p + "batch", self.batch, ">= 1")
        check(self.critic_warmup_episodes >= 0, p + "critic_warmup_episodes", self.critic_warmup_episodes, ">= 0")
        check(
            all(int(n) >= 2 for n in self.agents),
            p + "agents",
            list(self.agents),
            "a list of cluster sizes >= 2 (empty: the run's agents)",
        )
        return self

    @property
    def active(self) -> bool:
        """The MADDPG stage starts from the planner's figures (its critics burnt in first)."""
        return self.name != "none"

    @property
    def corrects(self) -> bool:
        """The actors are the planner's own action plus a correction (models.PlannerResidual)."""
        return self.name == "planner"

    @property
    def imitates(self) -> bool:
        """A teacher stage fits the actors to the planner (DAgger) before the MADDPG stage."""
        return self.name == "dagger"


@dataclass
class LoggerConfig:
    backend: str = "tensorboard"  # tensorboard | csv | wandb (always offline) | none
    project: str = "glider-torchrl"

    def validate(self) -> "LoggerConfig":
        check(
            self.backend in ("tensorboard", "csv", "wandb", "none"),
            "logger.backend",
            self.backend,
            "one of tensorboard, csv, wandb, none",
        )
        return self


@dataclass
class EvalConfig:
    interval: int = 2  # iterations between deterministic evaluations (0: only at the end): a point every minute
    rounds: int = 20  # fixed scenarios (one cluster each) of the evaluation during training
    seed: int = 10_000  # seed of those fixed scenarios, distinct from the training and test seeds

    def validate(self) -> "EvalConfig":
        check(self.interval >= 0, "eval.interval", self.interval, ">= 0")
        check(self.rounds >= 1, "eval.rounds", self.rounds, ">= 1")
        return self


@dataclass
class CheckpointConfig:
    interval: int = 5  # iterations between checkpoints (train_state.pt, actors.pt)
    save_buffer: bool = False  # also store the replay buffer in train_state.pt (large)
    # best_actors.pt: the periodic evaluation's actors with the lowest mean miss (km) + best_safety_km x
    # (colliding pairs + aircraft out of the area) per round
    best_safety_km: float = 1.0

    def validate(self) -> "CheckpointConfig":
        check(self.interval >= 1, "checkpoint.interval", self.interval, ">= 1")
        check(self.best_safety_km >= 0, "checkpoint.best_safety_km", self.best_safety_km, ">= 0 km")
        return self


def resolve_device(name: str):
    import torch

    from ..checks import ConfigError

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name!r} is invalid: CUDA is not available here; allowed: auto or cpu")
    return torch.device(name)
