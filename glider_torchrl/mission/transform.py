"""The onboard target allocation as a TorchRL transform around the env (env.assignment=launch | dynamic).

At every reset each aircraft solves the cluster's assignment (mission.allocation) from its own copy of the
mission broadcast, ("agents", "mission"), and takes its own row; the env flies it through `retarget`, so the
first observation already shows each aircraft its allocated target and trained actors fly it unchanged.

With `dynamic`, each aircraft solves again at every `every_s` seconds of flight and at the first decision
after an aircraft of its cluster is lost, where each aircraft that changes target costs `switch_km` (hysteresis:
a change must pay for itself, and no churn between assignments of nearly equal cost). An assignment always
covers every target while the cluster has an aircraft for it; with fewer aircraft, the most valuable ones reachable.

Key: ("agents", "retargeted") [B, N, 1], the aircraft changed its target at this decision.
"""

from __future__ import annotations

import torch
from torchrl.data import Categorical
from torchrl.envs.transforms import Transform

from ..env.cluster import reset_mask
from ..env.observation import Layout
from ..keys import MISSION, OBS, RETARGETED
from .allocation import allocate


class TargetAllocation(Transform):
    def __init__(
        self, mission: Layout, wind_max: float, hit_km: float, dynamic: bool, every_s: float, switch_km: float
    ):
        super().__init__(in_keys=[], out_keys=[])
        if mission is None:
            raise ValueError("TargetAllocation needs the mission broadcast: env.assignment=launch or dynamic")
        self.layout, self.cfg = mission, mission.cfg
        self.wind_max, self.hit_km, self.dynamic = float(wind_max), float(hit_km), bool(dynamic)
        self.every = max(1, int(round(every_s / self.cfg.dt)))  # decisions between in-flight allocations
        self.switch_km = float(switch_km)

    @torch.no_grad()
    def decide(self, mission: torch.Tensor, in_flight: bool = False):
        """[B, N, W] -> each aircraft's copy of the assignment [B, N (copy), N], its cost and the cost of the
        assignment flown now [B, N] (km). Every aircraft solves from its own row only."""
        B, N, W = mission.shape
        m = self.layout.mission(mission.reshape(B * N, W))
        index, cost, current = allocate(
            m, self.cfg, self.wind_max, self.hit_km, in_flight, self.switch_km if in_flight else 0.0
        )
        return index.view(B, N, N), cost.view(B, N), current.view(B, N)

    @staticmethod
    def own(copies: torch.Tensor) -> torch.Tensor:
        """[B, N, N] -> [B, N]: each aircraft's own row of its own copy."""
        return copies.diagonal(dim1=-2, dim2=-1)

    def _retarget(self, index: torch.Tensor):
        """The env's command (its public `retarget`): the entries of the step that change with the targets."""
        return self.parent.base_env.retarget(index)

    def flown(self, mission: torch.Tensor) -> torch.Tensor:
        """[B, N, W] -> [B, N]: the assignment flown now, as the broadcast carries it (every copy holds it)."""
        return self.layout.mission(mission[:, 0])["target"]

    def _reset(self, tensordict, tensordict_reset):
        mission = tensordict_reset.get(MISSION)
        mask = reset_mask(tensordict, mission.shape[0], mission.device)
        copies, _, _ = self.decide(mission[mask])  # the clusters that reset only
        index = self.flown(mission)
        index[mask] = self.own(copies)
        tensordict_reset.update(self._retarget(index))
        flag = torch.zeros(tensordict_reset.get(OBS).shape[:-1] + (1,), dtype=torch.bool, device=mission.device)
        tensordict_reset.set(RETARGETED, flag)
        return tensordict_reset

    def _step(self, tensordict, next_tensordict):
        mission = next_tensordict.get(MISSION)
        flag = torch.zeros(mission.shape[:-1], dtype=torch.bool, device=mission.device)
        if self.dynamic:  # each aircraft, on its own row: is this a decision to solve again at?
            m, before = self.layout.mission(mission), self.layout.mission(tensordict.get(MISSION))
            decision = torch.round((self.cfg.t_f - m["t_go"]) / self.cfg.dt).long()  # [B, N]
            newly_lost = (m["lost"] & ~before["lost"]).any(-1)
            due = ((decision % self.every == 0) | newly_lost) & (m["t_go"] > 0.5 * self.cfg.dt)
            clusters = due.any(-1)
            if bool(clusters.any()):
                current = self.flown(mission)
                copies, cost, now = self.decide(mission[clusters], in_flight=True)
                take = due[clusters] & (cost < now - 1e-6)  # each aircraft's own decision on its own copy
                index = current.clone()
                index[clusters] = torch.where(take, self.own(copies), current[clusters])
                flag = index != current
                if bool(flag.any()):
                    next_tensordict.update(self._retarget(index))
        next_tensordict.set(RETARGETED, flag.unsqueeze(-1))
        return next_tensordict

    def transform_observation_spec(self, observation_spec):
        obs = observation_spec[OBS]
        observation_spec[RETARGETED] = Categorical(2, shape=obs.shape[:-1] + (1,), dtype=torch.bool, device=obs.device)
        return observation_spec
