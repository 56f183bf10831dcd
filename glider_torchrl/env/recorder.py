"""Whole trajectories of every cluster (env.record=true): the env's state after each reset and decision."""

from __future__ import annotations

import torch


class Recorder:
    def __init__(self):
        self.steps: list[dict] = []

    def add(self, env, a: torch.Tensor, wind) -> None:
        """The state of `env` (a GliderClusterEnv) now; a: the action that led to it; wind: (wx, wy) there (m/s)."""
        wx, wy = wind
        self.steps.append(
            {
                "position": torch.stack([env.x, env.y, env.z], -1).cpu(),
                "heading": env.phi.cpu(),
                "yaw_rate": env.r.cpu(),
                "action": a.cpu(),
                "wind": torch.stack([wx, wy], -1).cpu(),
                "assigned_target": torch.stack([env.xf, env.yf], -1).cpu(),
                "lost": env.lost.cpu(),
            }
        )

    def retarget(self, env) -> None:
        """The state just recorded is flown on to the targets `env` now holds."""
        if self.steps:
            self.steps[-1]["assigned_target"] = torch.stack([env.xf, env.yf], -1).cpu()

    def trajectory(self, env) -> dict:
        """Recorded steps stacked on a time axis: position [T+1, B, N, 3] (m), heading (rad),
        yaw_rate (rad/s), action (normalised; entry t is the action that led to state t, entry 0 is 0),
        wind [T+1, B, N, 2] (m/s, at each aircraft), assigned_target [T+1, B, N, 2] (m, the target each flies
        to from state t), lost [T+1, B, N]; target [B, N, 2] (m, the final assignment's), target_set [B, M, 2]
        (m), target_values [B, M], target_index [B, N] (the set member each flew to last), dt (s)."""
        out = {k: torch.stack([s[k] for s in self.steps]) for k in self.steps[0]}
        out["target"] = torch.stack([env.xf, env.yf], -1).cpu()
        out["target_set"], out["target_values"] = env.targets.cpu(), env.values.cpu()
        out["target_index"] = env.target_index.cpu()
        out["dt"] = env.cfg.dt
        return out
