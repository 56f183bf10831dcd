"""Evaluation: checkpoint loading, decentralised execution, metrics, report keys, refused checkpoints."""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from glider_torchrl.checkpoint import CheckpointError, atomic_save
from glider_torchrl.config import EnvConfig
from glider_torchrl.evaluate import check_compatible, load_actors
from glider_torchrl.env import GliderClusterEnv, layout_signature, observation_layout
from glider_torchrl.metrics import summarize, wilson_interval
from glider_torchrl.models import ACTION, OBS

ROOT = Path(__file__).resolve().parents[1]
REPORT_KEYS = ["rounds", "agents", "mean_miss_km", "median_miss_km", "p95_miss_km", "min_miss_km", "max_miss_km",
               "hit_rate", "hit_rate_1km", "collisions", "min_separation_km", "out_of_area", "decision_latency_ms",
               "mean_miss_km_ci95", "hit_rate_ci95", "policy", "scenario"]


def run(script, *args, timeout=300):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("tiny_for_eval")
    r = run("train.py", "experiment=tiny", "episodes=8", "logger=none", "progress=false", f"hydra.run.dir={run_dir}")
    assert r.returncode == 0, r.stderr[-3000:]
    return run_dir


def test_tiny_checkpoint_evaluates_and_writes_everything(tiny_ckpt, tmp_path):
    out = tmp_path / "eval"
    r = run("evaluate.py", f"checkpoint={tiny_ckpt}", "rounds=6", "policy=both", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    for name in ("learned", "baseline"):
        rep = report["policies"][name]
        for k in REPORT_KEYS:
            assert k in rep, k
        assert rep["rounds"] == 6 and rep["agents"] == 3
        assert 0 <= rep["hit_rate"] <= 1 and rep["min_miss_km"] <= rep["mean_miss_km"] <= rep["max_miss_km"]
    assert (out / "report.md").read_text().count("| mean miss (km) | 2.1 |") == 1
    for png in ("learned_trajectories_3d.png", "learned_ground_tracks.png", "learned_wind_speed.png",
                "baseline_ground_tracks.png", "miss_distribution.png", "overlay_ground_tracks.png"):
        assert (out / png).stat().st_size > 10_000, png
    z = np.load(out / "trajectories.npz")
    steps = 10  # tiny: t_f = 100 s, dt = 10 s
    assert z["learned/position"].shape == (6, steps + 1, 3, 3)
    assert z["baseline/wind"].shape == (6, steps + 1, 3, 2)
    assert z["target"].shape == (6, 3, 2) and float(z["dt"]) == 10.0
    # the miss recorded equals the distance of the last position to the target
    pos = z["learned/position"][:, -1, :, :2]
    assert np.allclose(np.linalg.norm(pos - z["target"], axis=-1) / 1000, z["learned/miss_km"], atol=1e-3)
    # both policies flew the same scenarios
    assert np.array_equal(z["learned/position"][:, 0], z["baseline/position"][:, 0])
    # the checkpoint carries the recipe's geofence (env.shield): the actors fly with it, the law without
    assert report["policies"]["learned"]["onboard_shield"] is True
    assert report["policies"]["baseline"]["onboard_shield"] is False


def test_report_path_override(tiny_ckpt, tmp_path):
    out, rep = tmp_path / "eval", tmp_path / "elsewhere" / "r.json"
    r = run("evaluate.py", f"checkpoint={tiny_ckpt}/actors.pt", "rounds=2", "figures=false", "trajectories=false",
            f"report={rep}", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(rep.read_text())["rounds"] == 2


def test_checkpoint_older_than_a_field_keeps_the_behaviour_it_was_trained_with(tiny_ckpt, tmp_path):
    """An actors.pt written before env.shield_escape_m / shield_sep_m existed (its shield ran every
    layer) is evaluated with EnvConfig's defaults for them (600 m, 800 m), not with conf/env/paper.yaml's
    recipe values (0: geofence only)."""
    payload = torch.load(tiny_ckpt / "actors.pt", weights_only=True)
    for k in ("shield_escape_m", "shield_sep_m"):
        del payload["env"][k]
    payload["env"]["shield"] = True
    old = tmp_path / "old_actors.pt"
    atomic_save(payload, old)
    out = tmp_path / "eval"
    r = run("evaluate.py", f"checkpoint={old}", "rounds=2", "figures=false", "trajectories=false", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    env = json.loads((out / "report.json").read_text())["scenario"]["env"]
    assert env["shield"] is True and env["shield_escape_m"] == 600.0 and env["shield_sep_m"] == 800.0


def test_actions_depend_on_own_observation_only(tiny_ckpt):
    actor, payload = load_actors(tiny_ckpt)
    n, d = payload["actor"]["n_agents"], payload["actor"]["obs_dim"]
    obs = torch.randn(5, n, d)
    a0 = actor(TensorDict({OBS: obs.clone()}, [5]))[ACTION]
    for j in range(n):
        pert = obs.clone()
        pert[:, j] += torch.randn(5, d)
        a1 = actor(TensorDict({OBS: pert}, [5]))[ACTION]
        others = [i for i in range(n) if i != j]
        assert torch.equal(a0[:, others], a1[:, others])
        assert not torch.allclose(a0[:, j], a1[:, j])


def test_metrics_on_hand_made_values():
    miss = torch.tensor([[0.5, 1.5, 6.0], [2.0, 0.2, 4.0]])
    coll = torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # one pair in round 0
    out = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    sep = torch.tensor([[0.4, 0.4, 3.0], [5.0, 6.0, 7.0]])
    m = summarize(miss, coll, out, sep)
    assert m["rounds"] == 2 and m["agents"] == 3
    assert m["mean_miss_km"] == pytest.approx(14.2 / 6)
    assert m["median_miss_km"] == pytest.approx(1.5)  # torch.median: lower of the two middle values
    assert m["min_miss_km"] == pytest.approx(0.2) and m["max_miss_km"] == pytest.approx(6.0)
    assert m["hit_rate"] == pytest.approx(5 / 6) and m["hit_rate_1km"] == pytest.approx(2 / 6)
    assert m["collisions"] == 1 and m["out_of_area"] == 1 and m["min_separation_km"] == pytest.approx(0.4)
    lo, hi = m["mean_miss_km_ci95"]
    assert lo < m["mean_miss_km"] < hi
    lo, hi = wilson_interval(5, 6)
    assert lo == pytest.approx(0.4365, abs=1e-3) and hi == pytest.approx(0.9699, abs=1e-3)


def test_missing_and_corrupt_checkpoints_fail_clearly(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_actors(tmp_path / "nothing.pt")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_actors(bad)
    other = tmp_path / "other.pt"
    atomic_save({"format": "something else"}, other)
    with pytest.raises(CheckpointError, match="not an actors.pt"):
        load_actors(other)


class Payload:  # any non-plain object; unpickling it would run code
    def __reduce__(self):
        return (os.system, ("touch /tmp/glider_torchrl_pwned",))


def test_pickled_objects_are_refused_not_executed(tmp_path):
    marker = Path("/tmp/glider_torchrl_pwned")
    marker.unlink(missing_ok=True)
    evil = tmp_path / "actors.pt"
    torch.save({"format": "glider-torchrl/actors/v1", "x": Payload()}, evil, pickle_protocol=2)
    with pytest.raises(CheckpointError, match="refused"):
        load_actors(evil)
    assert not marker.exists()
    with open(tmp_path / "plain_pickle.pt", "wb") as f:
        pickle.dump(Payload(), f)
    with pytest.raises(CheckpointError):
        load_actors(tmp_path / "plain_pickle.pt")
    assert not marker.exists()


def test_mismatched_checkpoint_fails_clearly(tiny_ckpt, tmp_path):
    _, payload = load_actors(tiny_ckpt)
    env4 = GliderClusterEnv({"agents": 4, "clusters": 1, "neighbors": 2, "dt": 10.0})
    with pytest.raises(CheckpointError, match="agents=3"):
        check_compatible(payload, env4, "ckpt")
    env_layout = GliderClusterEnv({"agents": 3, "clusters": 1, "neighbors": 1, "dt": 10.0})
    with pytest.raises(CheckpointError, match="observation layout"):
        check_compatible(payload, env_layout, "ckpt")
    r = run("evaluate.py", f"checkpoint={tiny_ckpt}", "agents=5", "rounds=2", f"hydra.run.dir={tmp_path / 'e'}")
    assert r.returncode == 2 and "agents=3" in r.stderr
    r = run("evaluate.py", f"checkpoint={tmp_path / 'missing'}", f"hydra.run.dir={tmp_path / 'e2'}")
    assert r.returncode == 2 and "not found" in r.stderr


def test_actors_trained_without_intent_fly_an_env_with_it(tiny_ckpt, tmp_path):
    """The datalink-only intent features come after the policy's observation: a checkpoint trained
    without them passes the layout check of an env with them (its actors read the same prefix), and
    one trained with them does not fit an env without them."""
    _, payload = load_actors(tiny_ckpt)
    cfg = dict(payload["env"]) | {"clusters": 1}
    without = dict(payload, layout_signature=layout_signature(
        observation_layout(EnvConfig(**(cfg | {"neighbor_intent": False})))))
    check_compatible(without, GliderClusterEnv(cfg | {"neighbor_intent": True}), "ckpt")
    with pytest.raises(CheckpointError, match="observation layout"):
        check_compatible(dict(payload, layout_signature=layout_signature(
            observation_layout(EnvConfig(**(cfg | {"neighbor_intent": True}))))),
            GliderClusterEnv(cfg | {"neighbor_intent": False}), "ckpt")


def test_fly_reports_the_aircraft_the_planner_switch_flew():
    """With env.shield_switch_m > 0, fly() counts the aircraft the switch flew at one decision or more, and
    splits the mean miss between them and the others; the split recombines to the mean."""
    from glider_torchrl.baseline import make_baseline_policy
    from glider_torchrl.evaluate import fly

    env = GliderClusterEnv({"agents": 6, "clusters": 4, "shield": True, "shield_fence_m": 0.0, "shield_switch_m": 2000.0,
                            "neighbor_intent": True, "shield_switch_latch": True, "record": True}, {"mode": "none"}, seed=0)
    # the law without avoidance as the "actor": the switch has conflicts to resolve on a 2 km radius
    actor = make_baseline_policy(env, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    metrics, traj = fly(env, actor, seed=5)
    n = metrics["switched_aircraft"]
    assert n == int(traj["switched"].sum()) and 0 < n < 24
    total = 24 * metrics["mean_miss_km"]
    recombined = n * metrics["switched_mean_miss_km"] + (24 - n) * metrics["unswitched_mean_miss_km"]
    assert abs(total - recombined) < 1e-4
    no_switch = GliderClusterEnv({"agents": 6, "clusters": 4, "shield": True, "shield_fence_m": 0.0, "record": True,
                                  "neighbor_intent": True},
                                 {"mode": "none"}, seed=0)
    assert "switched_aircraft" not in fly(no_switch, actor, seed=5)[0]
