"""Typed schemas of the Hydra config tree (`conf/`), registered in Hydra's ConfigStore.

Each group yaml (`conf/env/*.yaml`, `conf/algo/*.yaml`, ...) extends one of these schemas, so a
misspelt key or a value of the wrong type fails at start, and `validate()` rejects values out of
range with a message naming the field.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from .config import ConfigError, EnvConfig, RewardConfig, WindConfig, _check


@dataclass
class AlgoConfig:
    name: str = "maddpg"
    centralized_critic: bool = True  # Q_i(x, a_1..a_N), Eqs. 18-20; False = IDDPG ablation
    share_actor_params: bool = True  # identical aircraft share one actor (algo=maddpg_paper: one per aircraft)
    share_critic_params: bool = True  # one centralised critic on ego-ordered joint input (paper: one per aircraft)
    # what a centralised critic sees: "cluster" = every aircraft's (o, a) (Eqs. 18-20 as printed);
    # "neighbors" = its own (o, a) and the actions of the k neighbours in its observation
    critic_scope: str = "cluster"
    gamma: float = 0.99  # Table 1
    tau: float = 0.01  # Table 1, Eq. 14
    lr_actor: float = 1e-3  # Table 1
    lr_critic: float = 5e-4  # Table 1
    # both learning rates fall linearly over the run to this fraction of lr_actor / lr_critic (1: constant)
    lr_end_frac: float = 1.0
    buffer_size: int = 500000  # Table 1, transitions (one cluster step each)
    batch_size: int = 256  # Table 1
    updates_per_iter: int = 32  # gradient steps after each collection of one episode per cluster
    actor_hidden: int = 64
    actor_depth: int = 2
    critic_hidden: int = 128
    critic_depth: int = 2
    activation: str = "relu"
    sigma_init: float = 0.3  # exploration std (normalised action), Eq. 13
    sigma_end: float = 0.05
    anneal_frac: float = 0.5  # share of the training frames over which sigma is annealed
    grad_clip: float = 1.0  # max gradient norm, 0 disables
    warmup_episodes: int = 0  # episodes collected before the first update
    # critic-only gradient steps before the actor's first step: the actor then starts from a critic
    # that has seen data (a fresh critic can drive a tanh actor into saturation, where its gradient vanishes)
    actor_warmup_updates: int = 0
    actor_update_every: int = 1  # actor steps on every n-th gradient step only (the critic on all: a delayed policy)
    actor_preact_reg: float = 0.0  # weight of mean(pre-tanh action^2) in the actor loss (0: off)
    actor_residual: bool = False  # actor = tanh(atanh(arc flight-director command) + MLP): see models.Actor
    actor_authority: float = 0.0  # > 0: the learned logit is actor_authority * tanh(MLP), bounded; 0: unbounded

    def validate(self) -> "AlgoConfig":
        p = "algo."
        _check(0 < self.gamma <= 1, p + "gamma", self.gamma, "(0, 1]")
        _check(0 < self.tau <= 1, p + "tau", self.tau, "(0, 1]")
        _check(self.lr_actor > 0, p + "lr_actor", self.lr_actor, "> 0")
        _check(self.lr_critic > 0, p + "lr_critic", self.lr_critic, "> 0")
        _check(0 < self.lr_end_frac <= 1, p + "lr_end_frac", self.lr_end_frac, "(0, 1]")
        _check(self.buffer_size >= 1, p + "buffer_size", self.buffer_size, ">= 1")
        _check(1 <= self.batch_size, p + "batch_size", self.batch_size, ">= 1")
        _check(self.updates_per_iter >= 0, p + "updates_per_iter", self.updates_per_iter, ">= 0")
        for n in ("actor_hidden", "actor_depth", "critic_hidden", "critic_depth"):
            _check(getattr(self, n) >= 1, p + n, getattr(self, n), ">= 1")
        _check(self.critic_scope in ("cluster", "neighbors"), p + "critic_scope", self.critic_scope,
               "one of ['cluster', 'neighbors']")
        _check(self.activation in ("tanh", "relu", "elu", "silu"), p + "activation", self.activation,
               "one of tanh, relu, elu, silu")
        _check(self.sigma_init >= 0 and self.sigma_end >= 0, p + "sigma_init/sigma_end",
               (self.sigma_init, self.sigma_end), ">= 0")
        _check(0 < self.anneal_frac <= 1, p + "anneal_frac", self.anneal_frac, "(0, 1]")
        _check(self.grad_clip >= 0, p + "grad_clip", self.grad_clip, ">= 0")
        _check(self.warmup_episodes >= 0, p + "warmup_episodes", self.warmup_episodes, ">= 0")
        _check(self.actor_authority >= 0, p + "actor_authority", self.actor_authority, ">= 0")
        _check(self.actor_update_every >= 1, p + "actor_update_every", self.actor_update_every, ">= 1")
        _check(self.actor_preact_reg >= 0, p + "actor_preact_reg", self.actor_preact_reg, ">= 0")
        _check(self.actor_warmup_updates >= 0, p + "actor_warmup_updates", self.actor_warmup_updates, ">= 0")
        return self


@dataclass
class LoggerConfig:
    backend: str = "tensorboard"  # tensorboard | csv | wandb (always offline) | none
    project: str = "glider-torchrl"

    def validate(self) -> "LoggerConfig":
        _check(self.backend in ("tensorboard", "csv", "wandb", "none"), "logger.backend", self.backend,
               "one of tensorboard, csv, wandb, none")
        return self


@dataclass
class EvalConfig:
    interval: int = 10  # iterations between deterministic evaluations (0: only at the end)
    rounds: int = 20  # fixed scenarios (one cluster each) of the evaluation during training
    seed: int = 10_000  # seed of those fixed scenarios, distinct from the training seeds

    def validate(self) -> "EvalConfig":
        _check(self.interval >= 0, "eval.interval", self.interval, ">= 0")
        _check(self.rounds >= 1, "eval.rounds", self.rounds, ">= 1")
        return self


@dataclass
class CheckpointConfig:
    interval: int = 5  # iterations between checkpoints (train_state.pt, actors.pt)
    save_buffer: bool = False  # also store the replay buffer in train_state.pt (large)
    # best_actors.pt: the actors of the evaluation (eval.*, scenarios apart from the test's) with the lowest
    # mean miss (km) + best_safety_km x (colliding pairs + aircraft out of the area) per round
    best_safety_km: float = 1.0

    def validate(self) -> "CheckpointConfig":
        _check(self.interval >= 1, "checkpoint.interval", self.interval, ">= 1")
        _check(self.best_safety_km >= 0, "checkpoint.best_safety_km", self.best_safety_km, ">= 0 km")
        return self


@dataclass
class TrainConfig:
    env: EnvConfig = MISSING
    wind: WindConfig = MISSING
    reward: RewardConfig = MISSING
    algo: AlgoConfig = MISSING
    logger: LoggerConfig = MISSING
    agents: int = 12  # shorthand for env.agents
    episodes: int = 3000  # Table 1; one episode = one cluster flown from launch to t_f
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    resume: Optional[str] = None  # run directory to continue
    threads: int = 0  # torch intra-op threads, 0 = torch's default
    progress: bool = True
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)

    def validate(self) -> "TrainConfig":
        _check(self.agents >= 1, "agents", self.agents, "integer >= 1")
        _check(self.episodes >= 1, "episodes", self.episodes, "integer >= 1")
        _check(self.threads >= 0, "threads", self.threads, ">= 0")
        _check(self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"), "device",
               self.device, "auto, cpu, cuda or cuda:N")
        self.env.agents = self.agents
        self.env.neighbors = min(self.env.neighbors, self.agents - 1)  # a small cluster has fewer neighbours
        for part in (self.env, self.wind, self.reward, self.algo, self.logger, self.eval, self.checkpoint):
            part.validate()
        return self


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="env", name="env_schema", node=EnvConfig)
    cs.store(group="wind", name="wind_schema", node=WindConfig)
    cs.store(group="reward", name="reward_schema", node=RewardConfig)
    cs.store(group="algo", name="algo_schema", node=AlgoConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)


def _to_object(cfg: DictConfig):
    """Resolve a Hydra config into its schema's dataclasses."""
    try:
        return OmegaConf.to_object(cfg)
    except Exception as e:  # omegaconf's validation errors already name the key
        raise ConfigError(str(e)) from e


