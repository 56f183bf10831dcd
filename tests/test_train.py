"""Trainer: end-to-end tiny run, soft update, critic fit, centralisation, resume, sweeps, bad input."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import compose, to_object
from glider_torchrl.env.decoded import Decode
from glider_torchrl.eval.evaluate import load_actors
from glider_torchrl.keys import ACTION, OBS, Q_VALUE
from glider_torchrl.onboard import Geofence, OverrideCost, PlannerSwitch, Separation
from glider_torchrl.rl.checkpoint import safe_load
from glider_torchrl.rl.models import make_critic
from glider_torchrl.rl.trainer import NonFiniteLossError, Trainer

ROOT = Path(__file__).resolve().parents[1]
# MADDPG itself, from scratch (experiment=scratch); the teacher is tested in test_teacher.py
TINY = ["experiment=[scratch,tiny]", "logger=none", "progress=false", "device=cpu"]


def run_cli(*args, cwd=ROOT, timeout=300):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "train.py", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


def tiny_config(*extra):
    """TINY with `extra`; an experiment= in extra replaces TINY's preset."""
    mine = any(e.startswith("experiment=") for e in extra)
    return to_object(compose("train", [o for o in TINY if not (mine and o.startswith("experiment="))] + list(extra)))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("tiny_run")
    r = run_cli("experiment=[scratch,tiny]", "progress=false", f"hydra.run.dir={run_dir}")
    assert r.returncode == 0, r.stderr[-3000:]
    return run_dir


@pytest.mark.slow
def test_tiny_training_writes_every_artefact(tiny_run):
    for name in ("config.yaml", "actors.pt", "train_state.pt", "final.json", "progress.csv"):
        assert (tiny_run / name).is_file(), name
    final = json.loads((tiny_run / "final.json").read_text())
    assert final["episodes"] == 16 and final["rounds"] == 4 and final["agents"] == 3
    actors = safe_load(tiny_run / "actors.pt")  # weights_only=True
    assert actors["actor"]["n_agents"] == 3
    assert not any("value" in k or "critic" in k for k in actors["state_dict"])
    state = safe_load(tiny_run / "train_state.pt")
    assert state["counters"]["episodes"] == 16 and state["counters"]["updates"] > 0
    assert any(k.startswith("target_value_network_params") for k in state["maddpg"]["loss"])


