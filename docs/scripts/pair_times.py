"""Each colliding pair of an evaluation's `trajectories.npz` (`python evaluate.py ... hydra.run.dir=DIR`): its round,
its aircraft, the recorded time (s) its distance first fell below the collision radius, its least recorded distance
(m; sampled at the decisions, so a pass inside a step can read above the radius), and whether the planner switch flew
each aircraft at any time in the round, and from when on (s) each held the other among its `--k` nearest (the
observation's neighbour slots).

    python docs/scripts/pair_times.py DIR/trajectories.npz [--policy learned]
"""
import argparse

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("npz")
    p.add_argument("--policy", default="learned")
    p.add_argument("--k", type=int, default=3, help="neighbour slots of the observation (env.neighbors)")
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
        gap = np.linalg.norm(xy[r, :s + 1, :, None] - xy[r, :s + 1, None, :], axis=-1)  # [decisions, N, N] m
        gap[:, np.arange(gap.shape[1]), np.arange(gap.shape[1])] = np.inf
        rank_a = (gap[:, i[k]] < gap[:, i[k], j[k], None]).sum(-1)  # others nearer to a than b is
        rank_b = (gap[:, j[k]] < gap[:, j[k], i[k], None]).sum(-1)
        out = np.nonzero((rank_a >= args.k) | (rank_b >= args.k))[0]  # decisions one of them did not see the other
        seen = t[out[-1] + 1] if out.size else t[0]
        sw = "" if switched is None else f", switched {bool(switched[r, i[k]])} / {bool(switched[r, j[k]])}"
        print(f"round {r}: aircraft {i[k]} and {j[k]} first within {radius:.0f} m at t = {t[s]:.0f} s, "
              f"least {dist[r, :, k].min():.0f} m, in both aircraft's {args.k} nearest from t = {seen:.0f} s{sw}")


if __name__ == "__main__":
    main()
