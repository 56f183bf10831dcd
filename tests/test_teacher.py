"""The teacher (rl.teacher): DAgger labels, cloning, the Q-filter, and the actors reading the conflict map."""

from __future__ import annotations

from dataclasses import asdict, replace

import pytest
import torch
from tensordict import TensorDict

from glider_torchrl.config import compose, to_object
from glider_torchrl.env.cluster import GliderClusterEnv
from glider_torchrl.env.decoded import Decode
from glider_torchrl.eval.evaluate import check_compatible, evaluate, fly, load_actors
from glider_torchrl.guidance.conflict_map import ConflictMap
from glider_torchrl.guidance.gains import PlannerGains
from glider_torchrl.guidance.policy import BASELINES
from glider_torchrl.keys import ACTION, MAP, OBS, TEACHER
from glider_torchrl.onboard.stack import flight_stack
from glider_torchrl.onboard.switch import PlannerSwitch
from glider_torchrl.rl.checkpoint import CheckpointError, flown_onboard
from glider_torchrl.rl.trainer import Trainer

TINY = ["experiment=[two_stage,tiny]", "logger=none", "progress=false", "device=cpu"]


def tiny_config(*extra):
    """TINY with `extra`; an experiment= in extra replaces TINY's preset."""
    mine = any(e.startswith("experiment=") for e in extra)
    return to_object(compose("train", [o for o in TINY if not (mine and o.startswith("experiment="))] + list(extra)))


@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    return Trainer(tiny_config("eval.interval=0"), tmp_path_factory.mktemp("teacher"))


def test_teacher_none_is_maddpg_from_scratch_on_the_observation(tmp_path):
    tr = Trainer(tiny_config("experiment=[scratch,tiny]"), tmp_path)
    assert tr.teacher is None and tr.teacher_rounds == 0
    assert tr.actor.in_keys == [OBS] and tr.actor_spec["map_plans"] == 0 and not tr.actor_spec["input_norm"]
    assert MAP not in tr.env.observation_spec.keys(True) and tr.env.base_env.datalink is None


def test_the_actors_read_the_conflict_map_by_key(trainer):
    assert trainer.actor.in_keys == [OBS, MAP]
    assert [type(t) for t in trainer.env.transform][:2] == [Decode, ConflictMap]  # the map reads the decoded view
    assert trainer.actor_spec["map_plans"] == trainer.env.observation_spec[MAP].shape[-1] == 70  # depth, regret
    assert MAP in trainer.buffer_keys and ("next",) + MAP in trainer.buffer_keys


def test_round_zero_demonstrates_and_later_rounds_label_the_actors_states(trainer):
    """DART: round 0 flies the teacher, later rounds the actors, each pilot's action plus white noise of std
    teacher.noise; every visited state is labelled with the teacher's action recomputed from that state alone
    (checked on a slice by hand), never with the noisy action flown."""
    t, noise = trainer.teacher, trainer.cfg.teacher.noise
    assert noise == 0.2
    t.demos.empty()
    for k in (0, 1):
        rollout = t.fly(k, trainer.actor)
        j = rollout.shape[1] // 2
        by_hand = t.policy(rollout[:, j].select(OBS, ("agents", "datalink")).clone()).get(ACTION)
        assert torch.equal(rollout.get(TEACHER)[:, j], by_hand)
        with torch.no_grad():
            pilot = by_hand if k == 0 else trainer.actor(rollout[:, j].select(OBS, MAP).clone()).get(ACTION)
        kick = (rollout.get(ACTION)[:, j] - pilot).reshape(-1)  # what the noise added to the pilot's action
        assert abs(float(kick.mean())) < 0.1 and 0.6 * noise < float(kick.std()) < 1.4 * noise, (k, kick.std())
        if k:
            assert not torch.allclose(by_hand, pilot, atol=1e-3)  # the actors flew, not the teacher
    assert len(t.demos) == 2 * rollout.numel()


def test_without_noise_round_zero_stores_the_teachers_flown_actions(tmp_path):
    tr = Trainer(tiny_config("teacher.noise=0", "eval.interval=0"), tmp_path)
    demo = tr.teacher.fly(0, tr.actor)
    assert torch.equal(demo.get(TEACHER), demo.get(ACTION))