@pytest.mark.slow
def test_best_actors_are_the_lowest_validation_score(tiny_run):
    """best_actors.pt holds the evaluation (eval.* scenarios) of least mean miss + best_safety_km x
    unsafe events per round, checked against the eval rows of progress.csv recomputed by hand."""
    best = safe_load(tiny_run / "best_actors.pt")
    with open(tiny_run / "progress.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["eval/mean_miss_km"]]
    assert len(rows) == 16 // 4 // 2  # 4 clusters per iteration, eval every 2 iterations
    scores = [
        float(r["eval/mean_miss_km"]) + 1.0 * (float(r["eval/collisions"]) + float(r["eval/out_of_area"])) / 4
        for r in rows
    ]
    i = min(range(len(scores)), key=scores.__getitem__)
    assert best["selection"]["score"] == pytest.approx(scores[i], rel=1e-6)
    assert best["episodes"] == int(rows[i]["episodes"])
    final = json.loads((tiny_run / "final.json").read_text())
    assert final["best_episodes"] == best["episodes"] and final["best_score"] == pytest.approx(min(scores))
    actor, payload = load_actors(tiny_run / "best_actors.pt")  # evaluate.py loads it like actors.pt
    assert payload["actor"]["n_agents"] == 3 and actor.in_keys == [OBS]


@pytest.mark.slow
def test_progress_and_final_carry_the_actors_alone_and_the_switch_share(tiny_run):
    """Where the planner switch flies, the periodic evaluations also log the share of aircraft it flew and
    the actors' own figures behind the geofence alone; final.json's equal those of the final actors flown
    independently (eval.evaluate.fly) on the same evaluation scenarios (eval.seed 10000, 4 rounds), with the
    saved flight stack and without the switch."""
    from dataclasses import replace

    from glider_torchrl.config import EnvConfig
    from glider_torchrl.env import GliderClusterEnv
    from glider_torchrl.eval.evaluate import fly
    from glider_torchrl.onboard import OnboardConfig, flight_stack

    with open(tiny_run / "progress.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["eval/mean_miss_km"]]
    assert rows and all(r["eval/switch_share"] and r["eval/collisions_no_switch"] for r in rows)
    final = json.loads((tiny_run / "final.json").read_text())
    actor, payload = load_actors(tiny_run / "actors.pt")
    cfg = tiny_config()
    env_cfg, onboard = EnvConfig(**payload["env"]), OnboardConfig(**payload["onboard"])
    env = flight_stack(
        GliderClusterEnv(replace(env_cfg.scenario(), clusters=4, record=True), cfg.wind, cfg.reward, seed=10000),
        replace(onboard, switch_m=0.0),
    )
    alone, _ = fly(env, actor, 10000)
    assert final["mean_miss_km_no_switch"] == pytest.approx(alone["mean_miss_km"], rel=1e-6)
    assert final["collisions_no_switch"] == alone["collisions"] and "switch_share" not in alone
    assert onboard.switch_m > 0  # the recipe's switch, saved with the actors
    switched = flight_stack(
        GliderClusterEnv(
            replace(env_cfg.scenario(), clusters=4, record=True),
            cfg.wind,
            cfg.reward,
            seed=10000,
            datalink=onboard.datalink,
        ),
        onboard,
    )
    flown, traj = fly(switched, actor, 10000)
    assert final["switch_share"] == pytest.approx(float(traj["switched"].float().mean()), abs=1e-9)
    for k in ("mean_miss_km", "hit_rate", "collisions", "out_of_area"):
        assert final[k] == pytest.approx(flown[k], rel=1e-6), k


@pytest.mark.slow
def test_tensorboard_scalars_read_back(tiny_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = list((tiny_run / "tensorboard").rglob("events.out.tfevents.*"))
    assert files
    acc = EventAccumulator(str(files[0].parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in (
        "train/episode_return",
        "train/return_r_d",
        "train/return_r_u",
        "train/return_r_f",
        "train/return_r_a",
        "train/return_r_override",
        "train/mean_miss_km",
        "train/min_miss_km",
        "train/max_miss_km",
        "train/hit_rate",
        "train/collisions",
        "train/out_of_area",
        "loss/actor",
        "loss/critic",
        "train/exploration_sigma",
        "perf/env_frames_per_s",
        "perf/grad_steps_per_s",
        "eval/mean_miss_km",
        "eval/hit_rate",
    ):
        assert tag in tags, tag
    steps = [e.step for e in acc.Scalars("train/mean_miss_km")]
    assert steps == [4, 8, 12, 16]  # episodes, 4 clusters per iteration
    sig = [e.value for e in acc.Scalars("train/exploration_sigma")]
    assert sig[0] > sig[-1]  # annealed


def test_targets_start_at_the_live_networks_and_follow_each_update_by_tau(tmp_path):
    """Eq. 14 as the trainer runs it: the target actors and critics start as copies of the live ones, and after
    each gradient step of Trainer.update move tau = algo.tau of the way to the updated live networks."""
    cfg = tiny_config("algo.tau=0.25")
    tr = Trainer(cfg, tmp_path)
    loss, m = tr.maddpg.loss, tr.maddpg

    def params(td):
        return {k: v.detach().clone() for k, v in td.flatten_keys().items()}

    pairs = (
        ("value_network_params", "target_value_network_params"),
        ("actor_network_params", "target_actor_network_params"),
    )
    for live, target in pairs:
        a, b = params(getattr(loss, live)), params(getattr(loss, target))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), live
    m.store(next(iter(m.collector)))  # one episode of each of the 4 clusters: 40 transitions, a batch of 32
    m.collector.shutdown()
    before = {name: params(getattr(loss, name)) for pair in pairs for name in pair}
    tr.update()
    assert tr.counters["updates"] == 1
    for live, target in pairs:
        new_live, new_target = params(getattr(loss, live)), params(getattr(loss, target))
        assert any(not torch.equal(new_live[k], before[live][k]) for k in new_live), live  # the step moved them
        for k, t in new_target.items():
            torch.testing.assert_close(t, 0.75 * before[target][k] + 0.25 * new_live[k], rtol=1e-5, atol=1e-6)


def _batch(n_agents, obs_dim, b=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(b, n_agents, obs_dim, generator=g)
    act = torch.rand(b, n_agents, 1, generator=g) * 2 - 1
    return TensorDict({"agents": TensorDict({"observation": obs, "action": act}, [b, n_agents])}, [b])


def test_critic_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    critic = make_critic(7, 3, 32, 2, True, False, "relu")
    td = _batch(3, 7, b=128)
    target = torch.sin(td[OBS].sum(-1, keepdim=True)) + td[ACTION]
    opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
    losses = []
    for _ in range(200):
        q = critic(td.clone())[Q_VALUE]
        loss = ((q - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.3 * losses[0]


@pytest.mark.parametrize("centralized", [True, False])
def test_critic_centralisation_and_actor_decentralisation(centralized, tmp_path):
    cfg = tiny_config("algo.critic_scope=cluster") if centralized else tiny_config("algo=iddpg")
    tr = Trainer(cfg, tmp_path)
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    td = _batch(n, d, b=8)
    q0 = tr.maddpg.critic(td.clone())[Q_VALUE]
    a0 = tr.actor(td.clone())[ACTION]
    other = td.clone()
    other[OBS][:, 1] += 1.0  # perturb aircraft 1's observation only
    q1 = tr.maddpg.critic(other.clone())[Q_VALUE]
    a1 = tr.actor(other.clone())[ACTION]
    other2 = td.clone()
    other2[ACTION][:, 1] = -other2[ACTION][:, 1]  # and, separately, its action
    q2 = tr.maddpg.critic(other2.clone())[Q_VALUE]
    # aircraft 0's critic sees aircraft 1 only when centralised
    assert (not torch.allclose(q0[:, 0], q1[:, 0])) == centralized
    assert (not torch.allclose(q0[:, 0], q2[:, 0])) == centralized
    # actors are always decentralised: aircraft 0's action ignores aircraft 1's observation
    assert torch.equal(a0[:, 0], a1[:, 0]) and torch.equal(a0[:, 2], a1[:, 2])
    assert not torch.allclose(a0[:, 1], a1[:, 1])


def _actor_params(tr):
    return {k: v.clone() for k, v in tr.actor.state_dict().items()}


def test_resume_continues_counters_and_reproduces_the_next_update(tmp_path, monkeypatch):
    extra = ["checkpoint.save_buffer=true", "eval.interval=0", "episodes=12"]
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    b_dir.mkdir()
    save = Trainer.save

    def save_and_keep(self):  # keep the checkpoint written after iteration 2
        save(self)
        if self.counters["iteration"] == 2:
            (b_dir / "train_state.pt").write_bytes((self.run_dir / "train_state.pt").read_bytes())

    monkeypatch.setattr(Trainer, "save", save_and_keep)
    uninterrupted = Trainer(tiny_config(*extra), a_dir)
    uninterrupted.train()  # 3 iterations of 4 clusters
    monkeypatch.setattr(Trainer, "save", save)
    expected = _actor_params(uninterrupted)
    resumed = Trainer(tiny_config(*extra, f"resume={b_dir}"), b_dir)
    assert resumed.counters["iteration"] == 2 and resumed.counters["episodes"] == 8
    updates_before = resumed.counters["updates"]
    resumed.train()
    assert resumed.counters["iteration"] == 3 and resumed.counters["episodes"] == 12
    assert resumed.counters["updates"] == uninterrupted.counters["updates"] > updates_before
    got = _actor_params(resumed)
    for k in expected:
        assert torch.allclose(expected[k], got[k], atol=1e-6), k


@pytest.mark.slow
def test_cli_resume_continues_a_run(tiny_run, tmp_path):
    run_dir = tmp_path / "resumed"
    r = run_cli("experiment=[scratch,tiny]", "progress=false", "episodes=8", "logger=csv", f"hydra.run.dir={run_dir}")
    assert r.returncode == 0, r.stderr[-2000:]
    import yaml

    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    saved["algo"]["activation"] = "relu"  # a removed option at the value the code flies: it goes, the run goes on
    (run_dir / "config.yaml").write_text(yaml.safe_dump(saved))
    r = run_cli(f"resume={run_dir}", "episodes=16", "progress=false")
    assert r.returncode == 0, r.stderr[-2000:]
    state = safe_load(run_dir / "train_state.pt")
    assert state["counters"]["episodes"] == 16
    with open(run_dir / "progress.csv") as f:
        its = [int(row["iteration"]) for row in csv.DictReader(f)]
    assert its == [1, 2, 3, 4]


@pytest.mark.slow
def test_resume_of_a_run_with_a_removed_option_is_refused(tiny_run, tmp_path):
    import yaml

    cfg = yaml.safe_load((tiny_run / "config.yaml").read_text())
    cfg["env"]["substeps"] = 4  # a removed option at a value the code no longer flies (it flies 1)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    r = run_cli(f"resume={tmp_path}", timeout=120)
    assert r.returncode == 2
    assert "['env.substeps'] were removed" in r.stderr and "fcbd66f" in r.stderr


@pytest.mark.slow
def test_multirun_writes_summary(tmp_path):
    sweep = tmp_path / "sweep"
    r = run_cli(
        "-m",
        "experiment=[scratch,tiny]",
        "episodes=4",
        "logger=none",
        "progress=false",
        "reward.K1=0.5,1.0",
        f"hydra.sweep.dir={sweep}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    with open(sweep / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    assert {row["overrides"].split()[-1] for row in rows} == {"reward.K1=0.5", "reward.K1=1.0"}
    for row in rows:  # each row is its run's final evaluation
        final = json.loads((sweep / row["run"] / "final.json").read_text())
        assert float(row["mean_miss_km"]) == pytest.approx(final["mean_miss_km"])
    assert "| run |" in (sweep / "summary.md").read_text()


@pytest.mark.slow
def test_ray_sweep_runs_two_jobs_and_writes_summary(tmp_path):
    """The ray extra (pip install -e ".[ray]"): a local Ray instance runs the two jobs of the sweep."""
    pytest.importorskip("ray", reason="the ray extra is not installed")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason="the ray extra is not installed")
    sweep = tmp_path / "ray"
    r = run_cli(
        "-m",
        "hydra/launcher=ray_local",
        "experiment=[scratch,tiny]",
        "episodes=4",
        "threads=1",
        "logger=none",
        "progress=false",
        "seed=0,1",
        f"hydra.sweep.dir={sweep}",
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in r.stdout + r.stderr
    with open(sweep / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(o for row in rows for o in row["overrides"].split() if o.startswith("seed=")) == ["seed=0", "seed=1"]
    assert all(json.loads((sweep / row["run"] / "final.json").read_text())["episodes"] == 4 for row in rows)


BAD_VALUES = [
    ("agents=0", "agents=0"),
    ("algo.gamma=1.5", "algo.gamma=1.5"),
    ("wind.max=-3", "wind.max=-3.0"),
    ("env.v_z=0", "env.v_z=0.0"),
    ("algo.lr_end_frac=0", "algo.lr_end_frac=0.0"),
    ("onboard.fence_s=0", "onboard.fence_s=0.0"),
]


@pytest.mark.parametrize("override,field", BAD_VALUES)
def test_bad_value_is_refused_naming_the_field_and_range(override, field):
    with pytest.raises(ConfigError, match=re.escape(f"{field} is invalid: allowed range is")):
        tiny_config(override)


@pytest.mark.slow
@pytest.mark.parametrize("override,field", BAD_VALUES)
def test_bad_value_fails_with_status_2_naming_the_field_and_range(override, field, tmp_path):
    r = run_cli(override, f"hydra.run.dir={tmp_path}", timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"error: {field} is invalid: allowed range is" in r.stderr


def test_a_users_error_exits_with_status_2_and_its_message(capsys):
    """What every script wraps its work in (glider_torchrl.cli): a bad value or checkpoint is a message and exit
    status 2; any other error stays a traceback."""
    from glider_torchrl.cli import exit_on_user_error
    from glider_torchrl.rl.checkpoint import CheckpointError

    for err in (ConfigError("agents=0 is invalid"), CheckpointError("x.pt not found")):
        with pytest.raises(SystemExit) as e, exit_on_user_error():
            raise err
        assert e.value.code == 2 and capsys.readouterr().err == f"error: {err}\n"
    with pytest.raises(ZeroDivisionError), exit_on_user_error():
        _ = 1 / 0


def test_sweep_summary_gathers_each_runs_final_evaluation(tmp_path):
    """The multirun callback's table (glider_torchrl.sweep) from two hand-written run directories."""
    from glider_torchrl.sweep import COLUMNS, write_summary

    for run, k1, miss in (("1_reward.K1=1.0", "1.0", 0.25), ("0_reward.K1=0.5", "0.5", 1.5)):
        (tmp_path / run / ".hydra").mkdir(parents=True)
        (tmp_path / run / "final.json").write_text(json.dumps({"mean_miss_km": miss, "collisions": 3, "episodes": 4}))
        (tmp_path / run / ".hydra" / "overrides.yaml").write_text(f"- experiment=tiny\n- reward.K1={k1}\n")
    (tmp_path / "not_a_run").mkdir()  # no final.json: not a row
    rows = write_summary(tmp_path)
    assert [r["run"] for r in rows] == ["0_reward.K1=0.5", "1_reward.K1=1.0"]
    with open(tmp_path / "summary.csv", newline="") as f:
        back = list(csv.DictReader(f))
    assert list(back[0]) == COLUMNS and back[0]["overrides"] == "experiment=tiny reward.K1=0.5"
    assert float(back[0]["mean_miss_km"]) == 1.5 and back[1]["collisions"] == "3" and back[1]["hit_rate"] == ""
    md = (tmp_path / "summary.md").read_text().splitlines()
    assert len(md) == 4 and md[2].startswith("| 0_reward.K1=0.5 | experiment=tiny reward.K1=0.5 | 1.500 |")


@pytest.mark.slow
def test_removed_option_and_misspelt_key_fail_saying_so(tmp_path):
    r = run_cli("env.conflict_features=true", f"hydra.run.dir={tmp_path}", timeout=120)
    assert r.returncode == 2
    assert "error: env.conflict_features was removed" in r.stderr and "docs/results.md" in r.stderr
    r = run_cli("algo.gama=0.9", f"hydra.run.dir={tmp_path}", timeout=120)
    assert r.returncode == 1  # Hydra's own error for a key its schema does not have
    assert "Could not override 'algo.gama'" in r.stderr and "Key 'gama' not in 'AlgoConfig'" in r.stderr


def test_non_finite_loss_stops_and_keeps_the_last_checkpoint(tmp_path):
    tr = Trainer(tiny_config("eval.interval=0", "episodes=4"), tmp_path)
    tr.train()
    before = (tmp_path / "train_state.pt").read_bytes()
    with torch.no_grad():
        for p in tr.maddpg.loss.value_network_params.values(True, True):
            p.fill_(float("nan"))
    with pytest.raises(NonFiniteLossError, match="non-finite loss"):
        tr.update()
    assert (tmp_path / "train_state.pt").read_bytes() == before


@pytest.mark.slow
def test_learning_curves_from_progress_csv(tiny_run, tmp_path):
    """The docs' learning-curve figure: progress.csv read back (eval rows only), one PNG written."""
    from glider_torchrl.eval.plots import learning_curves, main, read_progress

    p = read_progress(tiny_run)
    assert p["episodes"][-1] == 16 and np.isfinite(p["wall_time_s"]).all()
    assert np.isfinite(p["eval/mean_miss_km"]).any()  # the tiny run evaluates (eval.interval in experiment=tiny)
    out = tmp_path / "curves.png"
    learning_curves(out, {"a": tiny_run, "b": tiny_run}, paper={"mean_miss_km": 2.1, "hit_rate": 0.966})
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert main(["curves", str(tmp_path / "c2.png"), f"tiny={tiny_run}"]) == 0 and (tmp_path / "c2.png").is_file()
    assert main(["curves"]) == 2  # usage error, nothing written


def test_neighbor_action_critic_input_by_hand():
    from glider_torchrl.rl.models import NeighborActionInput

    obs = torch.arange(2 * 4 * 2, dtype=torch.float32).view(2, 4, 2)  # [B=2, N=4, obs_dim=2]
    action = torch.tensor([[0.1, 0.2, 0.3, 0.4], [-0.1, -0.2, -0.3, -0.4]]).unsqueeze(-1)
    idx = torch.tensor([[[1, 2], [0, 3], [3, 1], [2, 0]]] * 2)  # [B, N, k=2]
    z = NeighborActionInput()(obs, action, idx)
    assert z.shape == (2, 4, 2 + 1 + 2)
    torch.testing.assert_close(z[0, 2], torch.tensor([4.0, 5.0, 0.3, 0.4, 0.2]))  # o_2, a_2, a_3, a_1
    torch.testing.assert_close(z[1, 3], torch.tensor([14.0, 15.0, -0.4, -0.3, -0.1]))


def test_neighbor_scope_critic_sees_its_neighbours_actions_only(tmp_path):
    from glider_torchrl.keys import NEIGHBOR_INDEX

    tr = Trainer(tiny_config("algo.critic_scope=neighbors", "env.neighbors=1"), tmp_path / "nb")
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    td = _batch(n, d, b=8)
    td.set(NEIGHBOR_INDEX, torch.tensor([[1], [0], [1]]).expand(8, n, 1).clone())  # 0 <-> 1, 2 -> 1
    q0 = tr.maddpg.critic(td.clone())[Q_VALUE]
    flip1, flip2 = td.clone(), td.clone()
    flip1[ACTION][:, 1] = -flip1[ACTION][:, 1]
    flip2[ACTION][:, 2] = -flip2[ACTION][:, 2]
    q1, q2 = tr.maddpg.critic(flip1)[Q_VALUE], tr.maddpg.critic(flip2)[Q_VALUE]
    assert not torch.allclose(q0[:, 0], q1[:, 0])  # aircraft 1 is aircraft 0's neighbour
    assert torch.equal(q0[:, 0], q2[:, 0])  # aircraft 2 is not
    tr.maddpg.collector.shutdown()


def test_cluster_local_critic_starts_local_and_conditions_on_the_whole_cluster(tmp_path):
    """critic_scope=cluster_local: Q_i = joint_i(cluster) + local_i(o_i, a_i, neighbours' actions). The joint
    stream's output layer starts at zero, so at first a non-neighbour's action changes nothing; once that layer
    moves, every aircraft's action does (Eqs. 18-20). (The tiny run trains with it: the slow test below.)"""
    from glider_torchrl.keys import NEIGHBOR_INDEX

    tr = Trainer(
        tiny_config("experiment=[paper,tiny]", "algo.critic_scope=cluster_local", "env.neighbors=1"), tmp_path / "cl"
    )
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    td = _batch(n, d, b=8)
    td.set(NEIGHBOR_INDEX, torch.tensor([[1], [0], [1]]).expand(8, n, 1).clone())  # 0 <-> 1, 2 -> 1
    flip1, flip2 = td.clone(), td.clone()
    flip1[ACTION][:, 1] = -flip1[ACTION][:, 1]
    flip2[ACTION][:, 2] = -flip2[ACTION][:, 2]

    def q(x):
        return tr.maddpg.critic(x.clone())[Q_VALUE]

    assert not torch.allclose(q(td)[:, 0], q(flip1)[:, 0])  # the neighbour, through the local stream
    assert torch.equal(q(td)[:, 0], q(flip2)[:, 0])  # aircraft 2: the joint stream reads it, at zero weight
    two = tr.maddpg.critic.module[-1].module
    with torch.no_grad():
        for p in two.joint.params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))
    assert not torch.allclose(q(td)[:, 0], q(flip2)[:, 0])
    tr.maddpg.collector.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize(
    "scope",
    [
        ["algo.critic_scope=neighbors", "env.neighbors=1"],
        ["experiment=[paper,tiny]", "algo.critic_scope=cluster_local", "env.neighbors=1"],
    ],
    ids=["neighbors", "cluster_local"],
)
def test_the_tiny_run_trains_with_each_critic_scope(tmp_path, scope):
    """The tiny run end to end with the neighbour-action critic (the buffer carries the neighbour indices, now and
    next) and with the two-stream critic of the paper preset (its whole-cluster stream, at zero at the start, is
    trained): every critic weight the updates reach moves."""
    from glider_torchrl.keys import NEIGHBOR_INDEX

    tr = Trainer(tiny_config(*scope), tmp_path)
    before = {k: v.detach().clone() for k, v in tr.maddpg.critic.state_dict().items()}
    tr.train()
    assert json.loads((tmp_path / "final.json").read_text())["episodes"] == 16 and tr.counters["updates"] > 0
    assert {NEIGHBOR_INDEX, ("next",) + NEIGHBOR_INDEX} <= set(tr.maddpg.buffer.sample().keys(True))
    moved = {
        k for k, v in tr.maddpg.critic.state_dict().items() if v.is_floating_point() and not torch.equal(v, before[k])
    }
    assert moved and all(k in moved for k in before if "weight" in k), sorted(set(before) - moved)
    if "algo.critic_scope=cluster_local" in scope:
        joint = tr.maddpg.critic.module[-1].module.joint
        last = max({k[0] for k in joint.params.keys(True, True)}, key=int)
        assert float(joint.params[last, "weight"].abs().sum()) > 0  # its output layer left zero: it learnt


def test_training_and_flight_get_their_stacks_by_composition(tmp_path):
    """The training episodes fly the geofence and pay its override cost; the periodic evaluations fly the
    planner switch, the separation layer, then the geofence, as saved with the actors (so evaluate.py flies the
    same); actors and critics read the observation, never the datalink."""
    tr = Trainer(tiny_config("onboard.switch_m=800"), tmp_path / "a")
    assert [type(t) for t in tr.env.transform] == [Decode, Geofence, OverrideCost]
    assert [type(t) for t in tr.eval_env.transform] == [Decode, Geofence, Separation, PlannerSwitch]
    assert tr.env.base_env.datalink is None and tr.eval_env.base_env.datalink is not None
    payload = tr.actors_payload()
    env, onboard = payload["env"], payload["onboard"]
    assert onboard["switch_m"] == 800.0 and env["clusters"] == 4 and env["agents"] == 3 and "switch_m" not in env
    assert tr.actor.in_keys == [OBS]
    assert ("agents", "datalink") not in tr.maddpg.critic.in_keys
    bare = Trainer(tiny_config("onboard.layers=false"), tmp_path / "b")
    assert len(bare.env.transform) == 0 and len(bare.eval_env.transform) == 0


def test_the_learning_rate_schedule_by_hand(tmp_path):
    """Linear from the full rate at MADDPG iteration 1 to lr_end_frac of it at the last (5 of 20 episodes in
    clusters of 4): 1, 0.8125, 0.625, 0.4375, 0.25; a run of one iteration keeps the full rate."""
    cfg = tiny_config("algo.lr_end_frac=0.25", "episodes=20", "eval.interval=0")
    tr = Trainer(cfg, tmp_path / "a")
    tr.maddpg.collector.shutdown()
    assert tr.rl_iterations == 5
    for frac in (1.0, 0.8125, 0.625, 0.4375, 0.25):  # the rates of iterations 1..5, one schedule step after each
        assert tr.maddpg.opt_actor.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_actor * frac)
        assert tr.maddpg.opt_critic.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_critic * frac)
        tr.maddpg.step_schedules()
    one = Trainer(tiny_config("algo.lr_end_frac=0.25", "episodes=4", "eval.interval=0"), tmp_path / "b")
    one.maddpg.collector.shutdown()
    assert one.maddpg.opt_actor.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_actor)


@pytest.mark.slow
def test_learning_rates_fall_linearly_to_lr_end_frac(tmp_path):
    """Both rates at the last of 5 iterations are lr_end_frac of their start; a run with updates starts
    at iteration 1 with the full rate (read back from the optimisers after each run)."""
    cfg = tiny_config("algo.lr_end_frac=0.25", "episodes=20", "eval.interval=0")
    tr = Trainer(cfg, tmp_path / "a")
    tr.train()
    assert tr.maddpg.opt_actor.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_actor * 0.25)
    assert tr.maddpg.opt_critic.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_critic * 0.25)
    one = Trainer(tiny_config("algo.lr_end_frac=0.25", "episodes=4", "eval.interval=0"), tmp_path / "b")
    one.train()
    assert one.maddpg.opt_actor.param_groups[0]["lr"] == pytest.approx(cfg.algo.lr_actor)


@pytest.mark.parametrize("mode,scope", [("own", "cluster"), ("team", "cluster"), ("own", "cluster_local")])
def test_actor_gradient_own_comes_from_its_own_critic_only(tmp_path, mode, scope):
    """Eq. 18 (algo.actor_gradient=own): actor i follows dQ_i/da_i at a_i = mu_i(o_i), the others' actions as
    replayed, so changing another aircraft's critic leaves actor i's gradient as it was; DDPGLoss's default
    (team) sums every critic's value, so it does not."""
    from glider_torchrl.keys import NEIGHBOR_INDEX, REPLAYED_ACTION

    tr = Trainer(
        tiny_config("experiment=[paper,tiny]", f"algo.actor_gradient={mode}", f"algo.critic_scope={scope}"),
        tmp_path / mode,
    )
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    td = _batch(n, d, b=32)
    td.set(REPLAYED_ACTION, td.get(ACTION))
    td.set(NEIGHBOR_INDEX, torch.tensor([[1, 2], [0, 2], [1, 0]]).expand(32, n, 2).clone())

    def actor0_grad():
        loss = tr.maddpg.loss.loss_actor(td.clone() if mode == "own" else td.exclude(REPLAYED_ACTION))[0]
        grads = torch.autograd.grad(loss, tr.actor_params)
        return torch.cat([g[0].flatten() for g in grads])  # the unshared parameters of actor 0

    before = actor0_grad()
    with torch.no_grad():  # critic 1 only: its stacked parameters' row 1
        for p in tr.maddpg.loss.value_network_params.values(True, True):
            p[1].add_(torch.randn_like(p[1]))
    after = actor0_grad()
    assert before.abs().sum() > 0
    assert torch.allclose(before, after) == (mode == "own")


def test_open_choices_of_the_paper_preset_act_as_stated(tmp_path):
    """The paper preset's open choices: the actor starts near zero yaw acceleration (output layer from
    U(-0.003, 0.003)), both networks carry LayerNorms, and the critics learn from 0.1 x the reward."""
    from glider_torchrl.keys import REPLAYED_ACTION
    from glider_torchrl.rl.maddpg import as_learned

    tr = Trainer(tiny_config("experiment=[paper,tiny]", "algo.actor_last_init=0.003"), tmp_path / "p")
    n, d = tr.env.base_env.n_agents, tr.env.base_env.obs_dim
    td = _batch(n, d, b=64)
    default = Trainer(tiny_config("experiment=[paper,tiny]", "algo.actor_last_init=0"), tmp_path / "d")
    # 16 normalised ReLU features of order one through weights and a bias below 0.003 (PyTorch's: 1/sqrt(16))
    assert 0 < tr.actor(td.clone()).get(ACTION).abs().max() < 0.05 < default.actor(td.clone()).get(ACTION).abs().max()
    names = {type(m).__name__ for m in list(tr.actor.modules()) + list(tr.maddpg.critic.modules())}
    assert "LayerNorm" in names
    td.set(("next", "agents", "reward"), torch.ones(64, n, 1))
    tr.maddpg.buffer.extend(td.clone())  # what the critics learn from: the batches the buffer samples
    sampled = tr.maddpg.buffer.sample()
    torch.testing.assert_close(
        sampled.get(("next", "agents", "reward")), torch.full_like(sampled["next", "agents", "reward"], 0.1)
    )
    torch.testing.assert_close(as_learned(td.clone(), tr.cfg.algo).get(REPLAYED_ACTION), td.get(ACTION))
    plain = Trainer(tiny_config("experiment=[scratch,tiny]", "algo.actor_gradient=team"), tmp_path / "s")
    plain.maddpg.buffer.extend(td.clone())  # reward_scale 1 and the team gradient: neither
    assert plain.maddpg.buffer.sample().get(("next", "agents", "reward")).eq(1).all()
    assert REPLAYED_ACTION not in as_learned(td.clone(), plain.cfg.algo).keys(True)
    for t in (tr, default, plain):
        t.maddpg.collector.shutdown()
