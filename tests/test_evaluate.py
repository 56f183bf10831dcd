"""Evaluation: checkpoint loading and migration, decentralised execution, metrics against the flown tracks,
report keys, refused checkpoints, the planner switch's figures."""

from __future__ import annotations

import json
import os
import pickle
import shlex
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from glider_torchrl.config import EnvConfig, compose, to_object
from glider_torchrl.env import GliderClusterEnv, observation_layout
from glider_torchrl.env.metrics import rollout_metrics, round_ci95, summarize, terminal_info
from glider_torchrl.env.observation import layout_signature
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.eval.evaluate import check_compatible, fly, load_actors
from glider_torchrl.eval.report import PAPER, REPORT_ROWS
from glider_torchrl.guidance import ClassicalPolicy, PlannerGains, ReflexGains
from glider_torchrl.keys import ACTION, OBS
from glider_torchrl.onboard import OnboardConfig, flight_stack
from glider_torchrl.removed import ADDED
from glider_torchrl.rl.checkpoint import (
    ACTORS_FORMAT,
    ACTORS_V1,
    ACTORS_V2,
    CheckpointError,
    atomic_save,
    flown_onboard,
    migrate_actors,
    safe_load,
)
from glider_torchrl.rl.models import AnySize
from glider_torchrl.rl.trainer import Trainer
from glider_torchrl.sim.config import ScenarioConfig

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "models" / "reference" / "actors.pt"
REPORT_KEYS = [
    "rounds",
    "agents",
    "mean_miss_km",
    "median_miss_km",
    "p95_miss_km",
    "min_miss_km",
    "max_miss_km",
    "hit_rate",
    "hit_rate_1km",
    "collisions",
    "min_separation_km",
    "out_of_area",
    "decision_latency_ms",
    "mean_miss_km_ci95",
    "hit_rate_ci95",
    "policy",
    "scenario",
]
SWITCH_KEYS = [
    "switched_aircraft",
    "switch_share",
    "switch_decision_share",
    "switched_mean_miss_km",
    "unswitched_mean_miss_km",
]
NO_COMPILE = OnboardConfig(compile=False)  # the recipe's layers, without the switch's one-off compile


def run(script, *args, timeout=300):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, script, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    """A run directory of experiment=tiny (3 aircraft, dt = 10 s, the recipe's onboard layers), 8 episodes of
    MADDPG (experiment=scratch: actors on the observation alone; test_teacher.py evaluates the map's actors)."""
    run_dir = tmp_path_factory.mktemp("tiny_for_eval")
    cfg = to_object(compose("train", ["experiment=[scratch,tiny]", "episodes=8", "logger=none", "progress=false"]))
    Trainer(cfg, run_dir).train()
    for name in ("actors.pt", "best_actors.pt", "final.json", "progress.csv", "train_state.pt"):
        assert (run_dir / name).is_file(), name
    return run_dir


def _pair_geometry(pos, radius_m):
    """From recorded positions [R, T+1, N, 2] (m): the colliding pairs of each round and each aircraft's
    closest approach to any other (km), both over the straight relative motion between the recorded
    instants, as the env counts them."""
    rel = pos[:, :, None, :, :] - pos[:, :, :, None, :]  # [R, T+1, i, j, 2]
    a, b = rel[:, :-1], rel[:, 1:]
    d = b - a
    s = np.clip(-(a * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-6), 0.0, 1.0)
    closest = np.linalg.norm(a + s[..., None] * d, axis=-1)  # [R, T, i, j]
    n = pos.shape[2]
    closest[..., np.arange(n), np.arange(n)] = np.inf
    closest = closest.min(1)  # [R, i, j], over the flight
    pairs = int((np.triu(closest < radius_m, 1)).sum())
    return pairs, closest.min(-1) / 1000.0


