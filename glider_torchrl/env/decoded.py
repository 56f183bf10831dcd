"""The decoded view of what each aircraft has: its own state, its neighbours as the datalink gives them, and as
its observation's neighbour slots give them, in SI units. One decode per step: the `Decode` transform writes it
after every reset and step, and the onboard layers (guidance.ConflictMap, onboard.PlannerSwitch,
onboard.Geofence) and the classical planner read it instead of decoding the observation again.

    ("agents", "own")   [B, N]  x, y, xf, yf (m), phi (rad), r (rad/s), t_go (s), wx, wy (m/s), gv [B, N, 2] (m/s)
    ("agents", "link")  [B, N]  the datalink's tracks (Layout.tracks) [B, N, k, ...], with gv (env with datalink)
    ("agents", "seen")  [B, N]  the observation's neighbour slots (Layout.tracks), with gv (env.neighbors > 0)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from ..keys import DATALINK, LINK, OBS, OWN, SEEN
from .observation import Layout


def decode(layout: Layout, datalink: Layout | None, obs: torch.Tensor, link: torch.Tensor | None = None) -> dict:
    """{OWN: own state, LINK: datalink tracks, SEEN: observed tracks} as dicts of tensors [..., N, ...]; LINK
    and SEEN only where the layouts carry them. Each aircraft's entries come from its own rows alone."""
    own = layout.own_state(obs)
    own["gv"] = layout.ground_velocity(obs)
    out = {OWN: own}
    if datalink is not None and link is not None:
        out[LINK] = {**datalink.tracks(link), "gv": own["gv"]}
    if layout.k:
        out[SEEN] = {**layout.tracks(obs), "gv": own["gv"]}
    return out


def view(td: TensorDictBase, layout: Layout, datalink: Layout | None) -> dict:
    """The step's decoded view, {OWN, LINK, SEEN} as dicts of tensors: the one `Decode` wrote in the stack, or
    decoded here from the step's observation and datalink where a layer or the planner runs on its own."""
    parts = {k: td.get(k, None) for k in (OWN, LINK, SEEN)}
    if parts[OWN] is None:
        return decode(layout, datalink, td.get(OBS), td.get(DATALINK, None))
    return {k: dict(v.items()) for k, v in parts.items() if v is not None}


class Decode(Transform):
    """Writes the decoded view (module docstring) after every reset and step."""

    def __init__(self, layout: Layout, datalink: Layout | None):
        super().__init__(in_keys=[], out_keys=[])
        self.layout, self.datalink = layout, datalink

    def _decoded(self, td: TensorDictBase) -> dict:
        return decode(self.layout, self.datalink, td.get(OBS), td.get(DATALINK, None))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        shape = next_tensordict.get(OBS).shape[:-1]
        for key, fields in self._decoded(next_tensordict).items():
            next_tensordict.set(key, TensorDict(fields, batch_size=shape))
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # offline use: decode a stored step
        return self._call(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[OBS]
        example = {OBS: obs.zero()}
        if DATALINK in observation_spec.keys(True):
            example[DATALINK] = observation_spec[DATALINK].zero()
        for key, fields in self._decoded(TensorDict(example, batch_size=obs.shape[:-1])).items():
            observation_spec[key] = Composite(
                {k: Unbounded(shape=v.shape, dtype=v.dtype, device=obs.device) for k, v in fields.items()},
                shape=obs.shape[:-1],
                device=obs.device,
            )
        return observation_spec
