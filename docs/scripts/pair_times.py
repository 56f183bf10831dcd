"""Each colliding pair of an evaluation's `trajectories.npz` (`python evaluate.py ... hydra.run.dir=DIR`): its round,
its aircraft, the recorded time (s) its distance first fell below the collision radius, its least recorded distance
(m; sampled at the decisions, so a pass inside a step can read above the radius), and whether the planner switch flew
each aircraft at any time in the round.

    python docs/scripts/pair_times.py DIR/trajectories.npz [--policy learned]
"""
import argparse

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("npz")
    p.add_argument("--policy", default="learned")
    args = p.parse_args()
    z = np.load(args.npz)
    xy = z[f"{args.policy}/position"][..., :2]  # [rounds, decisions + 1, N, 2] m
    switched = z[f"{args.policy}/switched"] if f"{args.policy}/switched" in z.files else None
    t, radius = z["time_s"], float(z["scenario/collision_radius"])  # s, m
    i, j = np.triu_indices(xy.shape[2], 1)
    dist = np.linalg.norm(xy[:, :, i] - xy[:, :, j], axis=-1)  # [rounds, decisions + 1, pairs] m
    close = dist < radius
    for r, k in zip(*np.nonzero(close.any(1))):
        s = int(np.argmax(close[r, :, k]))
        sw = "" if switched is None else f", switched {bool(switched[r, i[k]])} / {bool(switched[r, j[k]])}"
        print(f"round {r}: aircraft {i[k]} and {j[k]} first within {radius:.0f} m at t = {t[s]:.0f} s, "
              f"least {dist[r, :, k].min():.0f} m{sw}")


if __name__ == "__main__":
    main()
