"""docs/results.md, "The paper's method as printed": how much of a trained two-stream critic
(`algo.critic_scope=cluster_local`, `rl.models.TwoStream`) comes from its whole-cluster stream.

    python docs/scripts/critic_streams.py outputs/<run dir> [<run dir> ...]

For each run it rebuilds the trainer from the run's config.yaml, loads its last train_state.pt (the critics
and the actors), flies one training batch (16 clusters of one episode, the actors with the run's last
exploration noise) and prints a JSON line: over those transitions, the standard deviation of each stream's
output and of Q_i, averaged over the aircraft, and the share of Q_i's variance the whole-cluster stream
explains (1 - Var(Q_i - joint_i) / Var(Q_i)).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch
from omegaconf import OmegaConf

from glider_torchrl.config import TrainConfig, to_object
from glider_torchrl.keys import LOCAL_INPUT, OBS_ACTION
from glider_torchrl.rl.models import TwoStream
from glider_torchrl.rl.trainer import Trainer


@torch.no_grad()
def streams(run_dir: Path) -> dict:
    saved = OmegaConf.merge(OmegaConf.structured(TrainConfig), OmegaConf.load(run_dir / "config.yaml"))
    saved.resume, saved.progress, saved.logger.backend = "", False, "none"
    cfg = to_object(saved)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, tmp)
        state = torch.load(run_dir / "train_state.pt", map_location="cpu", weights_only=False)
        tr.loss.load_state_dict(state["loss"])
        tr.noise.load_state_dict(state["noise"])
        two = tr.critic.module[-1].module
        if not isinstance(two, TwoStream):
            raise SystemExit(f"{run_dir}: algo.critic_scope={cfg.algo.critic_scope}, not cluster_local")
        data = next(iter(tr.collector)).reshape(-1)
        td = tr.critic(data.select(*tr.critic.in_keys, strict=False).clone())
        joint, local = two.joint(td.get(OBS_ACTION)), two.local(td.get(LOCAL_INPUT))
    q = joint + local  # [T, N, 1]
    std = lambda x: float(x.std(0).mean())  # noqa: E731  over the transitions, then the aircraft
    share = 1 - (local.var(0) / q.var(0)).mean()
    return {
        "run": str(run_dir),
        "transitions": int(q.shape[0]),
        "std_q": std(q),
        "std_joint": std(joint),
        "std_local": std(local),
        "joint_share_of_var_q": float(share),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    for run in p.parse_args().runs:
        print(json.dumps(streams(run)))


if __name__ == "__main__":
    main()
