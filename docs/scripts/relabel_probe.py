"""A probe (not kept, docs/results.md "What was tried"): DAgger rounds flown by a two-stage run's fine-tuned actors
refit its frozen clone under the residual, the planner labelling the states those actors reach.

    python docs/scripts/relabel_probe.py RUN OUT.pt [--anchor 1] [--rounds 2]

--anchor rounds are flown by the clone (they hold the clone's own states in the aggregate), --rounds by the
clone plus residual; every flight perturbed as the teacher stage's (DART); then `teacher.epochs` passes at the
teacher's rate of round --lr_k. OUT.pt is the run's actors.pt with the refitted clone.
"""

import argparse
import time
from pathlib import Path

import torch

from glider_torchrl.config import compose, to_object
from glider_torchrl.rl.checkpoint import atomic_save, load_actors, read_clone, resolve_checkpoint, safe_load
from glider_torchrl.rl.teacher import Teacher

p = argparse.ArgumentParser()
p.add_argument("run")
p.add_argument("out")
p.add_argument("--rounds", type=int, default=2)  # rounds flown by the fine-tuned actors
p.add_argument("--anchor", type=int, default=1)  # rounds flown by the clone
p.add_argument("--epochs", type=int, default=20)
p.add_argument("--lr_k", type=int, default=4)
a = p.parse_args()
torch.set_num_threads(1)
cfg = to_object(compose("train", ["seed=0", "threads=1"]))
teacher = Teacher(cfg.teacher, cfg, torch.device("cpu"), cfg.algo.batch_size)
full, payload = load_actors(a.run)
clone, spec = read_clone(
    a.run, {k: payload["actor"][k] for k in ("obs_dim", "n_agents", "map_plans")}, torch.device("cpu")
)
t0 = time.time()
k = 1
for _ in range(a.anchor):
    td = teacher.fly(k, clone)
    k += 1
    print(
        "anchor round",
        k - 1,
        "miss",
        float(td["next", "agents", "info", "distance_km"][:, -1].mean()),
        time.time() - t0,
        flush=True,
    )
for _ in range(a.rounds):
    td = teacher.fly(k, full)
    k += 1
    print(
        "fine-tuned round",
        k - 1,
        "miss",
        float(td["next", "agents", "info", "distance_km"][:, -1].mean()),
        time.time() - t0,
        flush=True,
    )
mse = teacher.fit(a.lr_k, clone, list(clone.parameters()))
print("fit mse", mse, time.time() - t0, flush=True)
full.module.base.load_state_dict(clone.module.state_dict())
raw = safe_load(resolve_checkpoint(a.run))
raw["state_dict"] = {k_: v.detach().cpu() for k_, v in full.state_dict().items()}
atomic_save(raw, Path(a.out))
print("saved", a.out)
