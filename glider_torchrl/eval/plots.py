"""Figures of an evaluation (matplotlib PNG): the paper's Figs. 6-8 and miss distributions."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _km(a):
    return np.asarray(a) / 1000.0


def trajectories_3d(path: Path, traj: dict, round_idx: int, title: str) -> None:
    pos = _km(traj["position"][:, round_idx])  # [T+1, N, 3]
    tgt = _km(traj["target"][round_idx])
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    for i in range(pos.shape[1]):
        ax.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], lw=1.2)
    ax.scatter(tgt[:, 0], tgt[:, 1], np.zeros(len(tgt)), marker="x", c="k", s=40, label="targets")
    ax.scatter(pos[0, :, 0], pos[0, :, 1], pos[0, :, 2], marker="o", c="tab:green", s=15, label="launch")
    ax.set_xlabel("x (km)"), ax.set_ylabel("y (km)"), ax.set_zlabel("z (km)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ground_tracks(path: Path, tracks: dict[str, dict], round_idx: int, space, title: str) -> None:
    fig, ax = plt.subplots(figsize=(9, 6.5))
    styles = {"learned": "-", "baseline": "--"}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for name, traj in tracks.items():
        pos = _km(traj["position"][:, round_idx])
        for i in range(pos.shape[1]):
            ax.plot(
                pos[:, i, 0],
                pos[:, i, 1],
                styles.get(name, "-"),
                color=colors[i % len(colors)],
                lw=1.2,
                label=name if i == 0 else None,
            )
    first = next(iter(tracks.values()))
    tgt = _km(first["target"][round_idx])
    start = _km(first["position"][0, round_idx])
    ax.scatter(tgt[:, 0], tgt[:, 1], marker="x", c="k", s=50, label="targets", zorder=3)
    ax.scatter(start[:, 0], start[:, 1], marker="o", c="tab:green", s=20, label="launch", zorder=3)
    ax.add_patch(plt.Rectangle((0, 0), space[0] / 1000, space[1] / 1000, fill=False, ls=":", color="gray"))
    ax.set_xlim(-3, space[0] / 1000 + 3), ax.set_ylim(-3, space[1] / 1000 + 3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)"), ax.set_ylabel("y (km)"), ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def wind_speed(path: Path, traj: dict, round_idx: int, dt: float, title: str) -> None:
    w = np.asarray(traj["wind"][:, round_idx])  # [T+1, N, 2]
    speed = np.linalg.norm(w, axis=-1)
    t = np.arange(speed.shape[0]) * dt
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(speed.shape[1]):
        ax.plot(t, speed[:, i], lw=1, label=f"aircraft {i}")
    ax.set_xlabel("time (s)"), ax.set_ylabel("wind speed (m/s)"), ax.set_title(title)
    ax.legend(ncol=4, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def miss_distribution(path: Path, misses: dict[str, np.ndarray], hit_km: float) -> None:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, m in misses.items():
        m = np.sort(np.asarray(m).reshape(-1))
        ax1.hist(m, bins=40, alpha=0.6, label=f"{name} (mean {m.mean():.2f} km)")
        ax2.plot(m, np.arange(1, len(m) + 1) / len(m), label=name)
    for ax in (ax1, ax2):
        ax.axvline(hit_km, color="r", ls=":", label=f"hit threshold {hit_km:g} km")
        ax.set_xlabel("terminal miss D_f (km)")
        ax.legend(fontsize=8)
    ax1.set_ylabel("aircraft"), ax1.set_title("miss distance histogram")
    ax2.set_ylabel("fraction of aircraft"), ax2.set_title("miss distance CDF")
    ax2.set_xscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def make_all(out_dir: Path, trajs: dict[str, dict], env, round_idx: int = 0) -> list[Path]:
    out_dir = Path(out_dir)
    written = []
    space = (env.cfg.space_x, env.cfg.space_y)
    for name, traj in trajs.items():
        p3, p2, pw = (out_dir / f"{name}_{k}.png" for k in ("trajectories_3d", "ground_tracks", "wind_speed"))
        miss = np.asarray(traj["miss_km"][round_idx])
        trajectories_3d(
            p3, traj, round_idx, f"{name}: 3D trajectories, round {round_idx} (mean miss {miss.mean():.2f} km)"
        )
        ground_tracks(p2, {name: traj}, round_idx, space, f"{name}: ground tracks, round {round_idx}")
        wind_speed(pw, traj, round_idx, env.cfg.dt, f"wind speed at each aircraft, round {round_idx}")
        written += [p3, p2, pw]
    pm = out_dir / "miss_distribution.png"
    miss_distribution(pm, {n: t["miss_km"] for n, t in trajs.items()}, env.reward_cfg.hit_km)
    written.append(pm)
    if len(trajs) > 1:
        po = out_dir / "overlay_ground_tracks.png"
        ground_tracks(po, trajs, round_idx, space, f"learned (solid) vs baseline (dashed), round {round_idx}")
        written.append(po)
    return written


def read_progress(run_dir: Path) -> dict[str, np.ndarray]:
    """A run's progress.csv as columns (float; NaN where a row has no value, e.g. eval/* between evaluations)."""
    import csv

    with open(Path(run_dir) / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{run_dir}/progress.csv has no rows")

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):  # empty, or the text of the stage column
            return np.nan

    return {k: np.array([num(r.get(k)) for r in rows]) for k in rows[0]}


