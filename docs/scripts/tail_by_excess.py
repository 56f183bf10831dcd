"""Mean miss and the >1 km tail by each aircraft's range excess at launch, from evaluations' trajectories.npz.

    python docs/scripts/tail_by_excess.py DIR [DIR ...]     (DIR: a `python evaluate.py` output directory)

The range excess at launch is E0 = v_xy t_f - |target - wind(0) t_f - position(0)| (km): the air path beyond the
distance to the wind-corrected aim point that the aircraft must burn (guidance.law). One JSON line per policy.
"""

import json
import sys
from pathlib import Path

import numpy as np

BANDS = ((0.0, 10.0), (10.0, 13.0), (13.0, 14.0), (14.0, 1e9))  # km of E0


def main(dirs) -> None:
    for d in dirs:
        z = np.load(Path(d) / "trajectories.npz")
        v, tf = float(z["scenario/v_xy"]), float(z["scenario/t_f"])
        for name in sorted({k.split("/")[0] for k in z.files if k.endswith("/miss_km")}):
            pos, wind, tgt = z[f"{name}/position"][:, 0, :, :2], z[f"{name}/wind"][:, 0], z[f"{name}/target"]
            e0 = (v * tf - np.hypot(*(tgt - wind * tf - pos).transpose(2, 0, 1))) / 1000.0
            miss = z[f"{name}/miss_km"]
            row = {
                "dir": str(d),
                "policy": name,
                "mean_miss_km": round(float(miss.mean()), 4),
                "tail_e0_km": sorted(round(float(e), 1) for e in e0[miss > 1.0]),
            }
            for lo, hi in BANDS:
                sel = (e0 >= lo) & (e0 < hi)
                key = f"e0_{lo:g}_{hi:g}" if hi < 1e9 else f"e0_{lo:g}_up"
                row[key] = {
                    "aircraft": int(sel.sum()),
                    "mean_miss_km": round(float(miss[sel].mean()), 4),
                    "beyond_1km": int((miss[sel] > 1.0).sum()),
                }
            print(json.dumps(row))


if __name__ == "__main__":
    main(sys.argv[1:])
