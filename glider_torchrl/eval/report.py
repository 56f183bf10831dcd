"""The evaluation report: the paper's table beside ours (report.md) and the flown tracks (trajectories.npz)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PAPER = {"mean_miss_km": 2.1, "min_miss_km": 0.06, "max_miss_km": 6.3, "hit_rate": 0.966}
REPORT_ROWS = [
    ("mean miss (km)", "mean_miss_km"),
    ("median miss (km)", "median_miss_km"),
    ("p95 miss (km)", "p95_miss_km"),
    ("aircraft missing by > 1 km (share)", "tail_share"),
    ("  what they add to the mean (km)", "tail_add_km"),
    ("  mean miss of the rest (km)", "body_mean_km"),
    ("min miss (km)", "min_miss_km"),
    ("max miss (km)", "max_miss_km"),
    ("hit rate (<= 5 km)", "hit_rate"),
    ("hit rate (<= 1 km)", "hit_rate_1km"),
    ("density (aircraft per 1000 km^2 of task space)", "density_per_1000km2"),
    ("collisions (pairs)", "collisions"),
    ("min separation (km)", "min_separation_km"),
    ("closest approach per aircraft, p1 (km)", "closest_approach_p1_km"),
    ("closest approach per aircraft, p5 (km)", "closest_approach_p5_km"),
    ("closest approach per aircraft, median (km)", "closest_approach_median_km"),
    ("control |a| per decision (Eq. 7)", "control_abs"),
    ("control |a - a_prev| per decision (Eq. 7)", "control_rate"),
    ("out of area (aircraft)", "out_of_area"),
    ("decision latency (ms)", "decision_latency_ms"),
    ("geofence overrides (share of decisions)", "geofence_override_share"),
    ("aircraft the planner switch flew", "switched_aircraft"),
    ("  share of aircraft", "switch_share"),
    ("  share of decisions", "switch_decision_share"),
    ("  their mean miss (km)", "switched_mean_miss_km"),
    ("  the others' mean miss (km)", "unswitched_mean_miss_km"),
    ("separation layer overrides (share of decisions)", "separation_decision_share"),
    ("  share of aircraft", "separation_share"),
    ("mission success (targets reached <= 5 km)", "mission_success"),
    ("target value reached", "value_success"),
    ("target value uncovered", "value_uncovered"),
    ("mean miss of the covered targets (km)", "covered_mean_miss_km"),
    ("aircraft lost", "lost_aircraft"),
    ("reassignments per round", "reassignments_per_round"),
    ("  aircraft retargeted per round", "retargeted_aircraft_per_round"),
]


def markdown_table(reports: dict[str, dict], difference: dict | None = None) -> str:
    """The report's table, each policy's intervals, and (difference: evaluate.paired_difference) the paired one."""
    names = list(reports)
    lines = ["| metric | paper | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for label, key in REPORT_ROWS:
        if all(key not in reports[n] for n in names):  # the switch's rows only where it flew
            continue
        paper = PAPER.get(key)
        cells = []
        for n in names:
            v = reports[n].get(key)
            cells.append("" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v)))
        lines.append(f"| {label} | {'' if paper is None else paper} | " + " | ".join(cells) + " |")
    for n in names:
        r = reports[n]
        lines.append(
            f"\n{n}: mean miss 95% CI [{r['mean_miss_km_ci95'][0]:.3f}, {r['mean_miss_km_ci95'][1]:.3f}] km, "
            f"hit rate 95% CI [{r['hit_rate_ci95'][0]:.4f}, {r['hit_rate_ci95'][1]:.4f}]"
        )
    if difference is not None:
        lo, hi = difference["ci95"]
        lines.append(f"\nlearned - baseline, mean miss: {difference['mean']:+.3f} km, 95% CI [{lo:+.3f}, {hi:+.3f}]")
    return "\n".join(lines) + "\n"


def save_trajectories(path: Path, trajs: dict[str, dict], env) -> None:
    """trajectories.npz: for each policy P, arrays P/position [R, T+1, N, 3] (m), P/heading (rad),
    P/yaw_rate (rad/s), P/action (normalised, [-1, 1]; entry t led to state t), P/wind [R, T+1, N, 2]
    (m/s at each aircraft), P/miss_km [R, N], P/switched [R, N] (the planner switch flew it at one decision or
    more; with onboard.switch_m > 0), P/assigned_target [R, T+1, N, 2] (m, the target each flies to from
    state t), P/lost [R, T+1, N], P/target [R, N, 2] (m, the final assignment's); plus target [R, N, 2] (m, the
    first policy's), target_set [R, M, 2] (m), target_values [R, M], dt (s) and the scenario."""
    out = {}
    for name, tr in trajs.items():
        for k in ("position", "heading", "yaw_rate", "action", "wind", "assigned_target", "lost"):
            out[f"{name}/{k}"] = tr[k].transpose(0, 1).numpy()  # [R, T+1, N, ...]
        out[f"{name}/miss_km"] = tr["miss_km"].numpy()
        out[f"{name}/target"] = tr["target"].numpy()
        if "switched" in tr:
            out[f"{name}/switched"] = tr["switched"].numpy()
    env = getattr(env, "base_env", env)
    first = next(iter(trajs.values()))
    out["target"] = first["target"].numpy()
    out["target_set"], out["target_values"] = first["target_set"].numpy(), first["target_values"].numpy()
    out["dt"] = np.float64(env.cfg.dt)
    out["time_s"] = np.arange(env.max_steps + 1) * env.cfg.dt
    c = env.cfg
    for k in ("v_xy", "v_z", "z0", "u_max", "space_x", "space_y", "space_z", "collision_radius"):
        out[f"scenario/{k}"] = np.float64(getattr(c, k))
    out["scenario/yaw_rate_max"] = np.float64(c.yaw_rate_max)
    out["scenario/t_f"] = np.float64(c.t_f)
    out["scenario/wind_max"] = np.float64(env.wind_cfg.max)
    out["scenario/wind_mode"] = np.array(env.wind_cfg.mode)
    np.savez_compressed(path, **out)
