"""Regression: the shipped reference actors fly the figures they flew before the redesign.

The expected values were produced by the code before the redesign (its `python evaluate.py rounds=6
env.shield_compile=false`, evaluation seed 2024): the same rounds must give them again. (The classical
baseline is checked on the whole test in docs/results.md: it costs minutes, whatever the rounds.)"""
import pytest

from glider_torchrl.config import compose, to_object

REFERENCE = {  # rounds 0-5 of the paper's test, 72 aircraft
    "learned": dict(mean_miss_km=0.40730970496467006, max_miss_km=5.148252487182617, hits=71, collisions=0,
                    out_of_area=0, switched_aircraft=34, min_separation_km=0.9690530300140381),
}


@pytest.fixture(scope="module")
def report():
    """The pinned rounds flown as evaluate.py flies them: the actors through the flight stack saved with them
    (planner switch, then geofence; eager)."""
    from dataclasses import replace

    import evaluate as cli
    from glider_torchrl.config import EnvConfig
    from glider_torchrl.env import GliderClusterEnv
    from glider_torchrl.eval.evaluate import check_compatible, fly, load_actors
    from glider_torchrl.safety import flight_stack

    actor, payload = load_actors(cli.REFERENCE)
    env_cfg = EnvConfig(**payload["env"])
    env_cfg.shield_compile = False
    scn = replace(env_cfg.scenario(), clusters=6, record=True)
    ec = to_object(compose("evaluate", []))
    learned = flight_stack(GliderClusterEnv(scn, ec.wind, ec.reward, seed=2024, datalink=True), env_cfg.onboard())
    check_compatible(payload, learned.base_env, "reference")
    return {"learned": fly(learned, actor, 2024)[0]}


@pytest.mark.parametrize("policy", ["learned"])
def test_reference_figures_on_pinned_rounds(report, policy):
    got, want = report[policy], REFERENCE[policy]
    assert got["rounds"] == 6 and got["agents"] == 12
    assert got["mean_miss_km"] == pytest.approx(want["mean_miss_km"], rel=1e-6)
    assert got["max_miss_km"] == pytest.approx(want["max_miss_km"], rel=1e-6)
    assert got["min_separation_km"] == pytest.approx(want["min_separation_km"], rel=1e-6)
    assert round(got["hit_rate"] * 72) == want["hits"]
    assert got["collisions"] == want["collisions"] and got["out_of_area"] == want["out_of_area"]
    assert got["switched_aircraft"] == want["switched_aircraft"]
    assert got["switch_share"] == pytest.approx(34 / 72)
    assert 0 < got["switch_decision_share"] <= got["switch_share"]
