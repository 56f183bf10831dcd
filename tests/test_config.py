"""One source of truth for every default: the schema's dataclasses; the yaml of a choice holds only what it changes."""
import subprocess
import sys
from dataclasses import MISSING, fields
from pathlib import Path

import pytest
import yaml

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import REMOVED, EnvConfig, check_overrides, compose, to_object
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.rl.config import AlgoConfig, LoggerConfig, TeacherConfig
from glider_torchrl.sim.config import WindConfig

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = {"env": EnvConfig, "wind": WindConfig, "reward": RewardConfig, "algo": AlgoConfig, "logger": LoggerConfig}


def _default(f):
    return f.default_factory() if f.default_factory is not MISSING else f.default


@pytest.mark.parametrize("path", sorted((ROOT / "conf").glob("*/*.yaml")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_a_group_yaml_writes_no_default_again(path):
    group = path.parent.name
    if group not in SCHEMAS:
        return
    values = {k: v for k, v in (yaml.safe_load(path.read_text()) or {}).items() if k != "defaults"}
    defaults = {f.name: _default(f) for f in fields(SCHEMAS[group])}
    unknown = set(values) - set(defaults)
    assert not unknown, f"{path}: {unknown} are not fields of {SCHEMAS[group].__name__}"
    again = [k for k, v in values.items() if v == defaults[k] and "defaults" in yaml.safe_load(path.read_text())
             and yaml.safe_load(path.read_text())["defaults"][0].endswith("_schema")]
    assert again == [], f"{path} writes the schema's own default for {again}"


def test_the_composed_default_is_the_schema_and_agents_is_written_once():
    # teacher=none is the schema's MADDPG; the default teacher=dagger changes what its yaml writes, nothing else
    cfg = to_object(compose("train", ["teacher=none"]))
    assert cfg.env == EnvConfig(agents=12) and cfg.algo == AlgoConfig() and cfg.reward == RewardConfig()
    assert cfg.teacher == TeacherConfig(name="none") and cfg.episodes == 12000
    dagger = to_object(compose("train", []))
    recipe = yaml.safe_load((ROOT / "conf" / "teacher" / "dagger.yaml").read_text())  # the one place it is set
    assert dagger.teacher == TeacherConfig() and dagger.episodes == recipe["episodes"] > 0  # both stages
    assert dagger.env == EnvConfig(agents=12, **recipe["env"]) and recipe["env"]["conflict_map"] is True
    assert dagger.algo == AlgoConfig(**recipe["algo"]) and dagger.algo.residual_authority > 0
    assert dagger.reward == RewardConfig(**recipe.get("reward", {}))
    small = to_object(compose("train", ["agents=6"]))
    assert small.env.agents == 6 and small.agents == 6
    paper = to_object(compose("train", ["algo=maddpg_paper", "reward=paper"]))
    assert (paper.algo.lr_actor, paper.algo.share_actor_params, paper.algo.share_critic_params) == (1e-3, False, False)
    assert paper.algo.critic_scope == "cluster_local"  # every critic on the whole cluster (Eqs. 18-20)
    assert (paper.teacher.name, paper.episodes, paper.algo.actor_gradient) == ("none", 3000, "own")  # Table 1, Eq. 18
    assert paper.env.conflict_map is False and paper.algo.actor_hidden == AlgoConfig().actor_hidden
    # the command line still wins; the recipe's critic reads the map, which the paper's whole-cluster critic cannot
    with pytest.raises(ConfigError, match="algo.critic_map"):
        to_object(compose("train", ["algo=maddpg_paper", "teacher=dagger"]))
    taught = to_object(compose("train", ["algo=maddpg_paper", "teacher=dagger", "algo.critic_map=false"]))
    assert taught.teacher.name == "dagger" and taught.algo.actor_hidden == 256
    assert (paper.reward.d_gain, paper.reward.M, paper.reward.terminal_gain) == (0.1, -10.0, 1.0)


def test_cfg_job_shows_what_the_code_runs_with():
    r = subprocess.run([sys.executable, "train.py", "--cfg", "job", "--resolve", "agents=6", "wind.max=40"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    shown = yaml.safe_load(r.stdout)
    assert shown["env"]["agents"] == 6 and shown["wind"]["max"] == 40.0 and shown["episodes"] > 0  # the MADDPG stage
    recipe = yaml.safe_load((ROOT / "conf" / "teacher" / "dagger.yaml").read_text())
    assert shown["env"]["shield_switch_m"] == 1000.0 and shown["algo"]["lr_actor"] == recipe["algo"]["lr_actor"]
    assert shown["teacher"]["name"] == "dagger" and shown["env"]["conflict_map"] is True
    assert shown["algo"]["actor_hidden"] == 256


def test_removed_options_fail_naming_why():
    assert "env.shield_switch_latch" in REMOVED and "algo.actor_residual" in REMOVED
    for key in REMOVED:
        with pytest.raises(ConfigError, match=f"{key} was removed"):
            check_overrides([f"{key}=1"])
    check_overrides(["env.shield=false", "env.shield_switch_m=0", "agents=6", "wind.max=40", "wind=constant"])
