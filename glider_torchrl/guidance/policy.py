"""The classical baseline as a TensorDict policy: the planner's action, then the law's reflex layers.

    ("agents", "observation") [..., N, obs_dim] (+ ("agents", "datalink") with PlannerGains.intent)
        -> ("agents", "action") [..., N, 1] in [-1, 1]

Each aircraft reads only its own rows; the wind is never read, only the sensed wind cue.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..env.decoded import decode, view
from ..env.observation import Layout
from ..keys import ACTION, DATALINK, LINK, OBS, OWN, SEEN
from .gains import BASELINE_REFLEXES, BASELINES, LawGains, PlannerGains, ReflexGains
from .planner import Planner
from .reflexes import Reflexes


class ClassicalPolicy(TensorDictModuleBase):
    """policy=baseline: the range-excess law with its planner over turn-ons and its reflex layers."""

    def __init__(
        self,
        layout: Layout,
        planner: PlannerGains = PlannerGains(),
        reflexes: ReflexGains = ReflexGains(),
        law: LawGains = LawGains(),
        datalink: Layout | None = None,
    ):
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
        return self.decide(decode(self.layout, self.datalink, obs, datalink))

    def decide(self, dec: dict) -> torch.Tensor:
        """The decoded view (env.decoded) -> normalised action [..., N]."""
        st, seen = dec[OWN], dec.get(SEEN)
        planned = dec[LINK] if self.datalink is not None else seen
        a, _ = self.planner.plan(st, planned)
        return self.reflexes(st, seen, a)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Reads the step's decoded view (env.decoded.view: the stack's, else decoded here)."""
        td.set(ACTION, self.decide(view(td, self.layout, self.datalink)).unsqueeze(-1))
        return td


def baseline_policy(env, name: str = "law") -> ClassicalPolicy:
    """A named classical baseline (BASELINES) for `env` (a GliderClusterEnv or a TransformedEnv around one;
    "planner" and "dense" need the env built with datalink=True). All fly the law's reflex layers, with
    the gains BASELINE_REFLEXES gives them."""
    if name not in BASELINES:
        raise ValueError(f"baseline={name!r} is invalid: allowed range is one of {sorted(BASELINES)}")
    base = getattr(env, "base_env", env)
    return ClassicalPolicy(
        base.layout, BASELINES[name], BASELINE_REFLEXES.get(name, ReflexGains()), datalink=base.datalink
    )
