"""The onboard separation layer: the classical baseline's short-range layer (guidance.reflexes, `separate`) on
every aircraft's action, whoever chose it (the actor or the planner switch).

Each neighbour of the aircraft's observation is predicted on its own current yaw rate, and the aircraft under
the action for `horizon_s`; where the closest approach falls below `sep_m` and nearer than now, the gentlest turn
that keeps `sep_m` flies instead. It reads only the observation's neighbour slots, never a prediction of a
neighbour's intent: it holds where the switch's prediction of neighbours flying the law is wrong (actor-flown
neighbours in a dense cluster).

Key: ("agents", "separation_override") [B, N, 1], the layer changed this aircraft's action at this decision.
"""

from __future__ import annotations

import torch

from ..env.decoded import view
from ..env.observation import Layout
from ..guidance.gains import LawGains, ReflexGains
from ..guidance.reflexes import Reflexes
from ..keys import OWN, SEEN, SEPARATED
from .layer import ActionLayer


class Separation(ActionLayer):
    flag_keys = (SEPARATED,)

    def __init__(self, layout: Layout, sep_m: float, horizon_s: float):
        super().__init__()
        if layout.k == 0:
            raise ValueError("the separation layer reads the observation's neighbour slots: env.neighbors must be > 0")
        self.layout = layout
        # the separation layer alone: the escape reflex measured as no gain on top of it (docs/results.md)
        self.reflexes = Reflexes(
            layout.cfg, ReflexGains(escape_m=0.0, sep_m=sep_m, sep_horizon_s=horizon_s), LawGains()
        )

    def decide(self, st: dict, seen: dict, a: torch.Tensor):
        """The action flown [...] and whether this layer changed it [...] bool, from the decoded own state and the
        observation's tracks (env.decoded). The one decision of the transform and of the onboard step."""
        out = self.reflexes.separate(st, seen, a)
        return out, out != a

    def rewrite(self, td, a):
        v = view(td, self.layout, None)
        out, changed = self.decide(v[OWN], v[SEEN], a)
        return out, {SEPARATED: changed}
