"""The training cost of an onboard override: `w_override` per step a layer changed an aircraft's action
(reward.w_override), so the actor learns to keep clear of what the layer guards. It is a reward term of
its own, ("agents", "info", "r_override"), added to ("agents", "reward")."""

from __future__ import annotations

import torch
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..keys import FENCE, OBS, R_OVERRIDE, REWARD


class OverrideCost(Transform):
    def __init__(self, w_override: float, flag_key=FENCE):
        super().__init__(in_keys=[], out_keys=[])
        if w_override < 0:
            raise ValueError(f"reward.w_override={w_override} is invalid: allowed range is >= 0")
        self.w, self.flag_key = float(w_override), flag_key

    def _step(self, tensordict, next_tensordict):
        reward = next_tensordict.get(REWARD)
        pay = -self.w * next_tensordict.get(self.flag_key).to(reward.dtype)
        next_tensordict.set(REWARD, reward + pay)
        next_tensordict.set(R_OVERRIDE, pay)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        shape = tensordict_reset.get(OBS).shape[:-1] + (1,)
        tensordict_reset.set(R_OVERRIDE, torch.zeros(shape, device=tensordict_reset.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec):
        obs = observation_spec[OBS]
        observation_spec[R_OVERRIDE] = Unbounded(shape=obs.shape[:-1] + (1,), device=obs.device)
        return observation_spec
