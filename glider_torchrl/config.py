"""The typed schema of the Hydra config tree (`conf/`): every default is written once, in a dataclass.

Each group yaml (`conf/env/*.yaml`, `conf/algo/*.yaml`, ...) extends one of these schemas and holds only what
that choice changes, so `python train.py --cfg job` shows what the code runs with; a misspelt key or a value
of the wrong type fails at start, and `validate()` rejects values out of range, naming the field.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import II, MISSING, DictConfig, OmegaConf

from .checks import ConfigError, check, from_mapping
from .env.parts import loss_event
from .env.reward import RewardConfig
from .guidance.gains import BASELINE_NAMES
from .onboard.stack import OnboardConfig
from .removed import REMOVED, RENAMED
from .rl.config import AlgoConfig, CheckpointConfig, EvalConfig, LoggerConfig, TeacherConfig
from .sim.config import PAPER_AGENTS, ScenarioConfig, WindConfig

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


@dataclass
class EnvConfig(ScenarioConfig):
    """The `env` group: the scenario, read by the env (the onboard layers around it are the `onboard` node)."""

    def scenario(self) -> ScenarioConfig:
        return from_mapping(ScenarioConfig, self, ignore_unknown=True)


@dataclass
class TrainConfig:
    env: EnvConfig = MISSING
    wind: WindConfig = MISSING
    reward: RewardConfig = MISSING
    algo: AlgoConfig = MISSING
    logger: LoggerConfig = MISSING
    teacher: TeacherConfig = MISSING
    # the correction reads the planner's conflict map and its own action in it (its base), in the terms of the
    # planner it corrects
    onboard: OnboardConfig = field(
        default_factory=lambda: OnboardConfig(
            conflict_map=True, planner_choice=True, map_baseline=II("teacher.baseline")
        )
    )
    agents: int = PAPER_AGENTS  # aircraft per cluster; env.agents follows it
    # episodes in all (one cluster flown from launch to t_f each), a teacher's rounds included: 40 iterations, the
    # run within 10 minutes on 2 CPU cores (Table 1 says 3000)
    episodes: int = 1280
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    resume: Optional[str] = None  # run directory to continue
    threads: int = 0  # torch intra-op threads, 0 = torch's default
    progress: bool = True  # a progress bar on stderr
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)

    def validate(self) -> "TrainConfig":
        check(
            self.episodes >= (0 if self.teacher.imitates else 1),
            "episodes",
            self.episodes,
            "integer >= 0 with teacher=dagger (experiment=two_stage, dense), >= 1 otherwise",
        )
        if self.teacher.imitates and list(self.teacher.agents):
            # mixed sizes keep per-aircraft demonstrations: the fine-tuning's critic reads whole clusters of `agents`
            check(self.episodes == 0, "episodes", self.episodes, "0 with teacher.agents (mixed cluster sizes)")
            check(
                self.algo.share_actor_params,
                "algo.share_actor_params",
                self.algo.share_actor_params,
                "true with teacher.agents (one shared actor flies every size)",
            )
        check(self.threads >= 0, "threads", self.threads, ">= 0")
        check(
            self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"),
            "device",
            self.device,
            "auto, cpu, cuda or cuda:N",
        )
        if self.teacher.corrects:
            check(
                self.onboard.planner_choice,
                "onboard.planner_choice",
                self.onboard.planner_choice,
                "true with teacher=planner (its actors correct the planner's action, carried in the map)",
            )
            check(
                self.algo.residual_authority > 0,
                "algo.residual_authority",
                self.algo.residual_authority,
                "(0, 1] with teacher=planner (the correction's bound)",
            )
        check(
            self.algo.name != "mappo" or self.teacher.corrects,
            "algo",
            self.algo.name,
            "mappo with teacher=planner only (it trains the correction of the planner)",
        )
        for part in (
            self.env,
            self.onboard,
            self.wind,
            self.reward,
            self.algo,
            self.logger,
            self.teacher,
            self.eval,
            self.checkpoint,
        ):
            part.validate()
        return self


@dataclass
class FlightEvents:
    """What happens to the cluster during the evaluation's flights (`events.*` of evaluate.py)."""

    # "k@t_s": k aircraft of each cluster (drawn per round, the same for every policy) are lost at t_s seconds;
    # None: none. Under env.assignment=dynamic the survivors reallocate; under launch the lost targets stay uncovered
    lose_aircraft: Optional[str] = None

    def loss(self, agents: int, t_f: float):
        """(k, t_s) or None; an unreadable or out-of-range value names the field and its range (the range is
        the env's, env.parts.loss_event)."""
        if self.lose_aircraft in (None, ""):
            return None
        k, _, t = str(self.lose_aircraft).partition("@")
        try:
            k, t = int(k), float(t)
        except ValueError:
            raise ConfigError(
                f"events.lose_aircraft={self.lose_aircraft!r} is invalid: allowed range is k@t_s with "
                f"1 <= k < agents={agents} aircraft and 0 <= t_s < t_f={t_f:g} s, e.g. 1@30"
            ) from None
        return loss_event((k, t), agents, t_f)


