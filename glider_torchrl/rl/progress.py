"""progress.csv: one row per iteration, the learning curve a person plots (`glider_torchrl.eval.plots`)."""

from __future__ import annotations

import csv
from pathlib import Path

FIELDS = [
    "iteration",
    "stage",
    "episodes",
    "wall_time_s",
    "train/mean_miss_km",
    "train/hit_rate",
    "train/episode_return",
    "eval/mean_miss_km",
    "eval/hit_rate",
    "eval/max_miss_km",
    "eval/collisions",
    "eval/out_of_area",
    # where the planner switch flies: the share of aircraft it flew, and the actors alone behind the geofence
    "eval/switch_share",
    "eval/collisions_no_switch",
    "eval/mean_miss_km_no_switch",
    "eval/hit_rate_no_switch",
    # the tail: the share of aircraft missing by more than 1 km, what they add to the mean, the mean of the rest
    "eval/tail_share",
    "eval/tail_add_km",
    "eval/body_mean_km",
    "eval/tail_share_no_switch",
    "eval/tail_add_km_no_switch",
    "eval/body_mean_km_no_switch",
    "eval/control_effort",
    "train/critic_only",
    "loss/critic",
    "loss/actor",
    "loss/q_mean",
]


class ProgressFile:
    """Appends rows of FIELDS; a run resumed from an earlier version of the project keeps its own columns."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.fields = FIELDS
        if self.path.exists():
            with open(self.path, newline="") as f:
                self.fields = next(csv.reader(f), None) or FIELDS

    def append(self, row: dict) -> None:
        new = not self.path.exists()
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)

    def truncate(self, iteration: int) -> None:
        """Drop the rows logged after `iteration` (a resume continues from the checkpoint of that iteration)."""
        if not self.path.exists():
            return
        with open(self.path, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows:
            with open(self.path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
                w.writeheader()
                w.writerows([r for r in rows if int(r["iteration"]) <= iteration])
