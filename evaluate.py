"""Evaluate trained actors (decentralised) and/or the classical baseline on the paper's test.

python evaluate.py                                  # the shipped actors of the default recipe, models/default
python evaluate.py checkpoint=models/reference      # MADDPG from scratch (experiment=scratch)
python evaluate.py checkpoint=outputs/train/<run>   # a run directory or an actors.pt
python evaluate.py policy=baseline                  # the classical planner with shared intent
python evaluate.py policy=baseline baseline=law     # the range-excess law without intent
python evaluate.py policy=both wind.max=40 rounds=200 seed=7
python evaluate.py env.assignment=launch            # the cluster allocates a target set at launch
python evaluate.py env.assignment=dynamic events.lose_aircraft=1@30   # and in flight, one aircraft lost at 30 s
python evaluate.py onboard_step=models/default/onboard.pt2  # the exported onboard step flown in place of the stack
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from glider_torchrl.cli import SHIPPED, exit_on_user_error
from glider_torchrl.config import check_argv, register, to_object
from glider_torchrl.removed import renamed

register()


def _with_checkpoint_scenario(cfg: DictConfig, env: dict, onboard: dict | None) -> DictConfig:
    """Start from the scenario and the onboard layers the actors were trained to fly with, then re-apply the
    env.*, onboard.* and agents= given on the command line."""
    given = list(HydraConfig.get().overrides.task)
    saved = renamed({"env": env, "onboard": onboard or {}})  # an exported step's metadata from before the rename
    cfg.env = OmegaConf.merge(
        cfg.env, OmegaConf.create({k: v for k, v in saved["env"].items() if k in cfg.env} | {"record": False})
    )
    cfg.onboard = OmegaConf.merge(cfg.onboard, OmegaConf.create(saved["onboard"]))
    if not any(o.startswith("agents=") for o in given):
        cfg.agents = env["agents"]
    cfg.env.agents = "${agents}"
    for o in given:
        key, _, value = o.partition("=")
        if key.startswith(("env.", "onboard.")):
            OmegaConf.update(cfg, key, yaml.safe_load(value) if value else None, merge=True)
    return cfg


@hydra.main(version_base=None, config_path="conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from glider_torchrl.eval.evaluate import evaluate

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    with exit_on_user_error():
        checkpoint = None
        if cfg.policy in ("learned", "both") and cfg.onboard_step:  # the scenario the step was exported with
            from glider_torchrl.deploy.step import load_step

            meta = load_step(cfg.onboard_step)[1]
            cfg = _with_checkpoint_scenario(cfg, json.loads(meta["scenario"]), json.loads(meta.get("onboard", "null")))
        elif cfg.policy in ("learned", "both"):
            from glider_torchrl.eval.evaluate import load_actors

            checkpoint = Path(cfg.checkpoint) if cfg.checkpoint else SHIPPED
            payload = load_actors(checkpoint)[1]
            cfg = _with_checkpoint_scenario(cfg, payload["env"], payload["onboard"])
        ec = to_object(cfg, fit_neighbors=checkpoint is None)  # actors keep the k they were trained with
        if ec.threads:
            import torch

            torch.set_num_threads(ec.threads)
        evaluate(
            ec.env,
            ec.wind,
            ec.reward,
            policy=ec.policy,
            checkpoint=checkpoint,
            rounds=ec.rounds,
            seed=ec.seed,
            out_dir=out_dir,
            report_path=ec.report,
            figures=ec.figures,
            trajectories=ec.trajectories,
            device=ec.device,
            baseline=ec.baseline,
            lose=ec.events.loss(int(ec.env.agents), ec.env.t_f),
            onboard_step=Path(ec.onboard_step) if ec.onboard_step else None,
            onboard_cfg=ec.onboard,
            latency_repeats=ec.latency_repeats,
        )
    print(f"evaluation directory: {out_dir}")


if __name__ == "__main__":
    check_argv()
    main()
