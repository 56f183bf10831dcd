"""Export for onboard use: the exported graphs give the PyTorch actor's actions on observations recorded in flight,
for one aircraft and for a cluster, and carry the observation layout in their metadata. ONNX needs the export
extra (onnx, onnxscript, onnxruntime) and is skipped without it; the AOTInductor package needs a C++ compiler."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from glider_torchrl.deploy.export import OnboardActor, export_actor, load_exported, read_metadata, recorded_inputs
from glider_torchrl.rl.checkpoint import atomic_save, load_actors
from glider_torchrl.rl.models import make_actor

ROOT = Path(__file__).resolve().parents[1]
DAGGER = ROOT / "models" / "dagger"  # shared, 3 x 256, reads the conflict map, standardised inputs
TOL = 1e-5


def _onnx():
    for m in ("onnx", "onnxscript", "onnxruntime"):
        pytest.importorskip(m, reason='the export extra is not installed: pip install -e ".[export]"')


@pytest.fixture(scope="module")
def recorded():
    """The taught actors' inputs over one round of 3 aircraft, flown by them (50 cluster decisions)."""
    return recorded_inputs(DAGGER, agents=3, clusters=1)


def _truth(checkpoint, xs):
    actor, _ = load_actors(checkpoint, agents=xs[0].shape[1])
    with torch.no_grad():
        return actor.module(*xs)  # [M, N, 1]


def _check(path, checkpoint, xs):
    """The exported file against the PyTorch actor: per cluster decision (N rows) and per aircraft (1 row)."""
    run, truth = load_exported(path), _truth(checkpoint, xs)
    got = torch.stack([run(*[x[m] for x in xs]) for m in range(xs[0].shape[0])])
    assert got.shape == truth.shape
    assert float((got - truth).abs().max()) <= TOL
    one = torch.stack(
        [run(*[x[m, i : i + 1] for x in xs]) for m in range(0, xs[0].shape[0], 7) for i in range(xs[0].shape[1])]
    )
    assert float((one.flatten() - truth[::7].flatten()).abs().max()) <= TOL
    assert float(truth.abs().max()) > 0.05  # the recorded states make the actor act


def _check_metadata(path, checkpoint):
    meta = read_metadata(path)
    _, payload = load_actors(checkpoint)
    assert meta["format"] == "glider-torchrl/onboard-actor/v1"
    assert json.loads(meta["observation_layout"]) == [list(e) for e in payload["layout"]]
    assert meta["layout_signature"] == payload["layout_signature"]
    inputs = json.loads(meta["inputs"])
    assert [i["name"] for i in inputs] == ["observation", "conflict_map"][: len(inputs)]
    assert inputs[0]["shape"][1] == payload["actor"]["obs_dim"]
    assert json.loads(meta["scenario"])["u_max"] == payload["env"]["u_max"]
    return meta, inputs


def _near_the_data(actor, spec: dict, m: int = 8, seed: int = 0) -> list:
    """Inputs [M, N, ...] where the actor's standardised features are of order one (the recorded inputs below need
    a flight): the observation, then the conflict map where the actor reads one."""
    base = getattr(actor.module, "base", actor.module)
    d, plans = spec["obs_dim"], spec.get("map_plans", 0)
    x = torch.randn(m, spec["n_agents"], d + plans, generator=torch.Generator().manual_seed(seed))
    if base.norm:
        x = base.loc + base.scale * x
    return [x[..., :d], x[..., d:]] if plans else [x]


def test_onboard_module_is_the_actor_shared_residual_or_one_per_aircraft():
    """The default run's version of the recorded-flight tests below: the plain module gives the actor's actions,
    for the taught actors (shared, the map, standardised inputs), with a residual on them, and for one network
    per aircraft (callsign order)."""
    from glider_torchrl.rl.models import residual_on

    clone, payload = load_actors(DAGGER, agents=3)
    torch.manual_seed(0)
    residual, _ = residual_on(clone, {**payload["actor"], "residual": {"hidden": 32, "depth": 2, "authority": 0.15}})
    with torch.no_grad():
        for p in residual.module.residual.parameters():
            p.normal_(0, 0.3)
    _, ref = load_actors(ROOT / "models" / "reference")
    per_aircraft = dict(ref["actor"], share_params=False, n_agents=4)
    unshared = make_actor(per_aircraft)
    for actor, spec in ((clone, payload["actor"]), (residual, payload["actor"]), (unshared, per_aircraft)):
        xs = _near_the_data(actor, spec)
        with torch.no_grad():
            truth = actor.module(*xs)
            got = OnboardActor(actor.module).eval()(*xs)
        assert got.shape == truth.shape == (8, spec["n_agents"], 1) and float(truth.abs().max()) > 0.05
        assert torch.allclose(got, truth, atol=1e-6)
    with torch.no_grad():
        xs = _near_the_data(clone, payload["actor"])
        assert float((residual.module(*xs) - clone.module(*xs)).abs().max()) > 0.01  # the residual acts
        (x,) = _near_the_data(unshared, per_aircraft)
        swapped = unshared.module(x[:, [1, 0, 2, 3]])  # aircraft 0's row flown by network 1
        assert float((unshared.module(x)[:, 0] - swapped[:, 1]).abs().max()) > 1e-3  # the order matters