def learning_curves(
    path: Path,
    runs: dict[str, Path],
    hit_km: float = 5.0,
    paper: dict | None = None,
    levels: dict[str, float] | None = None,
) -> None:
    """Deterministic evaluation miss and hit rate (eval/* of progress.csv) of several runs, against
    episodes (left) and training wall-clock (right), with the paper's figures as dashed lines; and a
    third row, colliding pairs and aircraft out of the area per evaluation, where the runs log them.
    levels: name -> mean miss (km) drawn as a dotted line (e.g. the planner on the same evaluation scenarios);
    where a run has two stages, a thin vertical line marks where its MADDPG stage starts."""
    progress = {name: read_progress(run) for name, run in runs.items()}
    safety = any("eval/collisions" in p for p in progress.values())
    switch = any(np.isfinite(p.get("eval/switch_share", np.array([np.nan]))).any() for p in progress.values())
    rows = 2 + safety + switch
    fig, axes = plt.subplots(rows, 2, figsize=(12, 3.4 * rows), sharey="row")
    for (name, p), color in zip(progress.items(), plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4):
        ok = np.isfinite(p["eval/mean_miss_km"])
        for col, xkey, xlabel in (
            (0, "episodes", "training episodes"),
            (1, "wall_time_s", "training wall-clock (min)"),
        ):
            x = p[xkey][ok] / (60.0 if xkey == "wall_time_s" else 1.0)
            axes[0, col].plot(x, p["eval/mean_miss_km"][ok], label=name, color=color)
            if "eval/mean_miss_km_no_switch" in p and np.isfinite(p["eval/mean_miss_km_no_switch"][ok]).any():
                axes[0, col].plot(
                    x, p["eval/mean_miss_km_no_switch"][ok], ls="--", color=color, label=f"{name}: planner switch off"
                )
            axes[1, col].plot(x, 100 * p["eval/hit_rate"][ok], label=name, color=color)
            if safety and "eval/collisions" in p:
                axes[2, col].plot(x, p["eval/collisions"][ok], label=f"{name}: colliding pairs", color=color)
                axes[2, col].plot(x, p["eval/out_of_area"][ok], ls=":", label=f"{name}: out of area", color=color)
                if "eval/collisions_no_switch" in p and np.isfinite(p["eval/collisions_no_switch"][ok]).any():
                    axes[2, col].plot(
                        x,
                        p["eval/collisions_no_switch"][ok],
                        ls="--",
                        color=color,
                        label=f"{name}: colliding pairs, planner switch off",
                    )
            if switch and "eval/switch_share" in p:
                axes[3, col].plot(x, 100 * p["eval/switch_share"][ok], label=name, color=color)
            axes[-1, col].set_xlabel(xlabel)
            if "stage" in p:  # read as float: NaN for the text; the MADDPG stage starts after the teacher's rows
                first = _stage_start(runs[name])
                if first is not None:
                    for r in range(rows):
                        axes[r, col].axvline(
                            p[xkey][first] / (60.0 if xkey == "wall_time_s" else 1.0), color=color, lw=0.6, ls=":"
                        )
    for col in (0, 1):
        for (label, km), ls in zip((levels or {}).items(), (":", "-.", "--")):
            axes[0, col].axhline(km, color="0.4", ls=ls, lw=1.2, label=f"{label} ({km:.3f} km)")
        if paper:
            axes[0, col].axhline(paper["mean_miss_km"], color="k", ls="--", lw=1, label="paper (2.1 km)")
            axes[1, col].axhline(100 * paper["hit_rate"], color="k", ls="--", lw=1, label="paper (96.6%)")
        axes[0, col].set_yscale("log")
        axes[0, col].grid(True, which="both", alpha=0.3)
        axes[1, col].grid(True, alpha=0.3)
        axes[1, col].set_ylim(0, 101)
        for r in range(2, rows):
            axes[r, col].grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("eval mean miss (km, log)")
    axes[1, 0].set_ylabel(f"eval hit rate (% within {hit_km:g} km)")
    axes[0, 1].legend(fontsize=8)
    if safety:
        axes[2, 0].set_ylabel("per evaluation (all rounds)")
        axes[2, 1].legend(fontsize=7)
    if switch:
        axes[3, 0].set_ylabel("aircraft the planner switch flew (%)")
    fig.suptitle("learning curves: deterministic evaluation on fixed scenarios during training")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _stage_start(run_dir: Path) -> int | None:
    """The row index of a run's last teacher row (the MADDPG stage starts after it), None for one stage."""
    import csv

    with open(Path(run_dir) / "progress.csv", newline="") as f:
        stages = [r.get("stage") for r in csv.DictReader(f)]
    if "teacher" not in stages or "maddpg" not in stages:
        return None
    return max(i for i, s in enumerate(stages) if s == "teacher")


def main(argv=None) -> int:
    """python -m glider_torchrl.eval.plots curves OUT.png NAME=RUN_DIR [NAME=RUN_DIR ...] [@LABEL=KM ...]
    (@LABEL=KM: a reference mean miss drawn as a line, e.g. "@planner=0.102")"""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 3 or args[0] != "curves" or any("=" not in a for a in args[2:]):
        print(main.__doc__, file=sys.stderr)
        return 2
    from .report import PAPER

    runs = dict(a.split("=", 1) for a in args[2:] if not a.startswith("@"))
    levels = {k[1:]: float(v) for k, v in (a.split("=", 1) for a in args[2:] if a.startswith("@"))}
    learning_curves(Path(args[1]), {k: Path(v) for k, v in runs.items()}, paper=PAPER, levels=levels)
    print(f"wrote {args[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