@pytest.mark.slow
def test_tiny_checkpoint_evaluates_and_writes_everything(tiny_ckpt, tmp_path):
    out = tmp_path / "eval"
    r = run("evaluate.py", f"checkpoint={tiny_ckpt}", "rounds=6", "policy=both", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["rounds"] == 6 and report["agents"] == 3
    z = np.load(out / "trajectories.npz")
    steps = 10  # tiny: t_f = 100 s, dt = 10 s
    assert z["learned/position"].shape == (6, steps + 1, 3, 3)
    assert z["baseline/wind"].shape == (6, steps + 1, 3, 2)
    assert z["target"].shape == (6, 3, 2) and float(z["dt"]) == 10.0
    # both policies flew the same scenarios
    assert np.array_equal(z["learned/position"][:, 0], z["baseline/position"][:, 0])
    for name in ("learned", "baseline"):
        rep = report["policies"][name]
        for k in REPORT_KEYS:
            assert k in rep, k
        assert rep["rounds"] == 6 and rep["agents"] == 3 and rep["policy"] == name
        # the miss recorded equals the distance of the last position to the target
        pos = z[f"{name}/position"]
        miss = z[f"{name}/miss_km"]
        assert np.allclose(np.linalg.norm(pos[:, -1, :, :2] - z["target"], axis=-1) / 1000, miss, atol=1e-3)
        # and the report's figures are those of the recorded misses
        m = np.sort(miss.reshape(-1).astype(np.float64))
        assert rep["mean_miss_km"] == pytest.approx(m.mean(), rel=1e-6)
        assert rep["median_miss_km"] == pytest.approx(m[(m.size - 1) // 2], rel=1e-6)  # the lower middle value
        assert rep["p95_miss_km"] == pytest.approx(np.quantile(m, 0.95), rel=1e-6)
        assert (rep["min_miss_km"], rep["max_miss_km"]) == pytest.approx((m[0], m[-1]), rel=1e-6)
        assert rep["hit_rate"] == pytest.approx(float((m <= 5.0).mean()))
        assert rep["hit_rate_1km"] == pytest.approx(float((m <= 1.0).mean()))
        # collisions, separation and exits from the recorded tracks
        pairs, closest_km = _pair_geometry(pos[..., :2].astype(np.float64), 500.0)
        assert rep["collisions"] == pairs
        assert rep["min_separation_km"] == pytest.approx(float(closest_km.min()), abs=2e-3)
        outside = (pos[..., 0] < 0) | (pos[..., 0] > 105000.0) | (pos[..., 1] < 0) | (pos[..., 1] > 75000.0)
        assert rep["out_of_area"] == int(outside.any(1).sum())
        assert rep["density_per_1000km2"] == pytest.approx(3 / (105.0 * 75.0) * 1000.0)
        assert rep["closest_approach_p1_km"] == pytest.approx(float(np.quantile(closest_km, 0.01)), abs=2e-3)
        assert rep["scenario"]["decisions"] == steps and rep["scenario"]["env"]["dt"] == 10.0
    learned, baseline = report["policies"]["learned"], report["policies"]["baseline"]
    # the checkpoint carries the recipe's onboard layers: the actors fly with them, the law without
    assert learned["onboard_layers"] is True and baseline["onboard_layers"] is False
    assert learned["scenario"]["onboard"]["switch_m"] == OnboardConfig().switch_m
    assert "switch_m" not in learned["scenario"]["env"]
    assert "geofence_override_share" in learned and "geofence_override_share" not in baseline
    assert all(k not in baseline for k in SWITCH_KEYS)
    switched = z["learned/switched"]
    assert switched.shape == (6, 3) and "baseline/switched" not in z.files
    assert learned["switched_aircraft"] == int(switched.sum())
    assert learned["switch_share"] == pytest.approx(switched.mean())
    # report.md: the paper's column once, the switch's rows only for the policy that flew it
    md = (out / "report.md").read_text()
    assert md.count(f"| mean miss (km) | {PAPER['mean_miss_km']} |") == 1
    assert f"| aircraft the planner switch flew |  | {learned['switched_aircraft']} |  |" in md
    table = [line for line in md.splitlines() if line.startswith("|")]
    # the header, the rule and every row the learned policy flies: all but the in-flight reallocation's two
    assert len(table) == 2 + len(REPORT_ROWS) - 2 and "reassignments per round" not in md
    for png in (
        "learned_trajectories_3d.png",
        "learned_ground_tracks.png",
        "learned_wind_speed.png",
        "baseline_ground_tracks.png",
        "miss_distribution.png",
        "overlay_ground_tracks.png",
    ):
        assert (out / png).stat().st_size > 10_000, png


def test_evaluate_writes_both_policies_figures_of_the_recorded_tracks(tiny_ckpt, tmp_path):
    """The library call evaluate.py makes (2 rounds of the tiny checkpoint, policy=both), in the default run: the
    report's figures are those of the recorded tracks, both policies fly the same scenarios, every file is
    written (report.json at report_path, report.md, trajectories.npz, the figures)."""
    from glider_torchrl.eval.evaluate import evaluate

    cfg = to_object(compose("evaluate", ["env=tiny", "agents=3", "rounds=2"]))
    _, payload = load_actors(tiny_ckpt)
    env_cfg = EnvConfig(**(dict(payload["env"]) | {"record": False}))
    out, rep_path = tmp_path / "eval", tmp_path / "elsewhere" / "r.json"
    report = evaluate(
        env_cfg,
        cfg.wind,
        cfg.reward,
        policy="both",
        checkpoint=tiny_ckpt,
        rounds=2,
        seed=2024,
        out_dir=out,
        report_path=rep_path,
        figures=True,
        trajectories=True,
        latency_repeats=0,
    )
    written = json.loads(rep_path.read_text())
    assert all("decision_latency_ms" not in r for r in written["policies"].values())  # latency_repeats=0: not timed
    assert "decision latency" not in (out / "report.md").read_text()
    assert written["rounds"] == 2 and set(written["policies"]) == {"learned", "baseline"}
    assert written["policies"]["learned"]["mean_miss_km"] == report["policies"]["learned"]["mean_miss_km"]
    assert not (out / "report.json").exists()
    z = np.load(out / "trajectories.npz")
    assert z["learned/position"].shape == (2, 11, 3, 3) and np.array_equal(
        z["learned/position"][:, 0], z["baseline/position"][:, 0]
    )
    for name in ("learned", "baseline"):
        rep, pos, miss = report["policies"][name], z[f"{name}/position"], z[f"{name}/miss_km"]
        assert np.allclose(np.linalg.norm(pos[:, -1, :, :2] - z["target"], axis=-1) / 1000, miss, atol=1e-3)
        assert rep["mean_miss_km"] == pytest.approx(float(miss.astype(np.float64).mean()), rel=1e-6)
        assert rep["collisions"] == _pair_geometry(pos[..., :2].astype(np.float64), 500.0)[0]
    assert report["policies"]["learned"]["switch_share"] == pytest.approx(z["learned/switched"].mean())
    assert "| aircraft the planner switch flew |" in (out / "report.md").read_text()
    for png in ("learned_ground_tracks.png", "baseline_ground_tracks.png", "miss_distribution.png"):
        assert (out / png).stat().st_size > 10_000, png


def test_best_actors_and_the_learning_curve_of_the_tiny_run(tiny_ckpt, tmp_path):
    """best_actors.pt is the evaluation of least mean miss + 1 km x unsafe events per round (the eval rows of
    progress.csv recomputed by hand); the docs' learning-curve figure reads progress.csv back."""
    import csv

    from glider_torchrl.eval.plots import learning_curves, main, read_progress

    with open(tiny_ckpt / "progress.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["eval/mean_miss_km"]]
    assert len(rows) == 8 // 4 // 2  # 4 clusters per iteration, eval every 2 iterations
    scores = [
        float(r["eval/mean_miss_km"]) + (float(r["eval/collisions"]) + float(r["eval/out_of_area"])) / 4 for r in rows
    ]
    best = safe_load(tiny_ckpt / "best_actors.pt")
    assert best["selection"]["score"] == pytest.approx(min(scores), rel=1e-6)
    assert best["episodes"] == int(rows[scores.index(min(scores))]["episodes"])
    p = read_progress(tiny_ckpt)
    assert p["episodes"][-1] == 8 and np.isfinite(p["eval/mean_miss_km"]).sum() == len(rows)
    learning_curves(tmp_path / "curves.png", {"tiny": tiny_ckpt}, paper={"mean_miss_km": 2.1, "hit_rate": 0.966})
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["curves"]) == 2  # usage error, nothing written


@pytest.mark.slow
def test_report_path_override(tiny_ckpt, tmp_path):
    out, rep = tmp_path / "eval", tmp_path / "elsewhere" / "r.json"
    r = run(
        "evaluate.py",
        f"checkpoint={tiny_ckpt}/actors.pt",
        "rounds=2",
        "figures=false",
        "trajectories=false",
        f"report={rep}",
        f"hydra.run.dir={out}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(rep.read_text())["rounds"] == 2
    assert not (out / "report.json").exists() and not (out / "trajectories.npz").exists()
    assert not list(out.glob("*.png"))


def test_actions_depend_on_own_observation_only(tiny_ckpt):
    actor, payload = load_actors(tiny_ckpt)
    n, d = payload["actor"]["n_agents"], payload["actor"]["obs_dim"]
    obs = torch.randn(5, n, d)
    a0 = actor(TensorDict({OBS: obs.clone()}, [5]))[ACTION]
    assert a0.shape == (5, n, 1)
    for j in range(n):
        pert = obs.clone()
        pert[:, j] += torch.randn(5, d)
        a1 = actor(TensorDict({OBS: pert}, [5]))[ACTION]
        others = [i for i in range(n) if i != j]
        assert torch.equal(a0[:, others], a1[:, others])
        assert not torch.allclose(a0[:, j], a1[:, j])


def test_intervals_resample_whole_rounds_and_respect_a_heavy_tail():
    """round_ci95: rounds that are copies of one another give the point; one aircraft 30 km off among 1199 near
    0.1 km gives an interval above 0 that holds the mean, skewed towards the tail; and it is the interval of
    whole rounds: the same aircraft shuffled across rounds (independent again) gives a narrower one."""
    same = torch.tensor([[0.1, 0.3, 0.2]]).expand(50, 3)
    assert round_ci95(same) == pytest.approx([0.2, 0.2])
    g = torch.Generator().manual_seed(1)
    miss = 0.1 + 0.05 * torch.rand(100, 12, generator=g)
    miss[7, 3] = 30.0
    lo, hi = round_ci95(miss)
    mean = float(miss.mean())
    assert 0 < lo < mean < hi and hi - mean > mean - lo
    rounds = 0.1 + 0.1 * torch.rand(100, 1, generator=g) + 0.01 * torch.rand(100, 12, generator=g)  # shared per round
    shuffled = rounds.reshape(-1)[torch.randperm(1200, generator=g)].reshape(100, 12)
    width = lambda ci: ci[1] - ci[0]  # noqa: E731
    assert width(round_ci95(rounds)) > 2 * width(round_ci95(shuffled))


def test_metrics_on_hand_made_values():
    miss = torch.tensor([[0.5, 1.5, 6.0], [2.0, 0.2, 4.0]])
    coll = torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # one pair in round 0
    out = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    sep = torch.tensor([[0.4, 0.4, 3.0], [5.0, 6.0, 7.0]])
    m = summarize(miss, coll, out, sep)
    assert m["rounds"] == 2 and m["agents"] == 3
    assert m["mean_miss_km"] == pytest.approx(14.2 / 6)
    assert m["median_miss_km"] == pytest.approx(1.5)  # torch.median: lower of the two middle values
    assert m["p95_miss_km"] == pytest.approx(4.0 + 0.75 * (6.0 - 4.0))  # sorted 0.2 .. 6: at 0.95 * 5 = 4.75
    assert m["min_miss_km"] == pytest.approx(0.2) and m["max_miss_km"] == pytest.approx(6.0)
    assert m["hit_rate"] == pytest.approx(5 / 6) and m["hit_rate_1km"] == pytest.approx(2 / 6)
    assert m["collisions"] == 1 and m["out_of_area"] == 1 and m["min_separation_km"] == pytest.approx(0.4)
    # two rounds: resampled whole, the mean over the rounds drawn lies between the two rounds' means
    lo, hi = m["mean_miss_km_ci95"]
    assert 6.2 / 3 - 1e-9 <= lo <= 14.2 / 6 <= hi <= 8.0 / 3 + 1e-9
    assert 1 + 1e-9 >= m["hit_rate_ci95"][1] >= 5 / 6 >= m["hit_rate_ci95"][0] >= 2 / 3 - 1e-9
    # a tighter hit threshold moves the hits
    assert summarize(miss, coll, out, sep, hit_km=1.0)["hit_rate"] == pytest.approx(2 / 6)
    # the closest approach's percentiles: 101 aircraft at 0, 0.01, ..., 1 km
    z = torch.zeros(1, 101)
    m = summarize(z, z, z, torch.arange(101.0).view(1, 101) / 100)
    assert (m["closest_approach_p1_km"], m["closest_approach_p5_km"], m["closest_approach_median_km"]) == pytest.approx(
        (0.01, 0.05, 0.5)
    )


def _rollout(done_last: bool) -> TensorDict:
    """A hand-made rollout [B=2, T=3] of N=2 aircraft: the terminal values are the last step's."""
    B, T, N = 2, 3, 2
    info = {k: torch.zeros(B, T, N, 1) for k in ("distance_km", "collisions", "out_of_area", "min_separation_km")}
    info["distance_km"][:, -1] = torch.tensor([[[0.5], [7.0]], [[2.0], [1.0]]])
    info["distance_km"][:, 0] = 100.0  # earlier steps must not count
    info["collisions"][:, -1, 0] = 1.0
    info["collisions"][:, -1, 1] = 1.0
    info["min_separation_km"][:] = 9.0
    info["min_separation_km"][1, -1, 1] = 0.3
    done = torch.zeros(B, T, N, 1, dtype=torch.bool)
    done[:, -1] = done_last
    return TensorDict(
        {"next": {"agents": TensorDict({"info": TensorDict(info, [B, T, N]), "done": done}, [B, T, N])}}, [B, T]
    )


def test_terminal_info_reads_the_last_step_and_needs_full_episodes():
    ro = _rollout(done_last=True)
    t = terminal_info(ro)
    torch.testing.assert_close(t["miss_km"], torch.tensor([[0.5, 7.0], [2.0, 1.0]]))
    m = rollout_metrics(ro)
    assert m["mean_miss_km"] == pytest.approx(10.5 / 4) and m["hit_rate"] == pytest.approx(3 / 4)
    assert m["collisions"] == 2 and m["min_separation_km"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="t_f"):
        terminal_info(_rollout(done_last=False))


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
    # a run directory stands for its actors.pt
    with pytest.raises(CheckpointError, match="not found"):
        load_actors(tmp_path)


class Payload:  # any non-plain object; unpickling it would run code
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


def test_pickled_objects_are_refused_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "actors.pt"
    torch.save({"format": ACTORS_V1, "x": Payload(marker)}, evil, pickle_protocol=2)
    with pytest.raises(CheckpointError, match="refused"):
        load_actors(evil)
    assert not marker.exists()
    with open(tmp_path / "plain_pickle.pt", "wb") as f:
        pickle.dump(Payload(marker), f)
    with pytest.raises(CheckpointError):
        load_actors(tmp_path / "plain_pickle.pt")
    assert not marker.exists()
    # the marker mechanism works: unpickled without the guard, the payload does run
    pickle.loads(pickle.dumps(Payload(marker)))
    assert marker.exists()


def test_mismatched_checkpoint_fails_clearly(tiny_ckpt, tmp_path):
    _, payload = load_actors(tiny_ckpt)
    env3 = GliderClusterEnv({"agents": 3, "clusters": 1, "neighbors": 2, "dt": 10.0})
    check_compatible(payload, env3, "ckpt")  # the scenario it was trained on fits
    env4 = GliderClusterEnv({"agents": 4, "clusters": 1, "neighbors": 2, "dt": 10.0})
    with pytest.raises(CheckpointError, match="agents=3"):
        check_compatible(payload, env4, "ckpt")
    env_layout = GliderClusterEnv({"agents": 3, "clusters": 1, "neighbors": 1, "dt": 10.0})
    with pytest.raises(CheckpointError, match="observation layout"):
        check_compatible(payload, env_layout, "ckpt")


def test_cli_names_a_missing_checkpoint(tmp_path):
    r = run("evaluate.py", f"checkpoint={tmp_path / 'missing'}", f"hydra.run.dir={tmp_path / 'e2'}")
    assert r.returncode == 2 and "error:" in r.stderr and "not found" in r.stderr, r.stderr[-2000:]


def test_cli_threads_sets_torchs_threads_and_the_report_records_them(tmp_path):
    out = tmp_path / "e3"
    r = run(
        "evaluate.py",
        "policy=baseline",
        "agents=3",
        "rounds=1",
        "figures=false",
        "trajectories=false",
        "latency_repeats=0",
        "threads=5",
        f"hydra.run.dir={out}",
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((out / "report.json").read_text())["scenario"]["torch_threads"] == 5  # not this machine's default


# ---------------------------------------------------------------------- any cluster size
def test_missing_neighbour_slots_repeat_the_farthest_other():
    """3 aircraft observed with k = 3 slots: the first two slots are what k = 2 observes, the third repeats the
    second (the farthest other); the rest of the observation is unchanged."""
    cfg = {"agents": 3, "clusters": 4, "dt": 10.0}
    env2 = GliderClusterEnv(cfg | {"neighbors": 2}, seed=3)
    env3 = GliderClusterEnv(cfg | {"neighbors": 3}, seed=3)
    o2, o3 = env2.reset()[OBS], env3.reset()[OBS]
    L2, L3 = env2.layout, env3.layout
    assert (L2.k, L3.k) == (2, 3) and o3.shape[-1] - o2.shape[-1] == 6  # one more slot of 6 features
    own = L2.slices["neighbor_rel_pos"].start
    assert torch.equal(o3[..., :own], o2[..., :own])
    for name, per in (
        ("neighbor_rel_pos", 2),
        ("neighbor_rel_vel", 2),
        ("neighbor_distance", 1),
        ("neighbor_yaw_rate", 1),
    ):
        b2 = L2.get(o2, name).unflatten(-1, (2, per))
        b3 = L3.get(o3, name).unflatten(-1, (3, per))
        assert torch.equal(b3[..., :2, :], b2), name
        assert torch.equal(b3[..., 2, :], b2[..., 1, :]), name
    with pytest.raises(Exception, match="neighbors"):
        GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 1})


def test_shared_actors_fly_any_cluster_size_with_the_same_policy(tiny_ckpt):
    """Rebuilt for 5 or 2 aircraft, the shared actor gives each aircraft the action the trained 3-aircraft actor
    gives it on the same observation."""
    actor3, payload = load_actors(tiny_ckpt)
    d = payload["actor"]["obs_dim"]
    for n in (5, 2):
        actor_n, p_n = load_actors(tiny_ckpt, agents=n)
        assert p_n["actor"]["n_agents"] == n and p_n["trained_agents"] == 3
        obs = torch.randn(4, n, d, generator=torch.Generator().manual_seed(n))
        a_n = actor_n(TensorDict({OBS: obs}, [4]))[ACTION]
        for i in range(n):
            rows = torch.stack([obs[:, i]] * 3, 1)  # aircraft i's observation in each of the 3 trained slots
            a3 = actor3(TensorDict({OBS: rows}, [4]))[ACTION]
            assert torch.allclose(a_n[:, i], a3[:, 0], atol=1e-6) and torch.allclose(a3[:, 0], a3[:, 2], atol=1e-6)
        # the trained actor regrouping any n aircraft into clusters of 3 (the teacher's mixed sizes) agrees
        with torch.no_grad():
            assert torch.allclose(AnySize(actor3.module, 3)(obs), a_n, atol=1e-6)


@pytest.mark.slow
def test_cli_flies_shared_actors_at_another_cluster_size(tiny_ckpt, tmp_path):
    for n in (5, 2):
        out = tmp_path / f"n{n}"
        r = run(
            "evaluate.py",
            f"checkpoint={tiny_ckpt}",
            f"agents={n}",
            "rounds=2",
            "figures=false",
            "trajectories=false",
            f"hydra.run.dir={out}",
        )
        assert r.returncode == 0, r.stderr[-2000:]
        rep = json.loads((out / "report.json").read_text())
        assert rep["agents"] == n and rep["trained_agents"] == 3 and rep["rounds"] == 2
        assert rep["scenario"]["env"]["neighbors"] == 2  # the k it was trained with, padded where n - 1 < k


def _unshared(tiny_ckpt, out: Path) -> Path:
    """The tiny checkpoint's actors as one network per aircraft (weights drawn at random)."""
    from glider_torchrl.rl.models import make_actor

    _, payload = load_actors(tiny_ckpt)
    spec = dict(payload["actor"], share_params=False)
    torch.manual_seed(0)
    atomic_save(dict(payload, actor=spec, state_dict=make_actor(spec).state_dict()), out / "actors.pt")
    return out


def test_unshared_actors_are_refused_at_another_cluster_size(tiny_ckpt, tmp_path):
    path = _unshared(tiny_ckpt, tmp_path)
    load_actors(path, agents=3)  # the trained size flies
    with pytest.raises(CheckpointError, match=r"one actor network per aircraft .*agents=3.*agents=5"):
        load_actors(path, agents=5)


@pytest.mark.slow
def test_cli_refuses_unshared_actors_at_another_cluster_size(tiny_ckpt, tmp_path):
    path = _unshared(tiny_ckpt, tmp_path)
    r = run("evaluate.py", f"checkpoint={path}", "agents=5", "rounds=2", f"hydra.run.dir={tmp_path / 'e'}")
    assert r.returncode == 2 and "one actor network per aircraft" in r.stderr, r.stderr[-2000:]


# ---------------------------------------------------------------------- actors.pt v1 -> v2
V1_ENV = {
    "substeps": 1,
    "conflict_features": False,
    "conflict_scale": 2000.0,
    "conflict_horizon_s": 20.0,
    "edge_features": False,
    "edge_scale": 10000.0,
    "neighbor_intent": True,
    "shield_escape_m": 0.0,
    "shield_sep_m": 0.0,
    "shield_dc_m": 0.0,
    "shield_dc_s": 20.0,
    "shield_switch_train": False,
    "shield_switch_latch": True,
    "shield_neighbors": -1,
}
V1_REWARD = {"w_conflict": 0.0, "conflict_m": 1000.0, "conflict_s": 10.0, "w_edge": 0.0, "edge_m": 2000.0}


V2_NAMES = {
    "layers": "shield",
    "fence_m": "shield_fence_m",
    "fence_s": "shield_fence_s",
    "switch_m": "shield_switch_m",
    "switch_s": "shield_switch_s",
    "compile": "shield_compile",
    "conflict_map": "conflict_map",
    "assign_every_s": "assign_every_s",
    "assign_switch_km": "assign_switch_km",
}  # written out by hand


def as_v2(payload: dict) -> dict:
    """The actors.pt that the code before the onboard node wrote for the same actors: the onboard layers' options
    in "env", under their old names (the options added since, such as the separation layer's, it did not have)."""
    old = {V2_NAMES[k]: v for k, v in payload["onboard"].items() if k in V2_NAMES}
    out = {k: v for k, v in payload.items() if k != "onboard"}
    env = {k: v for k, v in payload["env"].items() if f"env.{k}" not in ADDED}  # fields it did not have
    return dict(out, format=ACTORS_V2, env=env | old)


def as_sensed(payload: dict) -> dict:
    """The same actors saved as trained on the wind cue of the code before env.wind_estimate: the wind sensed at
    the decision (what every v1 and v2 file flew)."""
    return dict(
        payload, env=dict(payload["env"], wind_estimate="sensed"), layout_signature=layout_signature(payload["layout"])
    )


def as_v1(payload: dict) -> dict:
    """The actors.pt that the code before the datalink wrote for the same actors: the intent blocks at the
    end of the layout (after what the actor reads), and the fields of the options removed since."""
    payload = as_v2(payload)
    k = int(payload["env"]["neighbors"])
    layout = [list(e) for e in payload["layout"]] + [["neighbor_target_xy", 2 * k], ["neighbor_precedes", k]]
    return dict(
        payload,
        format=ACTORS_V1,
        layout=layout,
        layout_signature=layout_signature(layout),
        env=dict(payload["env"]) | V1_ENV,
        reward=dict(payload["reward"]) | V1_REWARD,
        actor=dict(payload["actor"]) | {"residual": None, "authority": 0.0},
    )


def _flight(payload: dict, rounds: int = 2, seed: int = 0):
    env_cfg = EnvConfig(**(dict(payload["env"]) | {"clusters": rounds, "record": True}))
    onboard = OnboardConfig(**(dict(payload["onboard"]) | {"compile": False}))
    env = GliderClusterEnv(env_cfg.scenario(), payload["wind"], RewardConfig(), seed=seed, datalink=onboard.switch)
    return flight_stack(env, onboard)


def test_v1_actors_are_migrated_and_fly_as_the_v3_file(tiny_ckpt, tmp_path):
    actor2, v2 = load_actors(tiny_ckpt)  # v3, the current format
    v2 = as_sensed(v2)
    v1 = as_v1(v2)
    assert sum(s for _, s in v1["layout"]) == v2["actor"]["obs_dim"] + 3 * int(v2["env"]["neighbors"])
    m = migrate_actors(v1, "v1")
    assert m["format"] == ACTORS_FORMAT
    assert m["layout"] == v2["layout"] and m["layout_signature"] == v2["layout_signature"]
    # only the current fields are left: they build the current configs
    assert set(m["env"]) == {f.name for f in fields(EnvConfig)}
    # the options of then, moved; those added since come from the defaults at flight (flown_onboard)
    assert m["onboard"] == {k: v for k, v in v2["onboard"].items() if k in V2_NAMES}
    assert flown_onboard(m) == flown_onboard(v2)
    assert set(m["reward"]) == {f.name for f in fields(RewardConfig)}
    assert m["actor"] == v2["actor"]
    EnvConfig(**m["env"]).validate()
    # the file loads, fits the env it was trained on, and flies exactly as the v2 file of the same actors
    path = tmp_path / "v1" / "actors.pt"
    atomic_save(v1, path)
    assert safe_load(path)["format"] == ACTORS_V1
    actor1, m1 = load_actors(path.parent)
    assert m1["format"] == ACTORS_FORMAT
    env = _flight(m1)
    check_compatible(m1, env.base_env, str(path))
    metrics1, traj1 = fly(env, actor1, seed=3)
    metrics2, traj2 = fly(_flight(v2), actor2, seed=3)
    assert torch.equal(traj1["position"], traj2["position"])
    assert metrics1 == metrics2
    # the current format is passed through as it is
    assert migrate_actors(v2, "v3") == v2


def test_v2_actors_get_their_onboard_node():
    """v2 kept the onboard layers' options in "env" under their old names: migrated, each value is under its new
    name in "onboard" (written out by hand), and "env" holds the scenario alone."""
    env = dict(ScenarioConfig().__dict__)
    old = {
        "shield": False,
        "shield_fence_m": 400.0,
        "shield_fence_s": 50.0,
        "shield_switch_m": 800.0,
        "shield_switch_s": 90.0,
        "shield_compile": False,
        "conflict_map": True,
        "assign_every_s": 20.0,
        "assign_switch_km": 2.0,
    }
    m = migrate_actors({"format": ACTORS_V2, "env": env | old, "reward": {}}, "v2")
    assert m["format"] == ACTORS_FORMAT and m["env"] == env
    assert OnboardConfig(**m["onboard"]) == OnboardConfig(
        layers=False,
        fence_m=400.0,
        fence_s=50.0,
        switch_m=800.0,
        switch_s=90.0,
        compile=False,
        conflict_map=True,
        assign_every_s=20.0,
        assign_switch_km=2.0,
    )


@pytest.mark.parametrize(
    "part,name,value",
    [
        ("env", "shield_escape_m", 600.0),
        ("env", "substeps", 4),
        ("env", "conflict_features", True),
        ("reward", "w_conflict", 2.0),
        ("actor", "authority", 0.5),
    ],
)
def test_v1_actors_trained_with_a_removed_option_are_refused(tiny_ckpt, part, name, value):
    _, v2 = load_actors(tiny_ckpt)
    v1 = as_v1(v2)
    v1[part] = dict(v1[part]) | {name: value}
    with pytest.raises(CheckpointError, match=rf"{part}\.{name}={value!r}"):
        migrate_actors(v1, "v1")


def test_v1_with_a_layout_that_does_not_fit_its_actor_is_refused(tiny_ckpt):
    _, v2 = load_actors(tiny_ckpt)
    v1 = as_v1(v2)
    v1["layout"] = v1["layout"][:-3] + v1["layout"][-2:]  # one neighbour block lost
    with pytest.raises(CheckpointError, match="obs_dim"):
        migrate_actors(v1, "v1")


@pytest.mark.slow
def test_cli_refuses_a_v1_checkpoint_of_a_removed_option(tiny_ckpt, tmp_path):
    _, v2 = load_actors(tiny_ckpt)
    v1 = as_v1(v2)
    v1["env"] = v1["env"] | {"shield_escape_m": 600.0}  # the reactive layer it flew with is gone
    path = tmp_path / "old_actors.pt"
    atomic_save(v1, path)
    r = run(
        "evaluate.py",
        f"checkpoint={path}",
        "rounds=2",
        "figures=false",
        "trajectories=false",
        f"hydra.run.dir={tmp_path / 'e'}",
    )
    assert r.returncode == 2 and "error:" in r.stderr and "env.shield_escape_m=600.0" in r.stderr, r.stderr[-2000:]


def test_reference_actors_are_v1_and_fly_after_migration():
    """models/reference/actors.pt was written in format v1 (the intent at the layout's end): it migrates to the
    current layout of the paper's scenario, and flying one round of it lands every aircraft near its target,
    where flying straight on misses by kilometres."""
    raw = safe_load(REFERENCE)
    assert raw["format"] == ACTORS_V1
    assert [e[0] for e in raw["layout"][-2:]] == ["neighbor_target_xy", "neighbor_precedes"]
    actor, payload = load_actors(REFERENCE)
    assert payload["format"] == ACTORS_FORMAT
    assert payload["layout"] == observation_layout(ScenarioConfig()).to_list()
    assert payload["env"]["wind_estimate"] == "sensed"  # the cue it was trained on, though the default is the mean
    env = _flight(payload, rounds=1, seed=2024)
    check_compatible(payload, env.base_env, str(REFERENCE))
    metrics, _ = fly(env, actor, seed=2024)

    def fly_straight(td):
        td.set(ACTION, torch.zeros(*td.get(OBS).shape[:-1], 1))
        return td

    plain = GliderClusterEnv(env.base_env.cfg, env.base_env.wind_cfg, RewardConfig(), seed=2024)
    plain.set_seed(2024)
    ro = plain.rollout(plain.max_steps, fly_straight, break_when_any_done=False)
    straight_miss = rollout_metrics(ro)["mean_miss_km"]
    assert straight_miss > 3.0
    assert metrics["max_miss_km"] < 5.0 and metrics["mean_miss_km"] < 1.0


def test_actors_of_one_wind_cue_are_refused_on_the_other_by_name():
    """The reference actors were trained on the wind sensed now: an env on the mean since launch refuses them and
    names the option that flies them."""
    _, payload = load_actors(REFERENCE)
    env = GliderClusterEnv(dict(payload["env"], wind_estimate="mean", clusters=1), {"max": 30}, RewardConfig())
    with pytest.raises(CheckpointError, match=r"env.wind_estimate=sensed; this env's is mean"):
        check_compatible(payload, env, str(REFERENCE))
    check_compatible(
        payload, GliderClusterEnv(dict(payload["env"], clusters=1), {"max": 30}, RewardConfig()), str(REFERENCE)
    )  # its own cue flies


# ---------------------------------------------------------------------- the planner switch's figures
def _switch_env(fence_m: float, switch_m: float, datalink: bool):
    env = GliderClusterEnv({"agents": 6, "clusters": 4, "record": True}, {"mode": "none"}, seed=0, datalink=datalink)
    return flight_stack(env, OnboardConfig(layers=True, fence_m=fence_m, switch_m=switch_m, compile=False))


def test_fly_reports_the_aircraft_the_planner_switch_flew():
    """With the planner switch on, fly() counts the aircraft the switch flew at one decision or more, and
    splits the mean miss between them and the others; the split recombines to the mean."""
    env = _switch_env(fence_m=0.0, switch_m=2000.0, datalink=True)
    assert [type(t).__name__ for t in env.transform] == ["Decode", "Separation", "PlannerSwitch"]
    # the law without avoidance as the "actor": the switch has conflicts to resolve on a 2 km radius
    actor = ClassicalPolicy(env.base_env.layout, PlannerGains(avoid_m=0.0), ReflexGains(escape_m=0.0, sep_m=0.0))
    metrics, traj = fly(env, actor, seed=5)
    n = metrics["switched_aircraft"]
    assert n == int(traj["switched"].sum()) and 0 < n < 24
    assert metrics["switch_share"] == pytest.approx(n / 24)
    # the switch flies only aircraft it counts as switched: its share of decisions is at most theirs
    assert 0 < metrics["switch_decision_share"] <= metrics["switch_share"] + 1e-6
    miss = traj["miss_km"]
    sw = traj["switched"]
    assert metrics["switched_mean_miss_km"] == pytest.approx(float(miss[sw].mean()))
    assert metrics["unswitched_mean_miss_km"] == pytest.approx(float(miss[~sw].mean()))
    total = 24 * metrics["mean_miss_km"]
    recombined = n * metrics["switched_mean_miss_km"] + (24 - n) * metrics["unswitched_mean_miss_km"]
    assert abs(total - recombined) < 1e-4
    assert "geofence_override_share" not in metrics  # the geofence is off (fence_m = 0)
    # the separation layer's share beside the switch's: a share of decisions, at most its share of aircraft
    assert 0 <= metrics["separation_decision_share"] <= metrics["separation_share"] <= 1
    # without the switch: no switch figures, the geofence's share where the geofence flies
    no_switch = _switch_env(fence_m=500.0, switch_m=0.0, datalink=False)
    assert [type(t).__name__ for t in no_switch.transform] == ["Decode", "Geofence"]
    m0, traj0 = fly(no_switch, actor, seed=5)
    assert all(k not in m0 for k in SWITCH_KEYS) and "switched" not in traj0 and "separation_share" not in m0
    assert "geofence_override_share" in m0
    # the two stacks flew the same scenarios
    assert torch.equal(traj0["position"][0], traj["position"][0])


def test_the_switch_needs_the_datalink():
    env = GliderClusterEnv({"agents": 3, "clusters": 1, "neighbors": 2, "dt": 10.0})
    with pytest.raises(ValueError, match="datalink"):
        flight_stack(env, NO_COMPILE)


def test_evaluate_flies_the_default_recipes_shipped_actors_when_no_checkpoint_is_given(tmp_path):
    """evaluate.py with no checkpoint flies models/default: its report (one round, actors alone) is the one of
    checkpoint=models/default, figure for figure, and that checkpoint is the default recipe's (a correction of the
    planner, whose action the actors read in the conflict map)."""
    from glider_torchrl.rl.models import PlannerResidual

    args = [
        "rounds=1",
        "agents=6",
        "figures=false",
        "trajectories=false",
        "latency_repeats=0",
        "onboard.switch_m=0",
        "onboard.compile=false",
        "threads=1",
    ]
    out = {}
    for name, extra in (("none", []), ("explicit", ["checkpoint=models/default"])):
        report = tmp_path / f"{name}.json"
        r = subprocess.run(
            [sys.executable, "evaluate.py", *args, *extra, f"report={report}", f"hydra.run.dir={tmp_path / name}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        out[name] = json.loads(report.read_text())
    drop = lambda r: {k: v for k, v in r.items() if k not in ("checkpoint", "scenario")}  # noqa: E731
    assert drop(out["none"]) == drop(out["explicit"])
    assert Path(out["none"]["checkpoint"]).resolve() == (ROOT / "models" / "default" / "actors.pt").resolve()
    actor, payload = load_actors(ROOT / "models" / "default")
    assert isinstance(actor.module, PlannerResidual) and payload["onboard"]["planner_choice"]
