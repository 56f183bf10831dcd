"""The two-stage recipe (experiment=two_stage): the teacher's clone, then MADDPG on a bounded residual of it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from glider_torchrl.config import compose, to_object
from glider_torchrl.env.metrics import summarize
from glider_torchrl.keys import ACTION, MAP, MC_RETURN, NEIGHBOR_INDEX, OBS, Q_VALUE
from glider_torchrl.rl.checkpoint import load_actors, safe_load
from glider_torchrl.rl.maddpg import CalibratedTD0, monte_carlo_return
from glider_torchrl.rl.models import actor_spec_dict, make_actor, make_critic, residual_on
from glider_torchrl.rl.trainer import Trainer

TINY = ["experiment=[two_stage,tiny]", "logger=none", "progress=false", "device=cpu", "eval.interval=0"]


def tiny_config(*extra):
    """TINY with `extra`; an experiment= in extra replaces TINY's preset."""
    mine = any(e.startswith("experiment=") for e in extra)
    return to_object(compose("train", [o for o in TINY if not (mine and o.startswith("experiment="))] + list(extra)))


@pytest.fixture(scope="module")
def two_weights(tmp_path_factory):
    """The tiny default recipe (DAgger, then MADDPG) trained twice, differing only in reward.K1."""
    out = {}
    for k1 in (0.5, 2.0):
        run = tmp_path_factory.mktemp(f"k1_{k1}")
        tr = Trainer(tiny_config(f"reward.K1={k1}"), run)
        out[k1] = (tr.train(), run, tr)
    return out


def test_a_reward_weight_changes_the_trained_actors(two_weights):  # 9 s, in the default run: the reward steers
    """The teacher stage does not read the reward: both clones are the same to the bit. The MADDPG stage does:
    the residuals differ, and so do the actions they fly."""
    (f_a, run_a, tr_a), (f_b, run_b, _) = two_weights[0.5], two_weights[2.0]
    assert f_a["updates"] > 0 and f_a["frames"] > 0 and f_a["updates"] == f_b["updates"]
    sa, sb = safe_load(run_a / "actors.pt")["state_dict"], safe_load(run_b / "actors.pt")["state_dict"]
    base = [k for k in sa if ".base." in k]
    residual = [k for k in sa if ".residual." in k]
    assert base and residual
    assert all(torch.equal(sa[k], sb[k]) for k in base)
    assert max(float((sa[k] - sb[k]).abs().max()) for k in residual) > 1e-6
    actor_a, _ = load_actors(run_a)
    actor_b, _ = load_actors(run_b)
    td = tr_a.maddpg.buffer.sample(64).select(OBS, MAP)
    assert not torch.allclose(actor_a(td.clone())[ACTION], actor_b(td.clone())[ACTION])


def test_the_residual_starts_at_the_clone_and_stays_within_its_authority():
    torch.manual_seed(0)
    spec = actor_spec_dict(7, 3, 16, 2, True, "relu", map_plans=4, input_norm=True)
    clone = make_actor(spec)
    wrapped, _ = residual_on(clone, {**spec, "residual": {"hidden": 8, "depth": 2, "authority": 0.1}})
    td = TensorDict({OBS: torch.randn(32, 3, 7), MAP: torch.rand(32, 3, 4)}, [32])
    assert torch.equal(wrapped(td.clone())[ACTION], clone(td.clone())[ACTION])
    with torch.no_grad():  # any residual weights: the action moves by at most the authority
        for p in wrapped.module.residual.parameters():
            p.normal_(0, 10.0)
    a, c = wrapped(td.clone())[ACTION], clone(td.clone())[ACTION]
    assert float((a - c).abs().max()) <= 0.1 + 1e-6 and float((a - c).abs().max()) > 0.05
    assert not any(p.requires_grad for p in wrapped.module.base.parameters())


def test_monte_carlo_return_by_hand():
    r = torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1)
    td = TensorDict({"next": {"agents": {"reward": r}}}, [1, 3])
    g = monte_carlo_return(td, gamma=0.5).view(-1).tolist()
    assert g == pytest.approx([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3.0])


