"""docs/results.md, "Target allocation": the table of the allocation modes and the ground tracks before and
after a reassignment, from the evaluation directories that these commands wrote (100 rounds, 12 aircraft, seed
2024, the reference actors and the classical planner on the same target sets):

    V="env.target_values=[12,11,10,9,8,7,6,5,4,3,2,1]"
    python evaluate.py policy=both hydra.run.dir=outputs/issue18/preassigned
    python evaluate.py policy=both env.assignment=random hydra.run.dir=outputs/issue18/random
    python evaluate.py policy=both env.assignment=launch hydra.run.dir=outputs/issue18/launch
    python evaluate.py env.assignment=random onboard.switch_m=0 hydra.run.dir=outputs/issue18/random_alone
    python evaluate.py env.assignment=launch onboard.switch_m=0 hydra.run.dir=outputs/issue18/launch_alone
    python evaluate.py policy=both wind.max=40 events.lose_aircraft=1@30 \
        hydra.run.dir=outputs/issue18/preassigned40_lost
    python evaluate.py policy=both env.assignment=launch wind.max=40 events.lose_aircraft=1@30 "$V" \
        hydra.run.dir=outputs/issue18/launch40_lost
    python evaluate.py policy=both env.assignment=dynamic wind.max=40 events.lose_aircraft=1@30 "$V" \
        hydra.run.dir=outputs/issue18/dynamic40_lost
    python evaluate.py policy=baseline env.assignment=dynamic wind.max=40 events.lose_aircraft=1@30 "$V" \
        onboard.assign_switch_km=S hydra.run.dir=outputs/issue18/dynamic40_lost_switchS      # S = 0, 3
    python evaluate.py policy=both env.assignment=launch wind.max=40 hydra.run.dir=outputs/issue18/launch40
    python evaluate.py policy=both env.assignment=dynamic wind.max=40 hydra.run.dir=outputs/issue18/dynamic40

    python docs/scripts/allocation.py --table outputs/issue18/<run> [<run> ...]
    python docs/scripts/allocation.py --figure outputs/issue18/dynamic40_lost --out docs/figures/reassignment.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

COLUMNS = [
    ("mission success", "mission_success", "{:.2%}"),
    ("value reached", "value_success", "{:.2%}"),
    ("value uncovered", "value_uncovered", "{:.2%}"),
    ("mean miss, covered (km)", "covered_mean_miss_km", "{:.3f}"),
    ("hits", "hit_rate", "{:.2%}"),
    ("colliding pairs", "collisions", "{}"),
    ("out", "out_of_area", "{}"),
    ("reassignments / round", "reassignments_per_round", "{:.2f}"),
    ("retargeted / round", "retargeted_aircraft_per_round", "{:.2f}"),
    ("switch share", "switch_share", "{:.1%}"),
]


def table(dirs: list[Path]) -> str:
    lines = ["| run | policy | " + " | ".join(c[0] for c in COLUMNS) + " |", "|---|---|" + "---|" * len(COLUMNS)]
    for d in dirs:
        rep = json.loads((d / "report.json").read_text())
        reports = rep.get("policies", {rep.get("policy", "?"): rep})
        for name, r in reports.items():
            label = "actors" if name == "learned" else "planner"
            cells = [("" if r.get(k) is None else f.format(r[k])) for _, k, f in COLUMNS]
            lines.append(f"| {d.name} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(run: Path, out: Path, policy: str = "learned") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z = np.load(run / "trajectories.npz")
    pos, tgt = z[f"{policy}/position"] / 1000.0, z[f"{policy}/assigned_target"] / 1000.0  # [R, T+1, N, .]
    lost = z[f"{policy}/lost"]  # [R, T+1, N]
    changed = np.abs(np.diff(tgt, axis=1)).sum(-1) > 1.0  # [R, T, N]: target changed after state t
    rounds = np.flatnonzero(changed.any((1, 2)))
    if rounds.size == 0:
        raise SystemExit(f"{run}: no reassignment in any round")
    r = int(rounds[np.argmax(changed[rounds].sum((1, 2)))])  # the round with the most retargeted aircraft
    t_r = int(np.flatnonzero(changed[r].any(-1))[0]) + 1  # the state from which the new targets are flown
    dt = float(z["dt"])
    tset, values = z["target_set"][r] / 1000.0, z["target_values"][r]
    moved = changed[r].any(0)
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.6), sharex=True, sharey=True)
    colors = plt.get_cmap("tab20").colors[::2] + plt.get_cmap("tab20").colors[1::2]  # 20 distinct colours
    for ax, (a, b), title in (
        (axes[0], (0, t_r), f"before: launch to {t_r * dt:.0f} s"),
        (axes[1], (t_r, pos.shape[1] - 1), f"after: {t_r * dt:.0f} s to t_f"),
    ):
        for i in range(pos.shape[2]):
            col = colors[i % len(colors)]
            alive_to = b if not lost[r, b, i] else int(np.argmax(lost[r, :, i]))
            seg = pos[r, a : max(alive_to, a) + 1, i]
            ax.plot(seg[:, 0], seg[:, 1], color=col, lw=2.2 if moved[i] else 1.0)
            if lost[r, b, i]:
                ax.scatter(
                    *pos[r, alive_to, i, :2],
                    marker="X",
                    s=90,
                    color="k",
                    zorder=4,
                    label="lost aircraft" if i == int(np.argmax(lost[r, b])) else None,
                )
                continue
            if moved[i]:  # from where it stood at the first reassignment to its target before, and its final one
                aim = tgt[r, a if a == 0 else -1, i]
                ax.plot([pos[r, t_r, i, 0], aim[0]], [pos[r, t_r, i, 1], aim[1]], "--", color=col, lw=1.2)
        ax.scatter(
            tset[:, 0],
            tset[:, 1],
            marker="s",
            s=25 + 12 * values,
            facecolors="none",
            edgecolors="k",
            label="targets (size: value)",
        )
        for (x, y), v in zip(tset, values):
            ax.annotate(f"{v:g}", (x, y), textcoords="offset points", xytext=(5, 4), fontsize=7)
        ax.set_title(title)
        ax.set_xlabel("x (km)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (km)")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(
        f"{run.name} ({policy}), round {r}: {int(moved.sum())} aircraft retargeted in flight (thick); "
        f"dashed: from where each stood at {t_r * dt:.0f} s to its target before, and to its final one"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"{out}: round {r}, reassignment at {t_r * dt:.0f} s, {int(moved.sum())} aircraft retargeted")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", type=Path, nargs="+")
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--policy", default="learned", help="learned or baseline: whose tracks the figure shows")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/reassignment.png"))
    args = ap.parse_args()
    if args.table:
        print(table(args.table))
    if args.figure:
        figure(args.figure, args.out, args.policy)


if __name__ == "__main__":
    main()
