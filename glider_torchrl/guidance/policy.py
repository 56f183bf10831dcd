"""The classical baseline as a TensorDict policy: the planner's action, then the law's reflex layers.

    ("agents", "observation") [..., N, obs_dim] (+ ("agents", "datalink") with PlannerGains.intent)
        -> ("agents", "action") [..., N, 1] in [-1, 1]

Each aircraft reads only its own rows; the wind is never read, only the sensed wind cue.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..env.observation import Layout
from ..keys import ACTION, DATALINK, OBS
from .gains import LawGains, PlannerGains, ReflexGains
from .planner import Planner
from .reflexes import Reflexes


def tracks(layout: Layout, x: torch.Tensor, gv: torch.Tensor) -> dict:
    """The neighbour tracks that `layout` carries in x, with the own ground velocity gv (m/s, [..., 2])."""
    return {**layout.tracks(x), "gv": gv}


class ClassicalPolicy(TensorDictModuleBase):
    """policy=baseline: the range-excess law with its planner over turn-ons and its reflex layers."""

    def __init__(self, layout: Layout, planner: PlannerGains = PlannerGains(), reflexes: ReflexGains = ReflexGains(),
                 law: LawGains = LawGains(), datalink: Layout | None = None):
        super().__init__()
        if planner.intent and datalink is None:
            raise ValueError("PlannerGains.intent=True needs the datalink layout (GliderClusterEnv(datalink=True))")
        self.layout, self.datalink = layout, datalink if planner.intent else None
        self.planner = Planner(layout.cfg, planner, law)
        self.reflexes = Reflexes(layout.cfg, reflexes, law)
        self.in_keys = [OBS] + ([DATALINK] if self.datalink is not None else [])
        self.out_keys = [ACTION]

    @torch.no_grad()
    def act(self, obs: torch.Tensor, datalink: torch.Tensor | None = None) -> torch.Tensor:
        """[..., N, obs_dim] (and [..., N, D]) -> normalised action [..., N]."""
        if obs.shape[-1] != self.layout.width:
            raise ValueError(f"observation has {obs.shape[-1]} features; the layout has {self.layout.width}")
        st = self.layout.own_state(obs)
        gv = self.layout.ground_velocity(obs)
        seen = tracks(self.layout, obs, gv) if self.layout.k else None
        planned = tracks(self.datalink, datalink, gv) if self.datalink is not None else seen
        return self.reflexes(st, seen, self.planner.select(st, planned))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        a = self.act(td.get(OBS), td.get(DATALINK) if self.datalink is not None else None)
        td.set(ACTION, a.unsqueeze(-1))
        return td


# the named classical baselines of `python evaluate.py policy=baseline baseline=<name>`
BASELINES = {
    # the strongest: each neighbour, from the datalink, predicted flying the law to its own target (its
    # intent) to t_f, a 1 km check, and each conflict passed on the side the nominal paths pass
    "planner": PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True),
    # the range-excess law on the observation alone: its 3 nearest neighbours on their yaw rates, 20 s ahead
    "law": PlannerGains(),
}


def baseline_policy(env, name: str = "law") -> ClassicalPolicy:
    """A named classical baseline (BASELINES) for `env` (a GliderClusterEnv or a TransformedEnv around one;
    "planner" needs the env built with datalink=True). Both fly the law's reflex layers."""
    if name not in BASELINES:
        raise ValueError(f"baseline={name!r} is invalid: allowed range is one of {sorted(BASELINES)}")
    base = getattr(env, "base_env", env)
    return ClassicalPolicy(base.layout, BASELINES[name], datalink=base.datalink)