def test_the_calibrated_target_is_at_least_the_monte_carlo_return():
    """TD(0) target r + gamma Q'(s', mu'(s')) with a critic that says 0 everywhere: the target is r, raised to the
    Monte-Carlo return where that is larger."""

    class Zero(torch.nn.Module):
        def forward(self, obs):
            return torch.zeros(*obs.shape[:-1], 1)

    from tensordict.nn import TensorDictModule

    value = TensorDictModule(Zero(), in_keys=[OBS], out_keys=[Q_VALUE])
    est = CalibratedTD0(gamma=0.9, value_network=value)
    est.set_keys(
        value=Q_VALUE, reward=("agents", "reward"), done=("agents", "done"), terminated=("agents", "terminated")
    )
    b, n = 4, 2
    reward = torch.tensor([1.0, 1.0, -1.0, 3.0]).view(b, 1, 1).expand(b, n, 1).clone()
    mc = torch.tensor([5.0, 0.0, 2.0, 1.0]).view(b, 1, 1).expand(b, n, 1).clone()
    flags = torch.zeros(b, n, 1, dtype=torch.bool)
    td = TensorDict(
        {
            OBS: torch.randn(b, n, 3),
            MC_RETURN: mc,
            "next": {
                OBS: torch.randn(b, n, 3),
                ("agents", "reward"): reward,
                ("agents", "done"): flags,
                ("agents", "terminated"): flags,
            },
        },
        [b],
    )
    target = est.value_estimate(td).view(b, n)[:, 0].tolist()
    assert target == pytest.approx([5.0, 1.0, 2.0, 3.0])
    del td[MC_RETURN]
    assert est.value_estimate(td).view(b, n)[:, 0].tolist() == pytest.approx([1.0, 1.0, -1.0, 3.0])


def test_the_critic_reads_its_own_aircrafts_conflict_map():
    torch.manual_seed(0)
    critic = make_critic(5, 3, 16, 2, True, True, "relu", scope="neighbors", neighbors=2, map_plans=4)
    td = TensorDict(
        {
            OBS: torch.randn(8, 3, 5),
            ACTION: torch.rand(8, 3, 1),
            MAP: torch.rand(8, 3, 4),
            NEIGHBOR_INDEX: torch.tensor([[1, 2], [0, 2], [0, 1]]).expand(8, 3, 2),
        },
        [8],
    )
    q0 = critic(td.clone())[Q_VALUE]
    other = td.clone()
    other[MAP][:, 1] += 1.0  # aircraft 1's map only
    q1 = critic(other)[Q_VALUE]
    assert torch.equal(q0[:, [0, 2]], q1[:, [0, 2]]) and not torch.allclose(q0[:, 1], q1[:, 1])


def test_the_independent_critic_reads_its_own_aircrafts_conflict_map():
    """algo=iddpg under the default recipe: each critic reads its own (o, map, a) and nothing of the others."""
    torch.manual_seed(0)
    critic = make_critic(5, 3, 16, 2, False, True, "relu", map_plans=4)
    td = TensorDict({OBS: torch.randn(8, 3, 5), ACTION: torch.rand(8, 3, 1), MAP: torch.rand(8, 3, 4)}, [8])
    q0 = critic(td.clone())[Q_VALUE]
    for key in (MAP, OBS, ACTION):
        other = td.clone()
        other[key][:, 1] += 1.0  # aircraft 1's only
        q1 = critic(other)[Q_VALUE]
        assert torch.equal(q0[:, [0, 2]], q1[:, [0, 2]]) and not torch.allclose(q0[:, 1], q1[:, 1]), key


def test_the_tail_figures_by_hand():
    miss = torch.tensor([[0.1, 0.3, 2.0, 6.0]])
    z = torch.zeros(1, 4)
    m = summarize(miss, z, z, torch.ones(1, 4))
    assert m["tail_share"] == pytest.approx(0.5)
    assert m["tail_add_km"] == pytest.approx(8.0 / 4)
    assert m["body_mean_km"] == pytest.approx(0.2)
    assert m["mean_miss_km"] == pytest.approx(m["tail_add_km"] + (1 - m["tail_share"]) * m["body_mean_km"])


def test_a_clone_file_starts_the_maddpg_stage_on_a_fresh_residual(tmp_path):
    """teacher.clone in the default run (the trained files are the slow test's below): the teacher stage's actors
    of a run, saved as a clone's actors.pt, start the MADDPG stage at once, no DAgger round, the clone frozen under
    a residual that starts at zero; a clone for another cluster size is refused, naming both."""
    from glider_torchrl.rl.checkpoint import CheckpointError, atomic_save

    payload = Trainer(tiny_config(), tmp_path / "teacher").actors_payload()  # before any round: the clone's spec
    assert (
        payload["actor"]["input_norm"] and payload["actor"]["map_plans"] == 70 and not payload["actor"].get("residual")
    )
    atomic_save(payload, tmp_path / "clone.pt")
    tr = Trainer(tiny_config(f"teacher.clone={tmp_path / 'clone.pt'}"), tmp_path / "run")
    assert tr.teacher is None and tr.teacher_rounds == 0 and tr.maddpg is not None and tr.rl_iterations == 4
    base = tr.actor.module.base.state_dict()
    assert all(torch.equal(base[k.removeprefix("module.")], v) for k, v in payload["state_dict"].items())
    assert not any(p.requires_grad for p in tr.actor.module.base.parameters())
    spec = tr.actor_spec
    obs, cmap = torch.randn(5, spec["n_agents"], spec["obs_dim"]), torch.rand(5, spec["n_agents"], spec["map_plans"])
    assert torch.equal(tr.actor.module.preact(obs, cmap), torch.zeros(5, spec["n_agents"], 1))
    tr.maddpg.collector.shutdown()
    with pytest.raises(CheckpointError, match="not a clone"):
        Trainer(tiny_config(f"teacher.clone={tmp_path / 'clone.pt'}", "agents=4"), tmp_path / "other")


