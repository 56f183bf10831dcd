"""One source of truth for every default: the schema's dataclasses; the yaml of a choice holds only what it changes."""

import re
import shutil
import subprocess
import sys
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import get_type_hints

import pytest
import yaml
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.utils import get_class
from omegaconf import II, OmegaConf

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import REMOVED, EnvConfig, TrainConfig, check_overrides, compose, register, to_object
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.removed import RENAMED, renamed
from glider_torchrl.rl.config import AlgoConfig, LoggerConfig, TeacherConfig
from glider_torchrl.sim.config import WindConfig

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
SCHEMAS = {
    "env": EnvConfig,
    "wind": WindConfig,
    "reward": RewardConfig,
    "algo": AlgoConfig,
    "logger": LoggerConfig,
    "teacher": TeacherConfig,
}
APPS = ("train", "evaluate", "export")
# the launcher plugins (extras) that conf/hydra/launcher/*.yaml extend
LAUNCHER_PLUGINS = {
    "local": "hydra_plugins.hydra_joblib_launcher",
    "ray_local": "hydra_plugins.hydra_ray_launcher",
    "slurm": "hydra_plugins.hydra_submitit_launcher",
}


def _default(f):
    return f.default_factory() if f.default_factory is not MISSING else f.default


def _yaml_id(p):
    return str(p.relative_to(CONF))


def _unknown_and_again(values: dict, schema, check_again: bool, prefix: str = "") -> tuple[list, list]:
    """The keys of `values` that are no field of `schema` (a dataclass, nested parts recursed), and those that
    write the schema's own default."""
    hints, unknown, again = get_type_hints(schema), [], []
    defaults = {f.name: _default(f) for f in fields(schema)}
    for k, v in values.items():
        if k not in defaults:
            unknown.append(prefix + k)
        elif isinstance(v, dict) and is_dataclass(hints[k]):
            u, a = _unknown_and_again(v, hints[k], check_again, f"{prefix}{k}.")
            unknown, again = unknown + u, again + a
        elif check_again and v == defaults[k]:
            again.append(prefix + k)
    return unknown, again


def _global(path: Path) -> bool:
    return re.search(r"^# @package _global_", path.read_text(), re.M) is not None


@pytest.mark.parametrize(
    "path", sorted(p for p in CONF.glob("*/*.yaml") if p.parent.name in SCHEMAS or _global(p)), ids=_yaml_id
)
def test_a_group_yaml_writes_no_default_again(path):
    """A group yaml extending its schema holds only what it changes; a preset that writes into the whole config
    (`# @package _global_`: teacher/dagger, budget/paper) too, against TrainConfig's defaults, except the
    experiment presets, which come last and may set a value back for what an earlier group changed."""
    raw = yaml.safe_load(path.read_text()) or {}
    values = {k: v for k, v in raw.items() if k != "defaults"}
    if _global(path):
        schema, check_again = TrainConfig, path.parent.name != "experiment"
    else:
        schema = SCHEMAS[path.parent.name]
        check_again = bool(raw.get("defaults")) and str(raw["defaults"][0]).endswith("_schema")
    unknown, again = _unknown_and_again(values, schema, check_again)
    assert not unknown, f"{path}: {unknown} are not fields of {schema.__name__}"
    assert again == [], f"{path} writes the schema's own default for {again}"


# ---------------------------------------------------------------- every yaml composes into a valid config
def _package(path: Path, conf: Path) -> str:
    """Where Hydra puts a yaml's keys: its `# @package` header, else its group ("" for an app's own yaml)."""
    m = re.search(r"^# @package (\S+)", path.read_text(), re.M)
    if m:
        return "" if m.group(1) == "_global_" else m.group(1)
    return ".".join(path.relative_to(conf).parent.parts)


def _leaves(d, prefix=""):
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            yield from _leaves(v, key + ".")
        else:
            yield key, v


def _interpolated(value, cfg):
    """A yaml value as the composed config holds it: an interpolation ${key} is the value of key in cfg."""
    if isinstance(value, str) and value.startswith("${") and value.endswith("}"):
        return OmegaConf.select(cfg, value[2:-1])
    return value


