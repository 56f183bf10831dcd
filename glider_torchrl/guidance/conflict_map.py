"""The planner's conflict map as an onboard observation: where each way out leads.

For every aircraft, the classical planner (guidance.planner) flies each of its candidate turn-ons to its
horizon against every other aircraft of the datalink, each predicted flying the law to its own target, and
reports the conflict depth of each plan, (radius - closest approach) / radius, 0 where clear; with the pass
sense a plan passing a neighbour within three radii on the other side than the straight-on plan counts as a
conflict as deep as its pass is wide, so the depth runs from 0 to 3. It is
computed on the aircraft's own observation and datalink, batched over every aircraft of every cluster, and
written as ("agents", "conflict_map") [B, N, plans] after each reset and step.

The map is an input a network can learn avoidance from (measured by behaviour cloning of the planner:
without it, 97-111 colliding pairs per 100 rounds, the rate without avoidance; with it, 4-8); it is not yet
read by the default actors.
"""
from __future__ import annotations

import torch
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..env.cluster import DATALINK, OBS
from ..env.observation import Layout
from .gains import PlannerGains
from .planner import Planner
from .policy import tracks

MAP = ("agents", "conflict_map")


class ConflictMap(Transform):
    def __init__(self, layout: Layout, datalink: Layout, gains: PlannerGains, compile: bool = False):
        super().__init__(in_keys=[], out_keys=[])
        if datalink is None:
            raise ValueError("ConflictMap needs the datalink: build the env with GliderClusterEnv(datalink=True)")
        if gains.avoid_m <= 0:
            raise ValueError(f"ConflictMap: avoid_m={gains.avoid_m} is invalid: allowed range is > 0 m")
        self.layout, self.datalink, self.planner = layout, datalink, Planner(layout.cfg, gains)
        self.nominal = int(self.planner.deltas.abs().argmin())  # the straight-on plan: the pass sense's reference
        if compile:
            self.planner.compile()

    @property
    def plans(self) -> int:
        return int(self.planner.deltas.numel())

    @torch.no_grad()
    def conflict_map(self, obs: torch.Tensor, datalink: torch.Tensor) -> torch.Tensor:
        """[..., N, obs_dim], [..., N, D] -> [..., N, plans] conflict depth in [0, 3] of each candidate turn-on."""
        st = self.layout.own_state(obs)
        nb = tracks(self.datalink, datalink, self.layout.ground_velocity(obs))
        d = self.planner.deltas.to(obs.device, obs.dtype).expand(*st["x"].shape, -1)
        return self.planner.evaluate(st, nb, d, nominal_plan=self.nominal)[3]

    def _call(self, next_tensordict):
        next_tensordict.set(MAP, self.conflict_map(next_tensordict.get(OBS), next_tensordict.get(DATALINK)))
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        obs = observation_spec[OBS]
        observation_spec[MAP] = Unbounded(shape=obs.shape[:-1] + (self.plans,), device=obs.device)
        return observation_spec
