"""Summary table of a Hydra multirun, written by a Hydra callback at the end of the sweep.

Each run writes `final.json` (its final deterministic evaluation) in its own directory; this
callback gathers them with each run's overrides into `summary.csv` and `summary.md` at the
sweep directory's root. Launching stays with Hydra's launchers (basic, joblib, submitit, ray).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

COLUMNS = [
    "run",
    "overrides",
    "mean_miss_km",
    "body_mean_km",
    "tail_share",
    "max_miss_km",
    "hit_rate",
    "collisions",
    "out_of_area",
    "closest_approach_p5_km",
    "closest_approach_median_km",
    "control_effort",
    "switch_share",
    "mean_miss_km_no_switch",
    "collisions_no_switch",
    "episodes",
    "updates",
    "wall_time_s",
]


def collect(sweep_dir: Path) -> list[dict]:
    rows = []
    for final in sorted(sweep_dir.glob("*/final.json"), key=lambda p: p.parent.name):
        run = final.parent
        data = json.loads(final.read_text())
        ov_file = run / ".hydra" / "overrides.yaml"
        overrides = " ".join(OmegaConf.load(ov_file)) if ov_file.exists() else ""
        rows.append({"run": run.name, "overrides": overrides, **{k: data.get(k) for k in COLUMNS[2:]}})
    return rows


def write_summary(sweep_dir: Path) -> list[dict]:
    sweep_dir = Path(sweep_dir)
    rows = collect(sweep_dir)
    with open(sweep_dir / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else ("" if v is None else str(v))  # noqa: E731
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    (sweep_dir / "summary.md").write_text("\n".join(lines) + "\n")
    return rows


class SweepSummary(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        rows = write_summary(Path(config.hydra.sweep.dir))
        print(f"sweep summary of {len(rows)} run(s): {Path(config.hydra.sweep.dir) / 'summary.md'}")