def test_a_few_cloning_passes_bring_the_actors_toward_the_teacher(trainer):
    """The default run's version of the slow test below: 3 passes over the aggregate lower the actors' error."""
    t = trainer.teacher
    if not len(t.demos):  # run alone: the teacher's round first
        t.fly(0, trainer.actor)
    data = t.demos[:]
    with torch.no_grad():
        before = float((trainer.actor(data.select(OBS, MAP).clone()).get(ACTION) - data.get(TEACHER)).pow(2).mean())
    params = [p.detach().clone() for p in trainer.actor_params]
    epochs, t.cfg = t.cfg.epochs, replace(t.cfg, epochs=3)
    try:
        last_pass = t.fit(0, trainer.actor, trainer.actor_params)
    finally:
        t.cfg = replace(t.cfg, epochs=epochs)
    with torch.no_grad():
        after = float((trainer.actor(data.select(OBS, MAP).clone()).get(ACTION) - data.get(TEACHER)).pow(2).mean())
    assert after < before and last_pass < before
    assert any(not torch.equal(p, q) for p, q in zip(params, trainer.actor_params))


@pytest.mark.slow
def test_cloning_brings_the_actors_to_the_teacher(trainer):
    t = trainer.teacher
    if not len(t.demos):  # run without the tests above (-m slow): the teacher's round first
        t.fly(0, trainer.actor)
    data = t.demos[:]

    def mse():
        with torch.no_grad():
            return float((trainer.actor(data.select(OBS, MAP).clone()).get(ACTION) - data.get(TEACHER)).pow(2).mean())

    before = mse()
    t.cfg = replace(t.cfg, epochs=40)
    last_pass = t.fit(0, trainer.actor, trainer.actor_params)
    assert mse() < 0.5 * before and last_pass < before


def test_actors_stay_decentralised_with_the_map(trainer):
    """Aircraft 0's action depends on its own observation and map row only."""
    n = trainer.env.base_env.n_agents
    td = TensorDict({OBS: torch.randn(4, n, trainer.env.base_env.obs_dim), MAP: torch.rand(4, n, 70)}, [4])
    a0 = trainer.actor(td.clone()).get(ACTION)
    other = td.clone()
    other[MAP][:, 1] += 1.0
    other[OBS][:, 2] += 1.0
    a1 = trainer.actor(other.clone()).get(ACTION)
    assert torch.equal(a0[:, 0], a1[:, 0]) and not torch.allclose(a0[:, 1:], a1[:, 1:])


def _evaluation_flies_the_map(cfg, run_dir, tmp_path) -> None:
    """evaluate() of the actors in run_dir with onboard.conflict_map=false gives the report of the same actors flown by
    hand with the map on the same 3 scenarios; without the map these actors cannot fly at all."""
    actor, payload = load_actors(run_dir)
    onboard = cfg.onboard
    rep = evaluate(
        cfg.env,
        cfg.wind,
        cfg.reward,
        policy="learned",
        checkpoint=run_dir,
        rounds=3,
        seed=5,
        out_dir=tmp_path / "eval",
        figures=False,
        trajectories=False,
        onboard_cfg=replace(onboard, conflict_map=False),
    )
    scn = replace(cfg.env.scenario(), clusters=3, record=True)
    with_map = replace(onboard, conflict_map=True)
    flown, _ = fly(
        flight_stack(GliderClusterEnv(scn, cfg.wind, cfg.reward, seed=5, datalink=with_map.datalink), with_map),
        actor,
        5,
    )
    assert rep["rounds"] == 3
    for k in ("mean_miss_km", "max_miss_km", "hit_rate", "collisions", "out_of_area", "switch_share"):
        assert rep[k] == pytest.approx(flown[k], rel=1e-6), k
    without = replace(onboard, conflict_map=False)
    bare = flight_stack(GliderClusterEnv(scn, cfg.wind, cfg.reward, seed=5, datalink=without.datalink), without)
    with pytest.raises(CheckpointError, match="conflict map 70 wide"):
        check_compatible(payload, bare, str(run_dir))


def test_actors_reading_the_map_fly_it_in_evaluation(trainer, tmp_path):
    """The default run's version of the slow test below (no training): the module's trainer's actors, the teacher
    stage's, saved as its actors.pt."""
    trainer.save()  # actors.pt of the clone: the map's width and the input scaling in its spec
    _, payload = load_actors(trainer.run_dir)
    assert payload["actor"]["map_plans"] == 70 and payload["actor"]["input_norm"]
    _evaluation_flies_the_map(trainer.cfg, trainer.run_dir, tmp_path)


@pytest.mark.slow
def test_a_teacher_run_flies_its_map_in_evaluation(tmp_path):
    """Trained with the teacher, the actors are saved with the width of the map and their input scaling, and
    evaluate.py flies them with the map whatever onboard.conflict_map says."""
    cfg = tiny_config("eval.interval=0", "episodes=4")
    tr = Trainer(cfg, tmp_path / "run")
    tr.train()
    actor, payload = load_actors(tmp_path / "run")
    assert payload["actor"]["map_plans"] == 70 and payload["actor"]["input_norm"]
    assert payload["actor"]["residual"]["authority"] == cfg.algo.residual_authority  # the MADDPG stage's residual
    clone = actor.module.base
    assert not torch.equal(clone.scale, torch.ones_like(clone.scale))  # set from the teacher's states
    _evaluation_flies_the_map(cfg, tmp_path / "run", tmp_path)


