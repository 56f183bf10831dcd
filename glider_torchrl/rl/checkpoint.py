"""Atomic, code-free checkpoints.

Files are written to a temporary file in the same directory and renamed over the target, so a
kill during a save leaves the previous good file. They hold plain data only (tensors, numbers,
strings, lists, dicts) and are read with `torch.load(weights_only=True)`: a file that carries any
other pickled object is refused, never executed.
"""

from __future__ import annotations

import os
import pickle
import tempfile
from dataclasses import replace
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from ..checks import from_mapping
from ..guidance.gains import PlannerGains
from ..onboard.stack import OnboardConfig
from ..removed import removed_field, renamed
from .models import make_actor

ACTORS_FORMAT = "glider-torchrl/actors/v3"  # actors.pt: actor weights and how to rebuild them, no critic
ACTORS_V2 = "glider-torchrl/actors/v2"  # before the onboard layers' options left "env" for "onboard" (migrated)
ACTORS_V1 = "glider-torchrl/actors/v1"  # before the datalink left the observation (migrated on load)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt, unsafe or does not match the requested setup."""


def atomic_save(obj, path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def safe_load(path, map_location="cpu"):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"refused to load {path}: it holds objects other than plain tensors, numbers and strings "
            f"(weights_only=True): {str(e).splitlines()[0]}"
        ) from e
    except Exception as e:
        raise CheckpointError(f"corrupt or unreadable checkpoint {path}: {type(e).__name__}: {e}") from e


# ---------------------------------------------------------------------- versioned migration of actors.pt
DATALINK_V1 = ("neighbor_target_xy", "neighbor_precedes")  # v1 kept the intent at the observation's end


def _drop_removed(out: dict, source: str, parts=("env", "wind", "reward", "onboard")) -> None:
    """The fields of removed options (glider_torchrl/removed.py) leave the payload's `parts`, where they hold
    the value the current code flies; otherwise the file is refused."""
    for part in parts:
        fields = dict(out.get(part) or {})
        for name in list(fields):
            entry = removed_field(part, name)
            if entry is None:
                continue
            value = fields.pop(name)
            if entry.flies is not None and value != entry.flies and value is not None:
                raise CheckpointError(
                    f"{source} was trained with {part}.{name}={value!r}, an option since "
                    f"removed ({entry.reason}); check out commit {entry.commit} to fly it"
                )
        if part in out:
            out[part] = fields


def migrate_actors(payload: dict, source: str) -> dict:
    """actors.pt of any earlier format, as the current one (v3). v2 -> v3: the onboard layers' options move from
    "env" to "onboard" under their new names (removed.RENAMED). v1 -> v2: the datalink entries leave the
    observation layout (the actors always read the features before them). Every step: the fields of removed
    options go, where they hold the value the current code flies; otherwise the file is refused; the fields added
    since take the value it was saved with (removed.ADDED)."""
    fmt = payload.get("format") if isinstance(payload, dict) else None
    if fmt == ACTORS_FORMAT:
        out = dict(payload)
        _drop_removed(out, source)
        out["env"] = renamed({"env": out["env"]})["env"]  # the fields added since it was saved
        return out
    if fmt == ACTORS_V2:
        out = dict(payload)
        _drop_removed(out, source)
        moved = renamed({"env": out["env"], "onboard": out.get("onboard") or {}})
        out.update(format=ACTORS_FORMAT, env=moved["env"], onboard=moved["onboard"])
        return out
    if fmt != ACTORS_V1:
        raise CheckpointError(
            f"{source} is not an actors.pt of this project (format {fmt!r}; expected {ACTORS_FORMAT!r})"
        )
    from ..env.observation import layout_signature

    out = dict(payload)
    _drop_removed(out, source, ("env", "reward", "onboard", "actor"))  # v1's "actor" held algo.actor_residual
    layout = [list(e) for e in payload["layout"] if e[0] not in DATALINK_V1]
    if sum(int(s) for _, s in layout) != int(out["actor"]["obs_dim"]):
        raise CheckpointError(
            f"{source}: its layout {layout} does not match its actor's obs_dim {out['actor']['obs_dim']}"
        )
    out.update(format=ACTORS_V2, layout=layout, layout_signature=layout_signature(layout))
    return migrate_actors(out, source)


