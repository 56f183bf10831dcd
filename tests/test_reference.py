"""Regression: the shipped reference actors fly the figures they flew before the redesign.

The expected values were produced by the code before the redesign (commit fcbd66f, its `python evaluate.py
rounds=6 onboard.compile=false onboard.switch_m=0`, evaluation seed 2024): the actors behind the
geofence alone must give them again, to 1e-4 relative: another CPU's float kernels move the figures (1.2e-6
relative on the mean miss on an AMD EPYC with AVX2); the counts must be exact. (The planner switch's check has
changed since, on purpose: it now asks
for a recovery from the action, docs/results.md.) (The classical
baseline is checked on the whole test in docs/results.md: it costs minutes, whatever the rounds.)"""

import pytest

from glider_torchrl.config import compose, to_object

REFERENCE = {  # rounds 0-5 of the paper's test, 72 aircraft
    "learned": dict(
        mean_miss_km=0.5232348023758581,
        max_miss_km=5.170098781585693,
        hits=71,
        collisions=9,
        out_of_area=0,
        min_separation_km=0.051079507917165756,
    ),
}


@pytest.fixture(scope="module")
def report():
    """The pinned rounds flown as evaluate.py flies them with onboard.switch_m=0: the actors through the
    geofence saved with them (eager)."""
    from dataclasses import replace

    from glider_torchrl.cli import REFERENCE as SHIPPED_REFERENCE
    from glider_torchrl.config import EnvConfig
    from glider_torchrl.env import GliderClusterEnv
    from glider_torchrl.eval.evaluate import check_compatible, fly, load_actors
    from glider_torchrl.onboard import OnboardConfig, flight_stack

    actor, payload = load_actors(SHIPPED_REFERENCE)
    env_cfg = EnvConfig(**payload["env"])
    # the reference actors read the observation alone
    onboard = OnboardConfig(**(payload["onboard"] | {"compile": False, "switch_m": 0.0, "conflict_map": False}))
    scn = replace(env_cfg.scenario(), clusters=6, record=True)
    ec = to_object(compose("evaluate", []))
    learned = flight_stack(GliderClusterEnv(scn, ec.wind, ec.reward, seed=2024, datalink=True), onboard)
    check_compatible(payload, learned.base_env, "reference")
    return {"learned": fly(learned, actor, 2024)[0]}


@pytest.mark.parametrize("policy", ["learned"])
def test_reference_figures_on_pinned_rounds(report, policy):
    got, want = report[policy], REFERENCE[policy]
    assert got["rounds"] == 6 and got["agents"] == 12
    assert got["mean_miss_km"] == pytest.approx(want["mean_miss_km"], rel=1e-4)
    assert got["max_miss_km"] == pytest.approx(want["max_miss_km"], rel=1e-4)
    assert got["min_separation_km"] == pytest.approx(want["min_separation_km"], rel=1e-4)
    assert round(got["hit_rate"] * 72) == want["hits"]
    assert got["collisions"] == want["collisions"] and got["out_of_area"] == want["out_of_area"]
    assert "switched_aircraft" not in got  # no switch flew