@pytest.mark.slow
def test_onboard_module_is_the_trained_actor(recorded):
    actor, _ = load_actors(DAGGER, agents=3)
    plain = OnboardActor(actor.module).eval()
    with torch.no_grad():
        truth = actor.module(*recorded)
        assert torch.allclose(plain(*[x.flatten(0, 1) for x in recorded]), truth.flatten(0, 1), atol=1e-6)


@pytest.mark.slow
def test_onboard_module_of_a_residual_actor_is_the_actor(recorded):
    """The clone plus a bounded residual (the MADDPG stage's actor), residual weights drawn at random."""
    from glider_torchrl.rl.models import residual_on

    clone, payload = load_actors(DAGGER, agents=3)
    actor, _ = residual_on(clone, {**payload["actor"], "residual": {"hidden": 32, "depth": 2, "authority": 0.15}})
    torch.manual_seed(0)
    with torch.no_grad():
        for p in actor.module.residual.parameters():
            p.normal_(0, 0.3)
        plain = OnboardActor(actor.module).eval()
        truth = actor.module(*recorded)
        assert float((truth - clone.module(*recorded)).abs().max()) > 0.01  # the residual acts
        assert torch.allclose(plain(*[x.flatten(0, 1) for x in recorded]), truth.flatten(0, 1), atol=1e-6)


@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="no C++ compiler")
@pytest.mark.slow
def test_pt2_package_gives_the_actors_actions(recorded, tmp_path):
    path = export_actor(DAGGER, "pt2", tmp_path / "actor.pt2")
    _check(path, DAGGER, recorded)
    _, inputs = _check_metadata(path, DAGGER)
    assert inputs[1]["shape"] == ["n", 70]


@pytest.mark.slow
def test_onnx_graph_gives_the_actors_actions(recorded, tmp_path):
    _onnx()
    path = export_actor(DAGGER, "onnx", tmp_path / "actor.onnx")
    _check(path, DAGGER, recorded)
    meta, inputs = _check_metadata(path, DAGGER)
    assert inputs[1]["shape"] == ["n", 70] and json.loads(meta["shared"]) is True


@pytest.mark.slow
def test_onnx_of_one_network_per_aircraft_takes_the_cluster_in_callsign_order(tmp_path):
    _onnx()
    _, payload = load_actors(ROOT / "models" / "reference")
    spec = dict(payload["actor"], share_params=False, n_agents=4)
    torch.manual_seed(0)
    atomic_save(
        dict(payload, actor=spec, state_dict=make_actor(spec).state_dict(), env=dict(payload["env"], agents=4)),
        tmp_path / "actors.pt",
    )
    xs = recorded_inputs(tmp_path, clusters=1)
    path = export_actor(tmp_path, "onnx")
    assert path == tmp_path / "actor.onnx"
    run, truth = load_exported(path), _truth(tmp_path, xs)
    got = torch.stack([run(x) for x in xs[0]])
    assert float((got - truth).abs().max()) <= TOL
    assert float((truth[:, 0] - truth[:, 1]).abs().max()) > 1e-3  # the networks differ: the order matters
    assert "4 aircraft of the cluster" in read_metadata(path)["rows"]


@pytest.mark.slow
def test_export_cli(tmp_path):
    r = subprocess.run([sys.executable, "export.py", "format=tflite"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "format='tflite'" in r.stderr and "onnx or pt2" in r.stderr, r.stderr[-2000:]
    r = subprocess.run(
        [sys.executable, "export.py", f"checkpoint={tmp_path / 'none'}"], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 2 and "not found" in r.stderr, r.stderr[-2000:]
    out = tmp_path / "a.onnx"
    try:
        import onnx  # noqa: E401, F401  (what the ONNX export needs)
        import onnxscript  # noqa: F401
    except ImportError:  # without the extra, ONNX is refused with the install command
        r = subprocess.run(
            [sys.executable, "export.py", f"checkpoint={DAGGER}", f"out={out}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and 'pip install -e ".[export]"' in r.stderr and not out.exists(), r.stderr[-2000:]
        pytest.skip('the export extra is not installed: pip install -e ".[export]"')
    r = subprocess.run(
        [sys.executable, "export.py", f"checkpoint={DAGGER}", f"out={out}"], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 0 and out.is_file(), r.stderr[-2000:]
    assert "any number of aircraft" in r.stdout
