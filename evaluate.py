"""Evaluate trained actors (decentralised) and/or the classical baseline on the paper's test.

    python evaluate.py                                  # the reference actors, models/reference/actors.pt
    python evaluate.py checkpoint=outputs/train/<run>   # a run directory or an actors.pt
    python evaluate.py policy=baseline                  # the range-excess guidance law
    python evaluate.py policy=both wind.max=40 rounds=200 seed=7
"""
from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from glider_torchrl.checkpoint import CheckpointError
from glider_torchrl.config import ConfigError, EnvConfig
from glider_torchrl.schema import register_evaluate, to_evaluate_config

register_evaluate()
REFERENCE = Path(__file__).resolve().parent / "models" / "reference" / "actors.pt"


def _with_checkpoint_scenario(cfg: DictConfig, checkpoint: Path) -> DictConfig:
    """Start from the env the actors were trained on, then re-apply env.*/agents given on the command line."""
    from glider_torchrl.evaluate import load_actors

    _, payload = load_actors(checkpoint)
    given = [o for o in HydraConfig.get().overrides.task]
    # fields newer than the checkpoint take EnvConfig's defaults, which keep the behaviour it was trained with
    env = OmegaConf.create(asdict(EnvConfig()) | dict(payload["env"]))
    env.record = False
    cfg.env = OmegaConf.merge(cfg.env, env)
    if not any(o.startswith("agents=") for o in given):
        cfg.agents = payload["env"]["agents"]
    for o in given:
        key, _, value = o.partition("=")
        if key.startswith("env."):
            OmegaConf.update(cfg, key, yaml.safe_load(value) if value else None, merge=True)
    cfg.env.agents = cfg.agents
    return cfg


@hydra.main(version_base=None, config_path="conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from glider_torchrl.evaluate import evaluate

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        checkpoint = None
        if cfg.policy in ("learned", "both"):
            checkpoint = Path(cfg.checkpoint) if cfg.checkpoint else REFERENCE
            cfg = _with_checkpoint_scenario(cfg, checkpoint)
        else:
            cfg.env.agents = cfg.agents
        ec = to_evaluate_config(cfg)
        evaluate(ec.env, ec.wind, ec.reward, policy=ec.policy, checkpoint=checkpoint, rounds=ec.rounds,
                 seed=ec.seed, out_dir=out_dir, report_path=ec.report, figures=ec.figures,
                 trajectories=ec.trajectories, device=ec.device)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(f"evaluation directory: {out_dir}")


if __name__ == "__main__":
    main()
