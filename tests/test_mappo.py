"""algo=mappo: the correction of the planner trained by TorchRL's ClipPPOLoss and GAE, beside MADDPG."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Normal

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import compose, to_object
from glider_torchrl.guidance.conflict_map import choice_action
from glider_torchrl.keys import ACTION, MAP, OBS
from glider_torchrl.rl.mappo import CORRECTION, LOC, LOG_PROB, SCALE, Mappo
from glider_torchrl.rl.trainer import Trainer

TINY = ["experiment=tiny", "algo=mappo", "logger=none", "progress=false", "device=cpu", "eval.interval=0"]


@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    tr = Trainer(to_object(compose("train", TINY)), tmp_path_factory.mktemp("mappo"))
    yield tr
    tr.maddpg.collector.shutdown()


def _inputs(tr, b=64):
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    plans = int(tr.env.observation_spec[MAP].shape[-1])
    g = torch.Generator().manual_seed(0)
    return TensorDict({OBS: torch.randn(b, n, d, generator=g), MAP: torch.rand(b, n, plans, generator=g)}, [b])


def test_the_untrained_policy_explores_around_the_planners_action(trainer):
    """Before any update the mean correction is zero: the deterministic actors fly the planner's action, and the
    explored action is clamp(p + authority tanh(u)) with u drawn from N(0, sigma_init / authority), its log-prob
    the Gaussian's."""
    m, td = trainer.maddpg, _inputs(trainer)
    assert isinstance(m, Mappo)
    planner = choice_action(td[MAP]).unsqueeze(-1)
    torch.testing.assert_close(trainer.actor(td.clone())[ACTION], planner.clamp(-1, 1))
    out = m.explore(td.clone())
    authority = trainer.cfg.algo.residual_authority
    torch.testing.assert_close(out[LOC], torch.zeros_like(out[LOC]))
    torch.testing.assert_close(out[SCALE], torch.full_like(out[SCALE], trainer.cfg.algo.sigma_init / authority))
    torch.testing.assert_close(out[ACTION], (planner + authority * torch.tanh(out[CORRECTION])).clamp(-1, 1))
    expected = Normal(out[LOC], out[SCALE]).log_prob(out[CORRECTION])
    torch.testing.assert_close(out[LOG_PROB].reshape(expected.shape), expected)
    assert m.sigma == pytest.approx(trainer.cfg.algo.sigma_init)


def test_each_aircraft_explores_on_its_own_inputs(trainer):
    """Decentralised: aircraft 0's mean correction reads its own observation and map only."""
    with torch.no_grad():
        for p in trainer.actor.module.mlp.parameters():
            p.add_(0.1 * torch.randn_like(p))  # off the untrained zero
    td = _inputs(trainer)
    other = td.clone()
    other[OBS][:, 1:] += 1.0
    other[MAP][:, 1:] += 0.5
    loc, loc_other = trainer.maddpg.explore(td.clone())[LOC], trainer.maddpg.explore(other)[LOC]
    assert torch.equal(loc[:, 0], loc_other[:, 0]) and not torch.allclose(loc[:, 1:], loc_other[:, 1:])


def test_a_tiny_mappo_run_trains_the_correction_and_flies_it(tmp_path):
    """End to end: the critic burn-in, then clipped updates move the correction off zero; actors.pt is the
    deterministic correction, flown by evaluate.py's loader as any checkpoint."""
    from glider_torchrl.rl.checkpoint import load_actors

    tr = Trainer(to_object(compose("train", TINY + ["episodes=16"])), tmp_path)
    tr.train()
    final = json.loads((tmp_path / "final.json").read_text())
    assert final["episodes"] == 16 and final["updates"] > 0
    last = max({k[0] for k in tr.actor.module.mlp.params.keys(True, True)}, key=int)
    assert float(tr.actor.module.mlp.params[last, "weight"].abs().sum()) > 0  # the output layer left zero
    actor, payload = load_actors(tmp_path / "actors.pt")
    td = _inputs(tr)
    torch.testing.assert_close(actor(td.clone())[ACTION], tr.actor(td.clone())[ACTION])
    assert payload["algo"] == "mappo"


def test_mappo_trains_only_a_correction_of_the_planner():
    with pytest.raises(ConfigError, match="algo='mappo' is invalid"):
        to_object(compose("train", ["experiment=scratch", "algo=mappo"]))