@pytest.mark.parametrize("teacher", ["planner", "dense"])
def test_conflict_map_gains_are_the_teachers(teacher):
    cfg = tiny_config(f"teacher.baseline={teacher}")
    from glider_torchrl.onboard.stack import training_stack

    assert cfg.onboard.map_baseline == teacher
    env = training_stack(GliderClusterEnv(cfg.env.scenario(), seed=0, datalink=True), cfg.onboard)
    cmap = env.transform[1]  # after the decoded view
    assert isinstance(cmap, ConflictMap) and cmap.planner.g == BASELINES[teacher]


def test_flight_reads_the_map_the_actors_were_trained_on():
    """The map's planner is the checkpoint's, whatever the flight's onboard config says; a checkpoint saved before
    the option flies the planner's map."""
    cfg = tiny_config("teacher.baseline=dense")
    payload = {"onboard": asdict(cfg.onboard), "actor": {"map_plans": 70}}
    onboard = flown_onboard(payload, replace(cfg.onboard, map_baseline="planner", conflict_map=False))
    assert onboard.map_baseline == "dense" and onboard.conflict_map
    env = flight_stack(GliderClusterEnv(cfg.env.scenario(), seed=0, datalink=True), onboard)
    maps = [t for t in env.transform if isinstance(t, ConflictMap)]
    assert len(maps) == 1 and maps[0].planner.g == BASELINES["dense"] != BASELINES["planner"]
    # the switch plans in the same terms, at its own radius and horizon; in the planner's, as it always has
    switch = [t for t in env.transform if isinstance(t, PlannerSwitch)]
    assert len(switch) == 1 and switch[0].planner.g == replace(
        BASELINES["dense"], avoid_m=onboard.switch_m, avoid_horizon_s=onboard.switch_s
    )
    planner_flight = flight_stack(
        GliderClusterEnv(cfg.env.scenario(), seed=0, datalink=True), replace(onboard, map_baseline="planner")
    )
    switch = [t for t in planner_flight.transform if isinstance(t, PlannerSwitch)]
    assert switch[0].planner.g == PlannerGains(
        avoid_m=onboard.switch_m, avoid_horizon_s=onboard.switch_s, intent=True, sense=True
    )
    old = {k: v for k, v in payload["onboard"].items() if k != "map_baseline"}
    assert flown_onboard({"onboard": old, "actor": {"map_plans": 70}}).map_baseline == "planner"
    # saved with the map's gains: a map whose baseline has changed since is refused, naming the field
    assert flown_onboard({**payload, "map_gains": asdict(BASELINES["dense"])}).map_baseline == "dense"
    then = asdict(replace(BASELINES["dense"], avoid_fade_mps=20.0))
    with pytest.raises(CheckpointError, match="avoid_fade_mps"):
        flown_onboard({**payload, "map_gains": then})


def test_a_trained_run_saves_the_gains_of_its_map(trainer):
    assert trainer.actors_payload()["map_gains"] == asdict(BASELINES[trainer.cfg.onboard.map_baseline])


@pytest.mark.parametrize(
    "extra",
    [
        # the default run's version: DAgger alone, evaluated without the planner switch (the costly part)
        ["eval.interval=0", "episodes=0", "onboard.switch_m=0"],
        pytest.param(["eval.interval=0", "episodes=8"], marks=pytest.mark.slow),
        pytest.param(["eval.interval=0", "episodes=0", "teacher.agents=[2,4]"], marks=pytest.mark.slow),
    ],
    ids=["dagger", "maddpg", "mixed"],
)
def test_resume_mid_dagger_continues_where_it_stopped(tmp_path, monkeypatch, extra):
    """A run stopped after the teacher's round and resumed gives the actors of the run never stopped: the
    aggregate, the DAgger scenarios and the MADDPG phase after them continue (2 rounds, then 2 iterations; or,
    with mixed cluster sizes, the second round at the other size)."""
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    b_dir.mkdir()
    save = Trainer.save

    def save_and_keep(self):  # keep the checkpoint written after round 1 (the teacher's round)
        save(self)
        if self.counters["round"] == 1:
            (b_dir / "train_state.pt").write_bytes((self.run_dir / "train_state.pt").read_bytes())

    monkeypatch.setattr(Trainer, "save", save_and_keep)
    uninterrupted = Trainer(tiny_config(*extra), a_dir)
    uninterrupted.train()
    monkeypatch.setattr(Trainer, "save", save)
    resumed = Trainer(tiny_config(*extra, f"resume={b_dir}"), b_dir)
    assert resumed.counters["round"] == 1 and len(resumed.teacher.demos) == len(uninterrupted.teacher.demos) // 2
    resumed.train()
    assert resumed.counters == uninterrupted.counters | {"wall_time": resumed.counters["wall_time"]}
    for k, v in uninterrupted.actor.state_dict().items():
        assert torch.allclose(v, resumed.actor.state_dict()[k], atol=1e-6), k


