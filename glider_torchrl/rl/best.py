"""best_actors.pt: the actors of the periodic evaluation (scenarios apart from the test's) with the lowest
validation score, km of mean miss plus `best_safety_km` per colliding pair or aircraft out per round."""

from __future__ import annotations

import math
from pathlib import Path

from .checkpoint import atomic_save


def selection_score(metrics: dict, safety_km: float) -> float:
    """Lower is better: mean miss (km) + safety_km x (colliding pairs + aircraft out of the area) per round."""
    unsafe = (metrics["collisions"] + metrics["out_of_area"]) / max(metrics["rounds"], 1)
    return float(metrics["mean_miss_km"] + safety_km * unsafe)


class BestActors:
    def __init__(self, path: Path, safety_km: float, score: float = math.inf, episodes: int | None = None):
        self.path, self.safety_km, self.score, self.episodes = Path(path), float(safety_km), score, episodes

    def offer(self, metrics: dict, payload: dict, episodes: int) -> bool:
        """Save `payload` (an actors.pt) where `metrics` scores below the best so far; True if it did."""
        score = selection_score(metrics, self.safety_km)
        if score >= self.score:
            return False
        self.score, self.episodes = score, episodes
        scalars = {k: v for k, v in metrics.items() if isinstance(v, (int, float))}
        atomic_save(payload | {"selection": {"score": score, "eval": scalars}}, self.path)
        return True