def _app_groups(conf: Path) -> dict:
    """The config groups each app (conf/<app>.yaml) selects in its defaults list."""
    out = {}
    for app in APPS:
        entries = yaml.safe_load((conf / f"{app}.yaml").read_text())["defaults"]
        out[app] = {k for e in entries if isinstance(e, dict) for k in e if not k.startswith("override")}
    return out


def _validated(app: str, cfg):
    """The project's own validation of a composed app config, as train.py / evaluate.py / export.py run it."""
    if app == "export":
        return OmegaConf.to_object(cfg).validate()
    return to_object(cfg)


def check_yaml(path: Path, conf: Path = CONF) -> int:
    """Compose `path` with Hydra (the compose API on `conf`) in every app that selects its group, validate the
    result through the project's schema and its validate(), and check that each value the yaml writes is what the
    validated config holds. In train, a choice the default recipe refuses must name the field, and compose with
    teacher=none. Returns the number of compositions checked."""
    register()
    rel = path.relative_to(conf).with_suffix("")
    group, name = "/".join(rel.parts[:-1]), rel.parts[-1]
    raw = {k: v for k, v in (yaml.safe_load(path.read_text()) or {}).items() if k != "defaults"}
    package = _package(path, conf)
    checked = 0
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        if group == "hydra/launcher":
            pytest.importorskip(LAUNCHER_PLUGINS[name], reason=f"the launcher plugin of {rel} is not installed")
            cfg = hydra_compose("train", [f"hydra/launcher={name}"], return_hydra_config=True)
            launcher = cfg.hydra.launcher
            assert isinstance(get_class(launcher._target_), type), launcher._target_
            for key, value in _leaves(raw):
                assert OmegaConf.select(launcher, key) == value, f"{rel}: {key}"
            return 1
        if not group:  # an app's own yaml: its defaults compose and its hydra callbacks exist
            cfg = hydra_compose(name, [], return_hydra_config=True)
            for cb in (cfg.hydra.get("callbacks") or {}).values():
                assert isinstance(get_class(cb._target_), type), cb._target_
            exclude = OmegaConf.select(cfg, "hydra.job.config.override_dirname.exclude_keys") or []
            with_hydra = cfg
            cfg = hydra_compose(name, [])
            for key in exclude:  # the run directory's name leaves out keys the app has
                assert OmegaConf.select(cfg, key, default="missing") != "missing", f"{rel}: exclude_keys {key}"
            _validated(name, cfg)
            assert with_hydra.hydra.job.chdir is False  # outputs/ and models/ are read from the repository root
            return 1
        apps = [a for a, groups in _app_groups(conf).items() if group in groups]
        for app in apps:
            overrides = [f"{group}={name}"]
            check_overrides(overrides)
            try:
                obj = _validated(app, hydra_compose(app, overrides))
            except ConfigError as e:  # a choice the default recipe refuses (e.g. algo=maddpg_paper) names the field
                assert "is invalid: allowed range is" in str(e) and app == "train" and group != "experiment", e
                overrides.append("teacher=none")  # and composes without the planner to correct
                obj = _validated(app, hydra_compose(app, overrides))
            if app == "train":
                validated = OmegaConf.structured(obj)
                for key, value in _leaves(raw):
                    full = f"{package}.{key}" if package else key
                    if full == "env.neighbors":  # to_object fits k to the cluster: min(k, agents - 1)
                        value = min(value, int(validated.env.agents) - 1)
                    value = _interpolated(value, validated)
                    assert OmegaConf.select(validated, full) == value, f"{rel} with {overrides}: {full}"
            checked += 1
    return checked


@pytest.mark.parametrize("path", sorted(CONF.rglob("*.yaml")), ids=_yaml_id)
def test_every_yaml_composes_into_a_config_the_schema_validates(path):
    assert check_yaml(path) >= 1