@dataclass
class EvaluateConfig:
    env: EnvConfig = MISSING
    wind: WindConfig = MISSING
    reward: RewardConfig = MISSING
    onboard: OnboardConfig = field(default_factory=OnboardConfig)  # with a checkpoint, the layers it was trained with
    agents: int = PAPER_AGENTS
    rounds: int = 100  # paper Sec. 5: 100 test rounds
    seed: int = 2024  # scenarios of the test, distinct from the training and in-training evaluation seeds
    policy: str = "learned"  # learned | baseline | both
    # the classical baseline: "planner", the strongest (shared intent on the datalink, the pass sense, 1 km);
    # "dense", the planner for dense clusters; "law", the range-excess law on the observation alone (no intent)
    baseline: str = "planner"
    checkpoint: Optional[str] = (
        None  # run dir or actors.pt; None: the shipped actors of the default recipe (models/default)
    )
    # an exported onboard step (python export.py what=onboard): flown as the learned policy, in place of the
    # checkpoint's actors and eager flight stack, on the scenario it was exported with
    onboard_step: Optional[str] = None
    report: Optional[str] = None  # JSON report path; default <output dir>/report.json
    figures: bool = True
    trajectories: bool = True
    # cluster decisions timed for the report's decision latency (0: not timed): at 48 aircraft and more the
    # timing is a large share of an evaluation on a CPU
    latency_repeats: int = 200
    device: str = "cpu"
    # torch intra-op threads, 0 = torch's default (every core): 1 each where several evaluations share the cores
    threads: int = 0
    events: FlightEvents = field(default_factory=FlightEvents)

    def validate(self) -> "EvaluateConfig":
        check(self.rounds >= 1, "rounds", self.rounds, "integer >= 1")
        check(self.threads >= 0, "threads", self.threads, "integer >= 0 (0: torch's default)")
        check(self.latency_repeats >= 0, "latency_repeats", self.latency_repeats, "integer >= 0 (0: not timed)")
        check(self.policy in ("learned", "baseline", "both"), "policy", self.policy, "learned, baseline or both")
        check(self.baseline in BASELINE_NAMES, "baseline", self.baseline, " or ".join(BASELINE_NAMES))
        check(
            self.onboard_step is None or self.policy != "baseline",
            "onboard_step",
            self.onboard_step,
            "an onboard step file, with policy=learned or both",
        )
        self.env.validate(), self.onboard.validate(), self.wind.validate(), self.reward.validate()
        self.events.loss(int(self.env.agents), self.env.t_f)
        return self


@dataclass
class ExportConfig:
    checkpoint: Optional[str] = (
        None  # run dir or actors.pt; None: the shipped actors of the default recipe (models/default)
    )
    # onnx (torch.onnx.export, dynamo=True) | pt2 (torch.export + AOTInductor package); None: onnx for the actor,
    # pt2 for the onboard step
    format: Optional[str] = None
    # actor: the network alone; onboard: the whole onboard step (map, actor, switch, geofence), pt2 only
    what: str = "actor"
    # what=onboard: None, any number of aircraft per call; a number, exactly that many (static shapes: 1 is one
    # aircraft's computer)
    rows: Optional[int] = None
    out: Optional[str] = None  # file to write; default actor.onnx / actor.pt2 / onboard.pt2 beside the checkpoint

    def validate(self) -> "ExportConfig":
        self.format = self.format or ("pt2" if self.what == "onboard" else "onnx")
        check(self.format in ("onnx", "pt2"), "format", self.format, "onnx or pt2")
        check(self.what in ("actor", "onboard"), "what", self.what, "actor or onboard")
        check(
            self.rows is None or (self.what == "onboard" and 1 <= self.rows <= 4096),
            "rows",
            self.rows,
            "an integer in [1, 4096], with what=onboard",
        )
        check(
            self.what == "actor" or self.format == "pt2",
            "format",
            self.format,
            "pt2 with what=onboard (its time loops are torch while_loops, compiled by AOTInductor)",
        )
        return self


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(name="export_schema", node=ExportConfig)
    # env.agents follows the top-level `agents` (the user's `agents=`): one value, shown by --cfg job
    cs.store(group="env", name="env_schema", node=EnvConfig(agents=II("agents")))
    cs.store(group="wind", name="wind_schema", node=WindConfig)
    cs.store(group="reward", name="reward_schema", node=RewardConfig)
    cs.store(group="algo", name="algo_schema", node=AlgoConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
    cs.store(group="teacher", name="teacher_schema", node=TeacherConfig)


def to_object(cfg: DictConfig, fit_neighbors: bool = True):
    """Resolve a Hydra config into its schema's dataclasses, validated; errors name the field.
    fit_neighbors: a cluster with fewer others than env.neighbors observes all of them (training, the
    baseline); False keeps k (actors flown at another cluster size than they were trained at)."""
    try:
        obj = OmegaConf.to_object(cfg)
    except Exception as e:  # omegaconf's validation errors already name the key
        raise ConfigError(str(e)) from e
    if fit_neighbors or int(obj.env.agents) < 2:
        # a small cluster has fewer neighbours than the default k: that is the cluster size's, not an error
        obj.env.neighbors = min(int(obj.env.neighbors), max(int(obj.env.agents) - 1, 0))
    return obj.validate()


def compose(config_name: str = "train", overrides: list[str] | None = None) -> DictConfig:
    """The config tree composed outside a Hydra app (tests, benchmarks, notebooks)."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    check_overrides(overrides or [])
    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return _compose(config_name=config_name, overrides=list(overrides or []))


def check_overrides(overrides) -> None:
    """A removed option or an old key name fails with a message that says why, or gives the new name."""
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key in RENAMED:
            raise ConfigError(f"{key} is now {RENAMED[key]}: pass {RENAMED[key]}={o.split('=', 1)[-1]}")
        if key in REMOVED:
            raise ConfigError(
                f"{key} was removed: measured as no gain or fixed ({REMOVED[key].reason}); it last "
                f"existed at commit {REMOVED[key].commit} (docs/results.md, 'What was tried')"
            )


def check_argv() -> None:
    """check_overrides on the command line, before Hydra composes it (exit status 2, as for a bad value)."""
    try:
        check_overrides([a for a in sys.argv[1:] if "=" in a and not a.startswith("-")])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


__all__ = ["EnvConfig", "TrainConfig", "EvaluateConfig", "ExportConfig", "register", "compose", "to_object"]
