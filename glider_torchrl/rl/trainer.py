"""The trainer: a teacher stage where the recipe has one (DAgger of the planner), then MADDPG (paper Algorithm 1).

Stage 1, `teacher=dagger` only (experiment=two_stage, rl.teacher): the planner's round and DAgger rounds fit the
actors to the planner (the clone). Stage 2, MADDPG (rl.maddpg): one iteration = one episode of every cluster,
collected by `Collector` with the exploring actors (Eq. 13), stored in a `TensorDictReplayBuffer`, followed by
`updates_per_iter` gradient steps of `DDPGLoss` and `SoftUpdate`. The default (`teacher=planner`): stage 2 alone,
on a bounded correction of the planner's own action (`algo.residual_authority`), its critics first fitted alone
(`teacher.critic_warmup_episodes`). After a clone, the same on a residual of the frozen clone; with teacher=none,
MADDPG from scratch (experiment=scratch).
Read top to bottom: build -> (resume) -> loop { DAgger round | collect, update; log, evaluate, save }.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm import tqdm

from ..keys import MAP, OBS
from .best import BestActors, selection_score
from .checkpoint import ACTORS_FORMAT, atomic_save, read_clone, safe_load
from .config import resolve_device
from .envs import evaluate_actors, make_envs
from .logging import log_scalars, make_logger, train_scalars
from .maddpg import Maddpg, NonFiniteLossError, buffer_keys
from .mappo import Mappo
from .models import (
    ACTIVATION,
    RESIDUAL_DEPTH,
    RESIDUAL_HIDDEN,
    actor_spec_dict,
    init_last_layer,
    make_actor,
    residual_on,
)
from .progress import ProgressFile
from .teacher import Teacher

STATE_FORMAT = "glider-torchrl/train_state/v3"  # v3: the learning-rate schedules


def planner_line(first: dict, logger, progress: ProgressFile) -> dict:
    """The curve's first point, logged at 0 episodes: teacher=planner's actors before any update fly the planner's own
    actions (alone: its figures on the evaluation scenarios)."""
    scalars = {f"eval/{k}": v for k, v in first.items() if isinstance(v, (int, float))}
    log_scalars(logger, scalars, 0)
    progress.append({"iteration": 0, "episodes": 0, "wall_time_s": 0.0, "stage": "maddpg", **scalars})
    return dict(first)


class Trainer:
    def __init__(self, cfg, run_dir: Path):
        """cfg: a validated glider_torchrl.config.TrainConfig."""
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.device = resolve_device(cfg.device)
        torch.manual_seed(cfg.seed)
        a, t = cfg.algo, cfg.teacher
        self.env, self.eval_env, self.alone_env = make_envs(cfg, self.device)
        world = self.env.base_env
        self.steps, self.clusters = world.max_steps, world.batch_size[0]
        # stage 1: the teacher's round and its DAgger rounds (none where the clone is read from teacher.clone);
        # stage 2: one MADDPG iteration per `clusters` episodes. Each stage counts its own: counters "round" and
        # "iteration"
        self.teacher_rounds = t.rounds + 1 if t.imitates and not t.clone else 0
        self.rl_iterations = Maddpg.iterations(cfg.episodes, self.clusters)
        self.map_keys = [MAP, ("next",) + MAP] if MAP in self.env.observation_spec.keys(True) else []
        plans = int(self.env.observation_spec[MAP].shape[-1]) if self.map_keys else 0
        # actors mu_i(o_i), with the conflict map where the aircraft compute it
        self.actor_spec = actor_spec_dict(
            world.obs_dim,
            world.n_agents,
            a.actor_hidden,
            a.actor_depth,
            a.share_actor_params,
            ACTIVATION,
            map_plans=plans,
            input_norm=t.imitates,
            layer_norm=a.actor_layer_norm,
            planner_authority=a.residual_authority if t.corrects else 0.0,
        )
        self.actor = make_actor(self.actor_spec, self.device)
        if a.actor_last_init > 0 and not t.corrects:
            init_last_layer(self.actor.module.mlp, a.actor_last_init)
        if t.imitates and t.clone:
            self.actor, self.actor_spec = read_clone(t.clone, self.actor_spec, self.device)
        self.buffer_keys = buffer_keys(a, self.map_keys)
        self.maddpg: Maddpg | None = None
        self.teacher = Teacher(t, cfg, self.device, a.batch_size) if self.teacher_rounds else None
        self.counters = {"round": 0, "iteration": 0, "frames": 0, "episodes": 0, "updates": 0, "wall_time": 0.0}
        self.last_eval: dict | None = None
        self.planner_eval: dict | None = None  # teacher=planner: the evaluation before any update
        self.best = BestActors(self.run_dir / "best_actors.pt", cfg.checkpoint.best_safety_km)
        self.progress = ProgressFile(self.run_dir / "progress.csv")
        state = self._load_state(self.run_dir / "train_state.pt") if cfg.resume else None
        if self.counters["round"] >= self.teacher_rounds:
            self.start_maddpg(state)
        self.logger = make_logger(cfg.logger, self.run_dir)

    def start_maddpg(self, state: dict | None = None) -> None:
        """Stage 2's parts. After a teacher, the actors become the frozen clone plus a bounded residual (its output
        layer at zero: the stage starts exactly at the clone)."""
        a = self.cfg.algo
        if self.cfg.teacher.imitates and a.residual_authority > 0 and not self.actor_spec.get("residual"):
            spec = actor_spec_dict(
                **{k: v for k, v in self.actor_spec.items() if k != "residual"},
                residual={"hidden": RESIDUAL_HIDDEN, "depth": RESIDUAL_DEPTH, "authority": a.residual_authority},
            )
            self.actor, self.actor_spec = residual_on(self.actor, spec, self.device)
        stage = Mappo if a.name == "mappo" else Maddpg  # algo=mappo: the same loop on TorchRL's PPO parts
        m = self.maddpg = stage(self.cfg, self.env, self.actor, self.device, self.rl_iterations, self.buffer_keys)
        if state is not None and "maddpg" in state:
            m.load_state_dict(state["maddpg"])
        m.start_collector()
        if state is not None and "maddpg" in state:  # after the collector's first reset: the next iteration
            self.env.base_env.rng.set_state(state["rng_env"].cpu())  # draws what it would have
            torch.set_rng_state(state["rng_torch"].cpu())

    @property
    def actor_params(self) -> list:
        """What trains of the actors: all of the clone in the teacher stage, the residual alone after it."""
        return [p for p in self.actor.parameters() if p.requires_grad]

    # ------------------------------------------------------------------ one update (Algorithm 1, lines 10-14)
    def update(self) -> dict:
        try:
            out = self.maddpg.update(self.actor, actor_step=not self._critic_only())
        except NonFiniteLossError as e:
            raise NonFiniteLossError(
                f"at update {self.counters['updates']}: {e}; stopping. The last good checkpoint "
                f"in {self.run_dir} is kept."
            ) from e
        self.counters["updates"] += 1
        return out

    def _critic_only(self) -> bool:
        """Within the critic burn-in after a teacher: the MADDPG episodes so far fit the critics only."""
        rl_episodes = self.counters["iteration"] * self.clusters
        return self.cfg.teacher.active and rl_episodes <= self.cfg.teacher.critic_warmup_episodes

    def evaluate(self) -> dict:
        return evaluate_actors(self.actor, self.eval_env, self.alone_env, self.cfg.eval.seed, self.cfg.reward.hit_km)

    # ------------------------------------------------------------------ the loop
    def train(self) -> dict:
        c = self.counters
        try:
            if c["round"] < self.teacher_rounds:
                self.teacher_stage()
            if c["iteration"] < self.rl_iterations:
                if self.maddpg is None:
                    self.start_maddpg()
                self.maddpg_stage()
        finally:
            if self.maddpg is not None:
                self.maddpg.collector.shutdown()
        final = self.evaluate()
        final.update(
            episodes=c["episodes"],
            frames=c["frames"],
            updates=c["updates"],
            wall_time_s=c["wall_time"],
            best_score=None if math.isinf(self.best.score) else self.best.score,
            best_episodes=self.best.episodes,
            final_score=selection_score(final, self.cfg.checkpoint.best_safety_km),
        )
        if self.planner_eval is not None:  # the planner's figures on the same scenarios
            final["planner"] = self.planner_eval
        (self.run_dir / "final.json").write_text(json.dumps(final, indent=2))
        log_scalars(self.logger, {f"final/{k}": v for k, v in final.items()}, c["episodes"])
        return final

    def teacher_stage(self) -> None:
        """Stage 1: the DAgger rounds. The bar counts the decision steps flown, the steps labelled and the fitting
        passes, so that it moves within seconds."""
        t = self.cfg.teacher
        work = [self.steps * (1 if k == 0 else 2) + t.epochs for k in range(self.teacher_rounds)]
        done = sum(work[: self.counters["round"]])
        bar = tqdm(
            total=sum(work),
            initial=done,
            disable=not self.cfg.progress,
            unit="step",
            desc=f"stage 1/{1 + bool(self.rl_iterations)}: teacher (DAgger)",
            dynamic_ncols=True,
        )
        self.teacher.tick = bar.update
        try:
            while self.counters["round"] < self.teacher_rounds:
                bar.set_postfix_str(f"round {self.counters['round']}/{t.rounds}")
                self.dagger_round(bar)
        finally:
            bar.close()

    def maddpg_stage(self) -> None:
        """Stage 2: MADDPG iterations; the bar counts the episodes flown."""
        cfg, c, m = self.cfg, self.counters, self.maddpg
        rl_done = c["iteration"] * self.clusters
        name = "MAPPO" if cfg.algo.name == "mappo" else "MADDPG"
        stage = f"stage 2/2: {name}" if self.teacher_rounds else name
        bar = tqdm(
            total=self.rl_iterations * self.clusters,
            initial=rl_done,
            disable=not cfg.progress,
            unit="episode",
            desc=stage,
            dynamic_ncols=True,
        )
        if rl_done == 0 and self.cfg.teacher.corrects and self.last_eval is None:
            self.last_eval = self.planner_eval = planner_line(self.evaluate(), self.logger, self.progress)
        data_iter = iter(m.collector)
        try:
            while c["iteration"] < self.rl_iterations:
                t0 = time.perf_counter()
                data = next(data_iter)  # [clusters, steps]: one full episode per cluster
                t_collect = time.perf_counter() - t0
                m.store(data)
                c["frames"] += data.numel()
                c["episodes"] += self.clusters
                c["iteration"] += 1
                k = c["iteration"]  # the MADDPG iteration, from 1
                t1 = time.perf_counter()
                losses = []
                if len(m.buffer) >= cfg.algo.batch_size:
                    losses = [self.update() for _ in range(cfg.algo.updates_per_iter)]
                m.step_schedules()
                m.collector.update_policy_weights_()
                t_update = time.perf_counter() - t1
                c["wall_time"] += time.perf_counter() - t0
                scalars = train_scalars(data, losses, t_collect, t_update, cfg.reward.hit_km, m.sigma, c)
                scalars["train/critic_only"] = float(self._critic_only())
                if cfg.eval.interval and k % cfg.eval.interval == 0:
                    self.last_eval = self.evaluate()
                    scalars.update(
                        {f"eval/{key}": v for key, v in self.last_eval.items() if isinstance(v, (int, float))}
                    )
                    self.best.offer(self.last_eval, self.actors_payload(), c["episodes"])
                self._log(scalars, bar, steps=self.clusters)
        finally:
            bar.close()

    def dagger_round(self, bar) -> None:
        """One DAgger round (rl.teacher): the teacher (round 0) or the actors fly, the teacher labels, the actors
        are fitted to the aggregate; then the periodic evaluation, every round."""
        c, t0, k = self.counters, time.perf_counter(), self.counters["round"]
        data, mse, t_collect = self.teacher.round(k, self.actor, self.actor_params)
        c["episodes"] += data.shape[0]
        c["round"] += 1
        c["wall_time"] += time.perf_counter() - t0
        scalars = train_scalars(
            data,
            [],
            t_collect,
            time.perf_counter() - t0 - t_collect,
            self.cfg.reward.hit_km,
            self.cfg.algo.sigma_init,
            c,
        )
        scalars.update({"loss/bc_mse": mse, "train/teacher_flies": float(k == 0), **self.teacher.timing})
        self.last_eval = self.evaluate()
        scalars.update({f"eval/{key}": v for key, v in self.last_eval.items() if isinstance(v, (int, float))})
        if k > 0:  # round 0's actors have not flown yet
            self.best.offer(self.last_eval, self.actors_payload(), c["episodes"])
        self._log(scalars, bar, save=True, steps=0)

    def _log(self, scalars: dict, bar, save: bool = False, steps: int = 1) -> None:
        c = self.counters
        log_scalars(self.logger, scalars, c["episodes"])
        self.progress.append(
            {
                "iteration": c["round"] + c["iteration"],  # the row: the stages one after the other
                "episodes": c["episodes"],
                "wall_time_s": c["wall_time"],
                "stage": "maddpg" if c["iteration"] else "teacher",
                **scalars,
            }
        )
        bar.set_postfix(
            miss_km=f"{scalars['train/mean_miss_km']:.3f}",
            hit=f"{scalars['train/hit_rate']:.3f}",
            eval_miss=f"{self.last_eval['mean_miss_km']:.3f}" if self.last_eval else "-",
        )
        bar.update(steps)
        row = c["round"] + c["iteration"]
        if save or row % self.cfg.checkpoint.interval == 0 or c["iteration"] == self.rl_iterations:
            self.save()

    # ------------------------------------------------------------------ checkpoints
    def actors_payload(self) -> dict:
        return {
            "format": ACTORS_FORMAT,
            "actor": dict(self.actor_spec),
            "state_dict": {k: v.detach().cpu() for k, v in self.actor.state_dict().items()},
            "layout": self.env.base_env.layout.to_list(),
            "layout_signature": self.env.base_env.layout.signature(),
            "env": asdict(self.cfg.env),
            "onboard": asdict(self.cfg.onboard),  # the scenario, the layers it flies with
            "map_gains": asdict(self.cfg.onboard.map_gains),  # the planner the map was read in
            "wind": asdict(self.cfg.wind),
            "reward": asdict(self.cfg.reward),
            "algo": self.cfg.algo.name,
            "episodes": self.counters["episodes"],
            "seed": self.cfg.seed,
        }

    def save(self) -> None:
        state = {
            "format": STATE_FORMAT,
            "actor_spec": dict(self.actor_spec),
            "actor": self.actor.state_dict(),
            "counters": dict(self.counters) | {"best_score": self.best.score, "best_episodes": self.best.episodes},
            "rng_torch": torch.get_rng_state(),
            "rng_env": self.env.base_env.rng.get_state(),
        }
        if self.maddpg is not None:
            state["maddpg"] = self.maddpg.state_dict(self.cfg.checkpoint.save_buffer)
        if self.teacher is not None:  # the DAgger rounds' scenarios continue where they stopped
            state["rng_teacher_env"] = self.teacher.rng_states()
            if len(self.teacher.demos):  # the aggregate: the next rounds' fits and the cloning term read it
                state["demos"] = self.teacher.demos[:].to("cpu").to_dict()
        if torch.cuda.is_available():
            state["rng_cuda"] = torch.cuda.get_rng_state_all()
        atomic_save(state, self.run_dir / "train_state.pt")
        atomic_save(self.actors_payload(), self.run_dir / "actors.pt")

    def _load_state(self, path: Path) -> dict:
        state = safe_load(path, map_location=self.device)
        if state.get("format") != STATE_FORMAT:
            raise RuntimeError(
                f"{path} is not a train_state.pt of this version of the project (format "
                f"{state.get('format')!r}, expected {STATE_FORMAT!r})"
            )
        self.actor_spec = dict(state["actor_spec"])
        self.actor = make_actor(self.actor_spec, self.device)
        self.actor.load_state_dict(state["actor"])
        self.counters.update(state["counters"])
        self.best.score = self.counters.pop("best_score", math.inf)
        self.best.episodes = self.counters.pop("best_episodes", None)
        if "rng_cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        if "maddpg" not in state:  # within the teacher stage: nothing draws before the next round
            self.env.base_env.rng.set_state(state["rng_env"].cpu())
            torch.set_rng_state(state["rng_torch"].cpu())
        if self.teacher is not None:
            self.teacher.set_rng_states(state.get("rng_teacher_env", {}))
            if "demos" in state:
                d = state["demos"]
                self.teacher.demos.extend(TensorDict(d, batch_size=[d[OBS[0]][OBS[1]].shape[0]]).to(self.device))
        self.progress.truncate(self.counters["round"] + self.counters["iteration"])  # rows logged after the checkpoint
        return state