@pytest.mark.parametrize("source", ["clone", "two-stage run"])
@pytest.mark.slow
def test_a_clone_from_a_file_skips_the_teacher_stage(two_weights, tmp_path, source):
    """teacher.clone: no DAgger round; the MADDPG stage starts from that file's clone: a clone's actors.pt, or a
    two-stage run's, whose frozen clone it takes and whose residual it drops."""
    _, run_a, _ = two_weights[0.5]
    payload = safe_load(run_a / "actors.pt")
    sd = {k.replace("module.base.", "module."): v for k, v in payload["state_dict"].items() if ".residual." not in k}
    path = run_a
    if source == "clone":
        path = tmp_path / "clone.pt"
        spec = {k: v for k, v in payload["actor"].items() if k != "residual"}
        torch.save({**payload, "actor": spec, "state_dict": sd}, path)
    tr = Trainer(tiny_config(f"teacher.clone={path}"), tmp_path / "run")
    assert tr.teacher is None and tr.teacher_rounds == 0 and tr.maddpg is not None
    base = tr.actor.module.base.state_dict()
    assert all(torch.equal(base[k.removeprefix("module.")], v) for k, v in sd.items())
    spec = tr.actor_spec
    obs, cmap = torch.randn(5, spec["n_agents"], spec["obs_dim"]), torch.rand(5, spec["n_agents"], spec["map_plans"])
    assert torch.equal(tr.actor.module.preact(obs, cmap), torch.zeros(5, spec["n_agents"], 1))  # a fresh residual
    final = tr.train()
    assert final["updates"] > 0


def test_the_trainers_critic_target_is_bounded_by_the_flown_return(tmp_path):
    """algo.q_lower_bound: on a batch the trainer stored, every TD(0) target is at least its Monte-Carlo return."""
    tr = Trainer(tiny_config("experiment=[scratch,tiny]", "algo.q_lower_bound=true"), tmp_path)
    m = tr.maddpg
    m.store(next(iter(m.collector)))
    m.collector.shutdown()
    b = m.buffer.sample()
    target = m.loss.value_estimator.value_estimate(b).squeeze(-1)
    assert bool((target >= b[MC_RETURN].squeeze(-1) - 1e-5).all())
    assert bool((target > b[MC_RETURN].squeeze(-1) + 1e-3).any())  # not the bound everywhere: TD(0) above it


@pytest.mark.slow
def test_resume_in_the_maddpg_stage_continues_where_it_stopped(tmp_path, monkeypatch):
    """A two-stage run stopped after its first MADDPG iteration (after the teacher's round and one DAgger
    round) and resumed gives the actors of the run never stopped: the residual, the critics, the
    optimisers, the exploration, the replay buffer and the scenarios continue."""
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    b_dir.mkdir()
    save = Trainer.save

    def save_and_keep(self):
        save(self)
        if self.counters["iteration"] == 1:
            for name in ("train_state.pt", "progress.csv"):
                (b_dir / name).write_bytes((self.run_dir / name).read_bytes())

    monkeypatch.setattr(Trainer, "save", save_and_keep)
    uninterrupted = Trainer(tiny_config("checkpoint.save_buffer=true"), a_dir)  # the buffer travels with the state
    uninterrupted.train()
    monkeypatch.setattr(Trainer, "save", save)
    resumed = Trainer(tiny_config("checkpoint.save_buffer=true", f"resume={b_dir}"), b_dir)
    assert resumed.counters["iteration"] == 1 and resumed.counters["round"] == resumed.teacher_rounds == 2
    assert resumed.maddpg is not None
    assert resumed.actor_spec["residual"] == uninterrupted.actor_spec["residual"]
    resumed.train()
    assert resumed.counters == uninterrupted.counters | {"wall_time": resumed.counters["wall_time"]}
    for k, v in uninterrupted.actor.state_dict().items():
        assert torch.allclose(v, resumed.actor.state_dict()[k], atol=1e-6), k
