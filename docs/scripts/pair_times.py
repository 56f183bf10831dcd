"""Each colliding pair of an evaluation's `trajectories.npz` (`python evaluate.py ... hydra.run.dir=DIR`), counted as
the env counts it (the closest approach over each step, relative motion on a straight line between decisions): its
round, its aircraft, the step of its least distance (m), whether the planner switch flew each aircraft at any time in
the round, from when on (s) each held the other among its `--k` nearest (the observation's neighbour slots), the
closest approach of the two straight launch tracks (m, and when, s), and how many times each aircraft's action swung
between beyond +0.8 and beyond -0.8 at successive decisions in the 10 s before the pass. Then how many pairs the
straight launch tracks bring within the collision radius in the flight, and how many of those collided.

    python docs/scripts/pair_times.py DIR/trajectories.npz [--policy learned] [--k 3]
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
    xy = z[f"{args.policy}/position"][..., :2].astype(np.float64)  # [rounds, decisions + 1, N, 2] m
    heading, action = z[f"{args.policy}/heading"].astype(np.float64), z[f"{args.policy}/action"]
    switched = z[f"{args.policy}/switched"] if f"{args.policy}/switched" in z.files else None
    t, radius, v = z["time_s"], float(z["scenario/collision_radius"]), float(z["scenario/v_xy"])  # s, m, m/s
    i, j = np.triu_indices(xy.shape[2], 1)
    d0 = xy[:, :-1, i] - xy[:, :-1, j]  # [rounds, steps, pairs, 2] m
    dd = xy[:, 1:, i] - xy[:, 1:, j] - d0
    s = np.clip(-(d0 * dd).sum(-1) / np.maximum((dd * dd).sum(-1), 1e-9), 0.0, 1.0)
    swept = np.linalg.norm(d0 + s[..., None] * dd, axis=-1)  # [rounds, steps, pairs] m, least within each step
    collided = swept.min(1) < radius  # [rounds, pairs]
    # the straight launch tracks over the flight: closest approach and when
    vel = v * np.stack([np.cos(heading[:, 0]), np.sin(heading[:, 0])], -1)  # [rounds, N, 2] m/s
    rp, rv = xy[:, 0, i] - xy[:, 0, j], vel[:, i] - vel[:, j]
    t_cpa = np.clip(-(rp * rv).sum(-1) / np.maximum((rv * rv).sum(-1), 1e-9), 0.0, float(t[-1]))
    d_cpa = np.linalg.norm(rp + t_cpa[..., None] * rv, axis=-1)  # [rounds, pairs] m
    for r, k in zip(*np.nonzero(collided)):
        st = int(np.argmin(swept[r, :, k]))
        gap = np.linalg.norm(xy[r, : st + 1, :, None] - xy[r, : st + 1, None, :], axis=-1)  # [decisions, N, N] m
        gap[:, np.arange(gap.shape[1]), np.arange(gap.shape[1])] = np.inf
        rank_a = (gap[:, i[k]] < gap[:, i[k], j[k], None]).sum(-1)  # others nearer to a than b is
        rank_b = (gap[:, j[k]] < gap[:, j[k], i[k], None]).sum(-1)
        out = np.nonzero((rank_a >= args.k) | (rank_b >= args.k))[0]  # decisions one of them did not see the other
        seen = t[out[-1] + 1] if out.size else t[0]
        sw = "" if switched is None else f", switched {bool(switched[r, i[k]])} / {bool(switched[r, j[k]])}"
        lo = max(0, st - 4)  # the 5 decisions (10 s) up to the pass
        swings = [
            int(np.sum((np.abs(a[1:]) > 0.8) & (np.abs(a[:-1]) > 0.8) & (np.sign(a[1:]) != np.sign(a[:-1]))))
            for a in (action[r, lo : st + 1, i[k]], action[r, lo : st + 1, j[k]])
        ]
        print(
            f"round {r}: aircraft {i[k]} and {j[k]}, least {swept[r, st, k]:.0f} m at t = {t[st]:.0f}-{t[st + 1]:.0f} s"
            f"{sw}, in both aircraft's {args.k} nearest from t = {seen:.0f} s, straight launch tracks closest "
            f"{d_cpa[r, k]:.0f} m at {t_cpa[r, k]:.0f} s, full swings {swings[0]} / {swings[1]}"
        )
    onto = d_cpa < radius
    print(
        f"{int(collided.sum())} colliding pairs; {int(onto.sum())} pairs launched on straight tracks within "
        f"{radius:.0f} m, {int((onto & collided).sum())} of them colliding"
    )


if __name__ == "__main__":
    main()
