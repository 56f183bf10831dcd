"""The onboard planner switch: runtime assurance by the classical planner.

The policy's action is checked for a recovery: the classical planner's plans (guidance.planner) that fly it
for one decision, then turn on by each coarse delta and follow the range-excess law to t_f. Where the best of
them comes deeper within `switch_m` of a neighbour over `switch_s` than the planner's own choice does
(each neighbour, from the datalink, predicted flying the law to its own target; conflicts kept on the side the
nominal paths pass), the planner's cheapest plan flies that decision instead, and, latched, every later
decision of that aircraft to t_f. Each aircraft checks on its own observation and datalink. The reference is
the planner's own choice, not "the action, then the law" (which fails any avoidance in progress) nor the
clearest plan (which the planner trades for miss): so the planner flown as pilot is rarely switched.

Keys: ("agents", "switched") [B, N, 1], the latch (the switch has flown this aircraft; False after a reset
of its cluster), and ("agents", "switch_active") [B, N, 1], the switch flew this decision.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from ..env.cluster import reset_mask
from ..env.decoded import view
from ..env.observation import Layout
from ..guidance.conflict_map import depths_regrets
from ..guidance.gains import PLANNER, LawGains, PlannerGains
from ..guidance.planner import Planner, compiled_planner
from ..keys import LATCH, LINK, MAP, OWN, SWITCH_ACTIVE
from .layer import ActionLayer


class SwitchLatch(ActionLayer):
    """The switch's flag and its latch (module docstring: keys), for any layer that decides the switch."""

    flag_keys = (SWITCH_ACTIVE,)

    def _step(self, tensordict, next_tensordict):
        next_tensordict = super()._step(tensordict, next_tensordict)
        latch = tensordict.get(LATCH) | tensordict.get(SWITCH_ACTIVE)
        next_tensordict.set(LATCH, latch)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        previous = None if tensordict is None else tensordict.get(LATCH, None)
        tensordict_reset = super()._reset(tensordict, tensordict_reset)
        latch = tensordict_reset.get(SWITCH_ACTIVE).clone()  # False
        if previous is not None:
            keep = ~reset_mask(tensordict, latch.shape[0], latch.device)
            latch[keep] = previous[keep]
        tensordict_reset.set(LATCH, latch)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec):
        observation_spec = super().transform_observation_spec(observation_spec)
        observation_spec[LATCH] = observation_spec[SWITCH_ACTIVE].clone()
        return observation_spec


class PlannerSwitch(SwitchLatch):
    def __init__(
        self,
        layout: Layout,
        datalink: Layout,
        switch_m: float,
        switch_s: float,
        compile: bool = False,
        read_map: bool = False,
        gains: PlannerGains = PLANNER,
    ):
        """gains: the planner's (its radius and horizon are switch_m, switch_s); read_map: take the planner's own
        choice from ("agents", "conflict_map") (a ConflictMap of the same gains in the stack) instead of
        predicting it again: the same decisions, half the plans."""
        super().__init__()
        self.read_map = read_map
        if datalink is None:
            raise ValueError("PlannerSwitch needs the datalink: build the env with GliderClusterEnv(datalink=True)")
        self.layout, self.datalink = layout, datalink
        # the planner's: neighbours flown to their own targets (intent), each conflict kept on its nominal side
        own = replace(gains, avoid_m=switch_m, avoid_horizon_s=switch_s)
        self.planner = compiled_planner(layout.cfg, own) if compile else Planner(layout.cfg, own, LawGains())

    def rewrite(self, td, a):
        v = view(td, self.layout, self.datalink)
        out, fly = self.decide(
            v[OWN], v[LINK], a, td.get(LATCH).squeeze(-1), td.get(MAP).to(a.dtype) if self.read_map else None
        )
        return out, {SWITCH_ACTIVE: fly}

    def decide(self, st: dict, nb: dict, a: torch.Tensor, latch: torch.Tensor, cmap: torch.Tensor | None = None):
        """The action flown [...] and whether the planner flew it [...] bool, from the decoded own state and
        datalink tracks (env.decoded), the policy's action, the latch, and with `read_map` the conflict map. The
        one decision of the transform and of the exported onboard step (deploy.step)."""
        fly = latch
        if self.datalink.k > 0:
            # two stages: the recoveries from the policy's action for every aircraft, then the whole predictor
            # only for the aircraft without one or latched (a few percent of decisions)
            chosen = None
            if cmap is not None:  # depths, then regrets: the chosen plan is the one of zero regret
                depth, regret = depths_regrets(cmap, self.planner.deltas.numel())
                chosen = torch.gather(depth, -1, regret.argmin(-1, keepdim=True)).squeeze(-1)
            fly = fly | self.planner.conflict(st, nb, a, chosen)
        if self.planner.traced:  # a graph (deploy.step): the recovery predicted for every row, flown where needed;
            # where no row flies, predicted to t_go = 0 (its time loop runs no step, and its result is not flown)
            idle = dict(st, t_go=torch.where(fly.any(), st["t_go"], torch.zeros_like(st["t_go"])))
            return torch.where(fly, self.planner.with_first(idle, nb, a), a), fly
        out = a
        if bool(fly.any()):  # in one flat batch
            out = a.clone()
            out[fly] = self.planner.with_first(
                {k: v[fly] for k, v in st.items()}, {k: v[fly] for k, v in nb.items()}, a[fly]
            )
        return out, fly
