"""The run's scalar logger: TorchRL's own loggers, in the run directory (wandb only offline)."""
from __future__ import annotations

import os
from pathlib import Path

from .config import LoggerConfig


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
