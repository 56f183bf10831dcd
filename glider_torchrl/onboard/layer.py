"""The base of the onboard layers: a TorchRL transform that rewrites ("agents", "action") in its inverse
pass (the way TorchRL's action transforms do), from each aircraft's own observation, and records what it
did under its own keys. TorchRL keeps the policy's action in the rollout, so a replay buffer learns on the
actor's action, while the env flies the rewritten one."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs.transforms import Transform

from ..keys import ACTION, OBS


class ActionLayer(Transform):
    """Subclasses implement `rewrite(td, a) -> (new action [B, N], {flag key: [B, N] bool})`; the flags (keys of
    glider_torchrl.keys) are spec'd per-aircraft booleans written into the step's output (False after a reset)."""

    flag_keys: tuple = ()

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[ACTION], out_keys_inv=[ACTION])

    def rewrite(self, td: TensorDictBase, a: torch.Tensor):
        raise NotImplementedError

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get(ACTION).squeeze(-1)  # the env clamps what it flies, once
        with torch.no_grad():
            new, flags = self.rewrite(tensordict, a)
        tensordict.set(ACTION, new.unsqueeze(-1))
        for k, v in flags.items():
            tensordict.set(k, v.unsqueeze(-1))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for k in self.flag_keys:
            next_tensordict.set(k, tensordict.get(k))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.get(OBS).shape[:-1] + (1,)
        for k in self.flag_keys:
            tensordict_reset.set(k, torch.zeros(shape, dtype=torch.bool, device=tensordict_reset.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[OBS]
        for k in self.flag_keys:
            observation_spec[k] = Categorical(2, shape=obs.shape[:-1] + (1,), dtype=torch.bool, device=obs.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # a policy-side use: rewrite in place
        return self._inv_call(tensordict)
