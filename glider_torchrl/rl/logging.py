"""The run's scalar logger: TorchRL's own loggers, in the run directory (wandb only offline)."""

from __future__ import annotations

import os
from pathlib import Path

from ..env.metrics import rollout_metrics
from .config import LoggerConfig

TERMS = ("r_d", "r_u", "r_f", "r_a", "r_override")


def make_logger(cfg: LoggerConfig, run_dir: Path):
    """A torchrl.record.loggers logger for cfg.backend, or None for `none`."""
    if cfg.backend == "none":
        return None
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    if cfg.backend == "tensorboard":
        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    if cfg.backend == "csv":
        return CSVLogger(exp_name="csv", log_dir=str(run_dir))
    os.environ["WANDB_MODE"] = "offline"  # never touch the network
    try:
        from torchrl.record.loggers import WandbLogger

        return WandbLogger(exp_name=run_dir.name, offline=True, save_dir=str(run_dir), project=cfg.project)
    except ImportError as e:
        raise RuntimeError("logger=wandb needs the wandb package: pip install 'glider-torchrl[wandb]'") from e


def log_scalars(logger, scalars: dict, step: int) -> None:
    if logger is not None:
        for k, v in scalars.items():
            if isinstance(v, (int, float)):
                logger.log_scalar(k, v, step=step)


def train_scalars(
    data, losses: list, t_collect: float, t_update: float, hit_km: float, sigma: float, counters: dict
) -> dict:
    """The scalars of one training iteration: its episodes [B, T] (train/*), the losses of its updates (loss/*),
    its speed (perf/*) and the run's counters (time/*)."""
    nxt = data["next", "agents"]
    m = rollout_metrics(data, hit_km)
    s = {
        "train/episode_return": float(nxt["reward"].sum(1).mean()),
        "train/mean_miss_km": m["mean_miss_km"],
        "train/min_miss_km": m["min_miss_km"],
        "train/max_miss_km": m["max_miss_km"],
        "train/hit_rate": m["hit_rate"],
        "train/collisions": m["collisions"],
        "train/out_of_area": m["out_of_area"],
        "train/exploration_sigma": sigma,
        "perf/env_frames_per_s": data.numel() / max(t_collect, 1e-9),
        "perf/agent_steps_per_s": data.numel() * nxt["reward"].shape[-2] / max(t_collect, 1e-9),
        "time/wall_s": counters["wall_time"],
        "time/updates": counters["updates"],
    }
    for term in TERMS:
        if ("info", term) in nxt.keys(True):
            s[f"train/return_{term}"] = float(nxt["info", term].sum(1).mean())
    if losses:
        for key in losses[0]:
            s["loss/" + key.removeprefix("loss_")] = sum(x[key] for x in losses) / len(losses)
        s["perf/grad_steps_per_s"] = len(losses) / max(t_update, 1e-9)
    return s