def test_mixed_sizes_fly_each_size_in_a_seeded_order(tmp_path):
    """The default run's version of the slow test below (two rounds, no fit): teacher.agents=[2,4] in a 3-aircraft
    run flies each size once per two rounds in a seeded order, clusters scaled to keep the aircraft per round, and
    the aggregate holds one row per aircraft decision."""
    cfg = tiny_config("eval.interval=0", "teacher.rounds=3", "episodes=0", "teacher.agents=[2,4]")
    tr = Trainer(cfg, tmp_path)
    t = tr.teacher
    sizes = [t.size(k) for k in range(4)]
    assert sorted(sizes[:2]) == [2, 4] and sorted(sizes[2:]) == [2, 4]
    assert sizes == [Trainer(cfg, tmp_path / "again").teacher.size(k) for k in range(4)]  # the same order again
    rows = 0
    for k in range(2):  # the teacher's round, then the actors' at the other size: the aggregate keeps both
        data = t.fly(k, tr.actor)
        n = sizes[k]
        assert data.get(OBS).shape[-2] == n and data.shape[0] == max(1, round(cfg.teacher.clusters * 3 / n))
        rows += data.get(OBS).shape[:-1].numel()
        assert len(t.demos) == rows and t.demos[:].get(OBS).shape == (rows, tr.actor_spec["obs_dim"])


@pytest.mark.slow
def test_mixed_sizes_fly_each_size_and_fit_per_aircraft(tmp_path):
    """teacher.agents=[2,4] (a 3-aircraft run): each size is flown once per two rounds in a seeded order, with
    clusters scaled to keep the aircraft per round; the aggregate holds one row per aircraft decision, and the
    fit brings the one shared actor to the teacher's labels on them."""
    cfg = tiny_config("eval.interval=0", "teacher.rounds=3", "episodes=0", "teacher.agents=[2,4]", "teacher.epochs=20")
    tr = Trainer(cfg, tmp_path)
    t = tr.teacher
    sizes = [t.size(k) for k in range(4)]
    assert sorted(sizes[:2]) == [2, 4] and sorted(sizes[2:]) == [2, 4] and sizes == [t.size(k) for k in range(4)]
    rows = 0
    for k in range(4):  # every round: the aggregate keeps them all (none overwritten)
        data = t.fly(k, tr.actor)
        n = sizes[k]
        assert data.get(OBS).shape[-2] == n and data.shape[0] == max(1, round(cfg.teacher.clusters * 3 / n))
        rows += data.get(OBS).shape[:-1].numel()
        assert len(t.demos) == rows and t.demos[:].get(OBS).shape == (rows, tr.actor_spec["obs_dim"])
    demos = t.demos[:]
    from glider_torchrl.rl.models import AnySize

    pred = lambda: AnySize(tr.actor.module, 3)(demos.get(OBS), demos.get(MAP))  # noqa: E731
    with torch.no_grad():
        before = float((pred() - demos.get(TEACHER)).pow(2).mean())
    after = t.fit(1, tr.actor, tr.actor_params)
    with torch.no_grad():
        assert float((pred() - demos.get(TEACHER)).pow(2).mean()) < 0.5 * before and after < before


def test_mixed_sizes_need_shared_actors_and_no_fine_tuning():
    from glider_torchrl.checks import ConfigError

    with pytest.raises(ConfigError, match="episodes=8 is invalid.*teacher.agents"):
        tiny_config("teacher.agents=[2,4]", "episodes=8")
    with pytest.raises(ConfigError, match="algo.share_actor_params"):
        tiny_config("teacher.agents=[2,4]", "episodes=0", "algo.share_actor_params=false")
    with pytest.raises(ConfigError, match="teacher.agents"):
        tiny_config("teacher.agents=[1,4]", "episodes=0")


@pytest.mark.slow
def test_cli_trains_the_clone_and_evaluate_flies_it(tmp_path):
    """The default command's path end to end (tiny): DAgger only (episodes=0), then evaluate.py on the run."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(
        [
            sys.executable,
            "train.py",
            "experiment=[two_stage,tiny]",
            "episodes=0",
            "progress=false",
            "logger=none",
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run(
        [
            sys.executable,
            "evaluate.py",
            f"checkpoint={tmp_path / 'run'}",
            "agents=3",
            "env=tiny",
            "rounds=2",
            "figures=false",
            f"hydra.run.dir={tmp_path / 'eval'}",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    rep = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert rep["rounds"] == 2 and "switch_share" in rep and "geofence_override_share" in rep