def to_train_config(cfg: DictConfig) -> TrainConfig:
    """Resolve a Hydra config into validated dataclasses; errors name the field."""
    obj = _to_object(cfg)
    if not isinstance(obj, TrainConfig):
        obj = TrainConfig(**obj)
    return obj.validate()


def resolve_device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name!r} is invalid: CUDA is not available here; allowed: auto or cpu")
    return torch.device(name)


CONF_DIR = __import__("pathlib").Path(__file__).resolve().parent.parent / "conf"


def compose(config_name: str = "train", overrides: list[str] | None = None) -> DictConfig:
    """The config tree composed outside a Hydra app (tests, benchmarks, notebooks)."""
    from hydra import compose as _compose, initialize_config_dir

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return _compose(config_name=config_name, overrides=list(overrides or []))


@dataclass
class EvaluateConfig:
    env: EnvConfig = MISSING
    wind: WindConfig = MISSING
    reward: RewardConfig = MISSING
    agents: int = 12  # paper Sec. 5: 12 aircraft
    rounds: int = 100  # paper Sec. 5: 100 test rounds
    seed: int = 2024  # scenarios of the test, distinct from training and in-training evaluation seeds
    policy: str = "learned"  # learned | baseline | both
    checkpoint: Optional[str] = None  # run dir or actors.pt; None: the committed reference model
    report: Optional[str] = None  # JSON report path; default <output dir>/report.json
    figures: bool = True
    trajectories: bool = True
    device: str = "cpu"

    def validate(self) -> "EvaluateConfig":
        _check(self.agents >= 1, "agents", self.agents, "integer >= 1")
        _check(self.rounds >= 1, "rounds", self.rounds, "integer >= 1")
        _check(self.policy in ("learned", "baseline", "both"), "policy", self.policy, "learned, baseline or both")
        self.env.validate(), self.wind.validate(), self.reward.validate()
        return self


def register_evaluate() -> None:
    register()
    ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


def to_evaluate_config(cfg: DictConfig) -> EvaluateConfig:
    return _to_object(cfg).validate()