# PlannerGains fields removed with the broadcast baseline, at the value every map flew (one round of planning)
MAP_GAINS_REMOVED = {"exchanges": 1, "give_way": False}


def map_gains(saved: dict) -> dict:
    """An actors.pt's map gains without the fields removed since, where they hold the value the map flew."""
    out = dict(saved)
    for name, flown in MAP_GAINS_REMOVED.items():
        if name in out and out.pop(name) != flown:
            raise CheckpointError(f"its conflict map was read with {name}={saved[name]!r}, removed at 9eae0fd")
    return out


def flown_onboard(payload: dict, base: OnboardConfig | None = None, **changes) -> OnboardConfig:
    """The onboard layers an actors.pt's actors fly with: `base` (default: the ones saved with them), with the
    conflict map where the actors read one, in the planner's terms they were trained on (`map_baseline`; before
    it was saved, "planner"), whatever base says, and `changes`."""
    saved = from_mapping(OnboardConfig, payload["onboard"])
    if int(payload["actor"].get("map_plans", 0)) and payload.get("map_gains") is not None:
        then, now = from_mapping(PlannerGains, map_gains(payload["map_gains"])), saved.map_gains
        if then != now:
            diff = {k: (v, getattr(now, k)) for k, v in vars(then).items() if getattr(now, k) != v}
            raise CheckpointError(
                f"its actors read the conflict map of baseline {saved.map_baseline!r} as it was "
                f"when they were trained; its gains have changed since (field: (then, now)): {diff}"
            )
    base = saved if base is None else base
    return replace(
        base,
        conflict_map=int(payload["actor"].get("map_plans", 0)) > 0,
        planner_choice=float(payload["actor"].get("planner_authority", 0)) > 0,
        map_baseline=saved.map_baseline,
        **changes,
    )


# ---------------------------------------------------------------------- the actors alone, rebuilt
def resolve_checkpoint(path) -> Path:
    p = Path(path)
    return p / "actors.pt" if p.is_dir() else p


def load_actors(path, device="cpu", agents: int | None = None) -> tuple[TensorDictModule, dict]:
    """Rebuild the actors alone from actors.pt (no critic file is read), migrated to the current format.
    agents: the cluster size to fly them at (default: the one they were trained at). One parameter-shared
    network flies any size, since each aircraft acts on its own observation; one network per aircraft flies
    only the size it was trained at."""
    file = resolve_checkpoint(path)
    payload = migrate_actors(safe_load(file, map_location=device), str(file))
    trained = int(payload["actor"]["n_agents"])
    if agents is not None and int(agents) != trained:
        if not payload["actor"]["share_params"]:
            raise CheckpointError(
                f"{file} holds one actor network per aircraft (share_params=false), trained for agents={trained}: "
                f"it flies only that size, not agents={int(agents)}; pass agents={trained}, or train with "
                f"shared actors (algo.share_actor_params=true) to fly any cluster size"
            )
        payload = {**payload, "actor": {**payload["actor"], "n_agents": int(agents)}, "trained_agents": trained}
    try:
        actor = make_actor(payload["actor"], device)
        actor.load_state_dict(payload["state_dict"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"corrupt actors in {file}: {e}") from e
    return actor.eval(), payload


def read_clone(path, spec: dict, device) -> tuple:
    """The teacher stage's actors read from a checkpoint (teacher.clone) instead of trained: a clone, or the frozen
    clone under a two-stage run's residual; checked against the run's actor spec. Returns (actor, its spec)."""
    actor, payload = load_actors(path, device)
    clone_spec = {k: v for k, v in payload["actor"].items() if k != "residual"}
    keys = ("obs_dim", "n_agents", "map_plans")
    if not clone_spec.get("input_norm") or {k: clone_spec[k] for k in keys} != {k: spec[k] for k in keys}:
        raise CheckpointError(
            f"teacher.clone={path}: its actors ({clone_spec}) are not a clone for this run's "
            f"aircraft, observation and conflict map ({spec})"
        )
    clone = make_actor(clone_spec, device)
    clone.module.load_state_dict((actor.module.base if payload["actor"].get("residual") else actor.module).state_dict())
    return clone, clone_spec