@pytest.mark.parametrize(
    "rel,text,match",
    [
        ("experiment/two_stage.yaml", "teacher:\n  epochs: 0\n", "teacher.epochs=0 is invalid"),  # out of range
        ("teacher/dagger.yaml", "episodez: 3\n", "episodez"),  # a key the schema does not have
        ("experiment/tiny.yaml", "sed: 1\n", "sed"),
        ("experiment/paper.yaml", "seed: zero\n", "seed"),  # the wrong type
        ("algo/maddpg_paper.yaml", "gamma: 1.5\n", "algo.gamma=1.5 is invalid"),
        ("env/tiny.yaml", "v_z: -1.0\n", "env.v_z=-1.0 is invalid"),
        ("wind/gusty.yaml", "max: -3.0\n", "wind.max=-3.0 is invalid"),
        ("logger/none.yaml", "projekt: x\n", "projekt"),
        ("train.yaml", "episodes: -1\n", "episodes=-1 is invalid"),
        ("export.yaml", "format: tflite\n", "format='tflite' is invalid"),
        ("hydra/launcher/local.yaml", "n_jobz: 2\n", "n_jobz"),  # against the joblib plugin's own schema
    ],
)
def test_a_broken_yaml_fails_the_check(tmp_path, rel, text, match):
    conf = tmp_path / "conf"
    shutil.copytree(CONF, conf)
    (conf / rel).write_text((conf / rel).read_text() + text)
    with pytest.raises(Exception, match=match):
        check_yaml(conf / rel, conf)


def _schema_default(**changes) -> dict:
    """TrainConfig's own defaults, resolved, as `train.py --cfg job --resolve` prints them."""
    groups = dict(
        env=EnvConfig(agents=II("agents")),
        wind=WindConfig(),
        reward=RewardConfig(),
        algo=AlgoConfig(),
        logger=LoggerConfig(),
    )
    cfg = OmegaConf.structured(TrainConfig(**groups, teacher=TeacherConfig()))
    for key, value in changes.items():
        OmegaConf.update(cfg, key, value)
    return OmegaConf.to_container(cfg, resolve=True)


