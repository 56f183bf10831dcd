"""The planner's conflict map as an onboard observation: where each way out leads.

For every aircraft, the classical planner (guidance.planner) flies each of its candidate turn-ons to its
horizon against every other aircraft of the datalink, each predicted flying the law to its own target, and
reports the conflict depth of each plan, (radius - closest approach) / radius, 0 where clear; with the pass
sense a plan passing a neighbour within three radii on the other side than the straight-on plan counts as a
conflict as deep as its pass is wide, so the depth runs from 0 to 3. It is
computed on the aircraft's own observation and datalink, batched over every aircraft of every cluster, and
written, with each plan's regret (its cost above the cheapest plan's: the planner's choice made visible), as
("agents", "conflict_map") [B, N, 2 plans] after each reset and step.

With `choice` (the actors of teacher=planner), two columns follow: the classical planner's own action, the
baseline's whole decision (its finer grid around the cheapest coarse plan, then its reflex layers), and that plan's
turn-on (rad). The coarse plans are the map's own, so the choice costs the finer grid and the reflexes only.

The map is what the actors of teacher=planner and teacher=dagger read beside their observation: from the depths
a network learns the planner's avoidance, and from the regrets its precision (docs/results.md, "Actors taught by
the planner").
"""

from __future__ import annotations

import torch
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..env.decoded import view
from ..env.observation import Layout
from ..keys import LINK, MAP, OBS, OWN, SEEN
from .gains import PlannerGains, ReflexGains
from .planner import Planner, compiled_planner
from .reflexes import Reflexes

CHOICE = 2  # columns after the depths and regrets with `choice`: the planner's action, its turn-on (rad)


def choice_action(cmap: torch.Tensor) -> torch.Tensor:
    """The planner's own action [...] from a map with `choice` [..., 2 plans + CHOICE]."""
    return cmap[..., -CHOICE]


def depths_regrets(cmap: torch.Tensor, plans: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The depths and regrets [..., plans] each, of a map with or without the choice."""
    return cmap[..., :plans], cmap[..., plans : 2 * plans]


class ConflictMap(Transform):
    def __init__(
        self,
        layout: Layout,
        datalink: Layout,
        gains: PlannerGains,
        compile: bool = False,
        choice: ReflexGains | None = None,
    ):
        """choice: the reflex gains of the planner's own action, appended to the map (None: the map alone)."""
        super().__init__(in_keys=[], out_keys=[])
        if datalink is None:
            raise ValueError("ConflictMap needs the datalink: build the env with GliderClusterEnv(datalink=True)")
        if gains.avoid_m <= 0:
            raise ValueError(f"ConflictMap: avoid_m={gains.avoid_m} is invalid: allowed range is > 0 m")
        self.layout, self.datalink = layout, datalink
        self.planner = compiled_planner(layout.cfg, gains) if compile else Planner(layout.cfg, gains)
        self.reflexes = None if choice is None else Reflexes(layout.cfg, choice)
        self.nominal = self.planner.straight

    REGRET_CAP = 5.0  # cost units (km of predicted miss): beyond it a plan is simply bad

    @property
    def plans(self) -> int:
        return int(self.planner.deltas.numel())

    @property
    def width(self) -> int:
        return 2 * self.plans + (CHOICE if self.reflexes is not None else 0)

    @torch.no_grad()
    def conflict_map(self, st: dict, nb: dict, seen: dict | None = None) -> torch.Tensor:
        """The decoded own state and datalink tracks (env.decoded: OWN, LINK) [..., N] -> [..., N, 2 plans]: the
        conflict depth in [0, 3] of each candidate turn-on, then its regret, its cost above the cheapest plan's
        (guidance.planner's cost: km of predicted miss and the penalties), capped at REGRET_CAP. With `choice`,
        then the planner's action and turn-on (its reflexes read `seen`, the observation's tracks: SEEN)."""
        x = st["x"]
        d = self.planner.turn_ons(x).expand(*x.shape, -1)
        a, best, _, close, cost = self.planner.evaluate(st, nb, d, nominal_plan=self.nominal)
        regret = (cost - cost.amin(-1, keepdim=True)).clamp_max(self.REGRET_CAP)
        if self.reflexes is None:
            return torch.cat([close, regret], -1)
        a, turn = self.planner.refine(st, nb, a, best)
        a = self.reflexes(st, seen, a)
        return torch.cat([close, regret, a.unsqueeze(-1), turn.unsqueeze(-1)], -1)

    def _call(self, next_tensordict):
        v = view(next_tensordict, self.layout, self.datalink)
        next_tensordict.set(MAP, self.conflict_map(v[OWN], v[LINK], v.get(SEEN)))
        return next_tensordict

    def forward(self, tensordict):  # offline use: the map of a decoded step
        return self._call(tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        obs = observation_spec[OBS]
        observation_spec[MAP] = Unbounded(shape=obs.shape[:-1] + (self.width,), device=obs.device)
        return observation_spec
