"""A probe (not kept, docs/results.md "What was tried"): `python evaluate.py ARGS` with a two-stage run's residual
gated after training by one feature of each aircraft's observation (GATE_ON: `arc_turn_rate`, units of r_max, or
`time_to_go`, units of t_f): its authority full at |feature| <= GATE_LO, falling linearly to 0 at GATE_HI, where the
clone flies alone.

    GATE_LO=0.5 GATE_HI=0.55 python docs/scripts/gate_probe.py checkpoint=RUN onboard.switch_m=0 ...
    GATE_ON=time_to_go GATE_LO=0.3 GATE_HI=0.35 python docs/scripts/gate_probe.py checkpoint=RUN ...
"""

import os
import runpy
import sys

import torch

from glider_torchrl.env.observation import observation_layout
from glider_torchrl.rl import models
from glider_torchrl.sim.config import ScenarioConfig

LO, HI = float(os.environ.get("GATE_LO", 0.50)), float(os.environ.get("GATE_HI", 0.55))
RATE = observation_layout(ScenarioConfig()).slices[os.environ.get("GATE_ON", "arc_turn_rate")].start


def forward(self, obs, conflict_map=None):
    with torch.no_grad():
        clone = self.base(obs, conflict_map)
    rate = obs[..., RATE : RATE + 1].abs()
    gate = ((HI - rate) / (HI - LO)).clamp(0.0, 1.0)
    return (clone + gate * self.authority * torch.tanh(self.preact(obs, conflict_map))).clamp(-1.0, 1.0)


models.ResidualActor.forward = forward
sys.argv = ["evaluate.py"] + sys.argv[1:]
runpy.run_path("evaluate.py", run_name="__main__")
