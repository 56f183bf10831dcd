"""Train MADDPG on the gliding-cluster task.

python train.py agents=12 wind.max=30
python train.py experiment=tiny                      # seconds on a CPU
python train.py -m reward.K1=0.5,1.0 reward.K2=0.1,0.3
python train.py resume=outputs/train/<run dir>       # continue a run
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from glider_torchrl.checks import ConfigError
from glider_torchrl.cli import exit_on_user_error
from glider_torchrl.config import check_argv, register, to_object
from glider_torchrl.removed import removed_field, renamed

register()


def _resume_config(cfg: DictConfig) -> DictConfig:
    """The run's own saved config; only `episodes`, `device`, `threads` and `progress` may be
    changed on the command line when resuming. A removed option it holds goes where it holds the value the code
    flies; otherwise the run is refused, naming the commit to resume it at."""
    run_dir = Path(cfg.resume)
    saved = run_dir / "config.yaml"
    if not saved.is_file():
        raise ConfigError(f"resume={cfg.resume!r} is invalid: {saved} does not exist (expected a run directory)")
    old = OmegaConf.load(saved)
    stale = {}
    for part in ("env", "wind", "reward", "algo", "teacher", "onboard"):
        for k in list(old.get(part, {})):
            entry = removed_field(part, k)
            if entry is None:
                continue
            if entry.flies is None or old[part][k] == entry.flies:
                del old[part][k]  # it held the value the code flies (as rl.checkpoint drops it from an actors.pt)
            else:
                stale[f"{part}.{k}"] = entry.commit
    if stale:
        raise ConfigError(
            f"resume={cfg.resume!r}: the run was started before its options {sorted(stale)} were "
            f"removed; resume it at commit {max(set(stale.values()))} (docs/results.md, 'What was tried')"
        )
    old = OmegaConf.create(renamed(OmegaConf.to_container(old)))  # a run saved before the onboard node's rename
    overrides = {o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task}
    for key in ("episodes", "device", "threads", "progress"):
        if key in overrides:
            old[key] = cfg[key]
    old.resume = str(run_dir)
    return OmegaConf.merge(OmegaConf.structured(type(OmegaConf.to_object(cfg))), old)


@hydra.main(version_base=None, config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float:
    from glider_torchrl.rl.trainer import Trainer

    with exit_on_user_error():
        if cfg.resume:
            cfg = _resume_config(cfg)
            run_dir = Path(cfg.resume)
        else:
            run_dir = Path(HydraConfig.get().runtime.output_dir)
        tc = to_object(cfg)
        run_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(OmegaConf.structured(tc), run_dir / "config.yaml")  # the resolved config
        print(f"run directory: {run_dir}")
        trainer = Trainer(tc, run_dir)  # a bad teacher.clone or resume checkpoint is named here
    final = trainer.train()
    print(
        f"final evaluation ({final['rounds']} rounds x {final['agents']} aircraft): "
        f"mean miss {final['mean_miss_km']:.3f} km, hit rate {final['hit_rate']:.3f}, "
        f"collisions {final['collisions']}, out of area {final['out_of_area']}"
    )
    return final["mean_miss_km"]


if __name__ == "__main__":
    check_argv()
    main()
