"""The whole onboard step (deploy.step) flies the flight stack's decisions: eager, traced (the planner's time loop
as a torch while_loop) and exported by torch.export, each flown inside the env in place of the stack, on the
same scenarios. The AOTInductor package (a C++ build of minutes) is checked in the slow tests."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from glider_torchrl.deploy.step import eager_onboard, example_step_inputs, export_program, onboard_step, redecide
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.keys import ACTION, OBS
from glider_torchrl.onboard.stack import flight_stack
from glider_torchrl.rl.checkpoint import load_actors

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "default"  # reads the conflict map; residual actor


def _decisions(run, rounds: int, seed: int):
    """The shipped actors' eager flight, every decision made again by `run`; aircraft 0 latched from mid-flight,
    so the planner's recovery is compared."""
    return redecide(SHIPPED, run, rounds, seed, latched_from=25)


def _same_decisions(ref, got, share: float = 0.01, exact_planner: bool = True):
    """The same switch and geofence decisions, and the same actions to 1e-5 but on at most `share` of the decisions,
    where float rounding moves the conflict map across a step of its pass-sense rule (docs/results.md, "The
    onboard step, exported": 0.6% for the eager step batched by row, 5.1% for the AOTInductor package)."""
    assert torch.equal(ref[1], got[1]) and torch.equal(ref[2], got[2])  # the switch's and the geofence's
    assert float(ref[1].sum()) > 0  # these rounds switch some decisions: the switch is compared
    diff = (ref[0] - got[0]).abs()
    assert float((diff > 1e-5).float().mean()) <= share
    assert float(diff.flatten().quantile(0.95)) <= 1e-5
    if exact_planner:
        assert float(diff[ref[1] > 0].max()) <= 1e-5  # where the planner flies, its action


def test_the_eager_onboard_step_flies_the_flight_stack():
    step, _, _ = onboard_step(SHIPPED)
    _same_decisions(*_decisions(step, rounds=2, seed=2024))


@pytest.mark.slow  # a minute and more: the eager step's test above keeps the step's decisions in the default suite
def test_the_exported_program_flies_the_flight_stack():
    """torch.export of the traced step (one while_loop per prediction), run as its graph module."""
    step, _, base = onboard_step(SHIPPED)
    program = export_program(step, example_step_inputs(base))
    ops = {str(n.target) for n in program.graph.nodes if n.op == "call_function"}
    assert any("while_loop" in o for o in ops)  # the time loop is a graph operator, not unrolled
    run = program.module()
    _same_decisions(*_decisions(lambda *xs: run(*xs), rounds=2, seed=2024))


def test_rows_are_independent_aircraft():
    """Each row decides on its own inputs: one aircraft alone gets the decision it gets in a batch."""
    step, _, base = onboard_step(SHIPPED)
    obs, link, latch = example_step_inputs(base)
    latch[2] = True
    with torch.no_grad():
        batch = step(obs, link, latch)
        for i in (0, 2, 5):
            one = step(obs[i : i + 1], link[i : i + 1], latch[i : i + 1])
            # to float rounding of the batched predictor: the map's float32 sums over its 50-step prediction round
            # otherwise with the batch's vector width (on an AMD EPYC, row 5's regret of 3.86 moves by 1.7e-4 and its
            # action by 7.7e-5; on the machine of the earlier runs, within 1e-5)
            assert float((one[0] - batch[0][i]).abs().max()) <= 1e-3
            assert all(bool(o[0] == b[i]) for o, b in zip(one[1:], batch[1:]))
    assert bool(batch[1][2]) and bool(batch[3][2])  # a latched aircraft stays with the planner


@pytest.mark.slow
def test_the_aotinductor_package_flies_the_flight_stack(tmp_path):
    from glider_torchrl.deploy.step import export_onboard, load_step

    path = export_onboard(SHIPPED, tmp_path / "onboard.pt2")
    run, meta = load_step(path)
    assert meta["format"] == "glider-torchrl/onboard-step/v1"
    _same_decisions(*_decisions(run, rounds=2, seed=2024), share=0.1, exact_planner=False)


def test_the_harness_flies_a_step_in_place_of_the_stack_with_the_stacks_report():
    """ExportedStep (what `python evaluate.py onboard_step=<artefact>` flies) with the eager step: the flight's report
    is the stack's (same scenarios), and its switch latch is the stack's bookkeeping."""
    from tensordict.nn import TensorDictModule
    from torchrl.envs import TransformedEnv

    from glider_torchrl.deploy.step import ExportedStep
    from glider_torchrl.eval.evaluate import fly

    step, payload, base = onboard_step(SHIPPED)
    actor, _ = load_actors(SHIPPED)
    scn = replace(base.cfg, clusters=3, record=True)
    ref, _ = fly(flight_stack(GliderClusterEnv(scn, seed=11, datalink=True), eager_onboard(payload)), actor, 11)
    fill = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1] + (1,)), in_keys=[OBS], out_keys=[ACTION])
    got, traj = fly(TransformedEnv(GliderClusterEnv(scn, seed=11, datalink=True), ExportedStep(step)), fill, 11)
    for k in ("hit_rate", "collisions", "out_of_area", "switched_aircraft"):
        assert got[k] == ref[k], k
    assert abs(got["mean_miss_km"] - ref["mean_miss_km"]) <= 0.01  # km: float rounding, grown along the flight
    assert float(abs(traj["action"]).max()) > 0.5  # the step, not the zero-filling policy, flew the aircraft


def test_export_options_are_checked():
    from glider_torchrl.checks import ConfigError
    from glider_torchrl.config import ExportConfig

    assert ExportConfig(what="onboard").validate().format == "pt2"
    assert ExportConfig().validate().format == "onnx"
    with pytest.raises(ConfigError, match="format"):
        ExportConfig(what="onboard", format="onnx").validate()
    with pytest.raises(ConfigError, match="rows"):
        ExportConfig(rows=1).validate()