def test_python_train_py_trains_with_the_schema_defaults():
    """The recipe is the schema: `python train.py --cfg job` on the defaults is TrainConfig's defaults, value for
    value (the env's agents follow `agents`, the map's planner the teacher's); overrides change only their value."""
    for argv, changes in (([], {}), (["agents=6", "wind.max=40"], {"agents": 6, "wind.max": 40.0})):
        r = subprocess.run(
            [sys.executable, "train.py", "--cfg", "job", "--resolve", *argv],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert yaml.safe_load(r.stdout) == _schema_default(**changes)
    shown = yaml.safe_load(r.stdout)
    assert shown["env"]["agents"] == 6 and shown["onboard"]["map_baseline"] == shown["teacher"]["baseline"]
    default = to_object(compose("train", []))  # and it validates: a correction of the planner, trained by MADDPG
    assert default.teacher.corrects and default.algo.residual_authority > 0 and default.onboard.planner_choice


def test_the_presets_write_only_their_own_file():
    """Each preset (conf/experiment/) sets what it writes and leaves every other value at the schema's; the
    command line still wins over it."""
    scratch = to_object(compose("train", ["experiment=scratch"]))
    assert scratch.teacher.name == "none" and scratch.episodes == 12000 and not scratch.onboard.conflict_map
    assert scratch.algo.actor_hidden == 64 and scratch.algo.residual_authority == 0.0
    assert scratch.algo.lr_critic == AlgoConfig().lr_critic  # not written by the preset: the schema's
    two = to_object(compose("train", ["experiment=two_stage"]))
    assert two.teacher == TeacherConfig(name="dagger") and two.episodes == 640 and not two.onboard.planner_choice
    assert (two.algo.actor_hidden, two.algo.actor_depth, two.algo.residual_authority) == (256, 3, 0.15)
    dense = to_object(compose("train", ["experiment=dense"]))
    assert dense.teacher.baseline == dense.onboard.map_baseline == "dense" and dense.episodes == 0
    assert dense.algo == two.algo  # the two-stage recipe's networks
    paper = to_object(compose("train", ["experiment=paper"]))
    assert (paper.algo.lr_actor, paper.algo.share_actor_params, paper.algo.share_critic_params) == (1e-3, False, False)
    assert paper.algo.critic_scope == "cluster_local"  # every critic on the whole cluster (Eqs. 18-20)
    assert (paper.teacher.name, paper.episodes, paper.algo.actor_gradient) == ("none", 3000, "own")  # Table 1, Eq. 18
    assert paper.onboard.layers is False and paper.onboard.conflict_map is False
    assert (paper.reward.d_gain, paper.reward.M, paper.reward.terminal_gain) == (0.1, -10.0, 1.0)
    tiny = to_object(compose("train", ["experiment=[two_stage,tiny]", "episodes=4"]))
    assert tiny.teacher.name == "dagger" and tiny.algo.actor_hidden == 16 and tiny.episodes == 4
    # the paper's actors have no planner to correct: with the default teacher the refusal names the field
    with pytest.raises(ConfigError, match="algo.residual_authority"):
        to_object(compose("train", ["algo=maddpg_paper"]))
    small = to_object(compose("train", ["agents=6"]))
    assert small.env.agents == 6 and small.agents == 6


def test_removed_options_fail_naming_why():
    assert "env.shield_switch_latch" in REMOVED and "algo.actor_residual" in REMOVED
    for key in REMOVED:
        with pytest.raises(ConfigError, match=f"{key} was removed"):
            check_overrides([f"{key}=1"])
    check_overrides(["onboard.layers=false", "onboard.switch_m=0", "agents=6", "wind.max=40", "wind=constant"])


def test_old_onboard_names_fail_giving_the_new_one():
    """The onboard layers' options left env.*: each old name on the command line fails with the new name and the
    value to pass; the shell's exit status is 2, as for any bad value."""
    for old, new in RENAMED.items():
        with pytest.raises(ConfigError, match=re.escape(f"{old} is now {new}: pass {new}=7")):
            check_overrides([f"{old}=7"])
    r = subprocess.run(
        [sys.executable, "evaluate.py", "env.shield_switch_m=0"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "pass onboard.switch_m=0" in r.stderr, r.stderr[-2000:]


def test_a_saved_config_of_the_old_names_reads_as_the_new():
    """A run's config.yaml from before the rename (resume reads it): the old env.* keys move to onboard.* with
    their values, the rest stays where it was, and the fields added since take the value it flew (the wind cue of
    then: the wind sensed now)."""
    old = {
        "env": {"agents": 12, "shield": False, "shield_switch_m": 800.0, "conflict_map": True},
        "reward": {"K1": 0.5},
    }
    assert renamed(old) == {
        "env": {"agents": 12, "wind_estimate": "sensed"},
        "reward": {"K1": 0.5},
        "onboard": {"layers": False, "switch_m": 800.0, "conflict_map": True},
    }


@pytest.mark.parametrize(
    "bad", ["latency_repeats=-1", "threads=-1", "onboard.separation_s=0.5", "onboard.dense_per_1000km2=0"]
)
def test_evaluate_options_out_of_range_fail_naming_the_field(bad):
    with pytest.raises(ConfigError, match=re.escape(bad.split("=")[0])):
        to_object(compose("evaluate", [bad]))


def test_latency_repeats_zero_leaves_the_latency_out_and_more_times_it(tmp_path):
    """evaluate(): latency_repeats=0 flies without timing (no decision_latency_ms in the report); 3 repeats time
    the decision, a positive duration."""
    from glider_torchrl.eval.evaluate import evaluate

    ec = to_object(compose("evaluate", ["agents=3", "rounds=1", "latency_repeats=0"]))
    assert ec.latency_repeats == 0
    reports = {}
    for repeats in (0, 3):
        reports[repeats] = evaluate(
            ec.env,
            ec.wind,
            ec.reward,
            policy="baseline",
            checkpoint=None,
            rounds=1,
            seed=0,
            out_dir=tmp_path / str(repeats),
            figures=False,
            trajectories=False,
            latency_repeats=repeats,
        )
    assert "decision_latency_ms" not in reports[0] and reports[3]["decision_latency_ms"] > 0
