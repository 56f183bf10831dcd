"""The one table of options measured as no gain (or fixed) and removed, of keys that changed name, and of fields
added since files were saved without them (the value those files flew).

Every reader takes it from here: the command line refuses a removed option with its reason
(config.check_overrides), `resume` refuses a run saved with one (train.py), and an actors.pt saved with one
loads only where it holds the value the current code flies (rl/checkpoint.py). docs/results.md, "What was
tried", gives each one's figure."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Removed:
    reason: str
    flies: object = None  # the value the current code flies (a checkpoint saved with another is refused); None: any
    commit: str = "fcbd66f"  # the last commit that has the option: check it out to use it


REMOVED = {
    "onboard.separation_dense_s": Removed(
        "above onboard.dense_per_1000km2 the barrier filter flies, not the reflex layer", None, "48ebc1b"
    ),
    "env.substeps": Removed("one RK4 substep is accurate to the millimetre", 1),
    "env.conflict_features": Removed("no fewer collisions", False),
    "env.conflict_scale": Removed("with env.conflict_features"),
    "env.conflict_horizon_s": Removed("with env.conflict_features"),
    "env.edge_features": Removed("no fewer exits", False),
    "env.edge_scale": Removed("with env.edge_features"),
    "env.shield_escape_m": Removed("the reactive layers cost hits", 0.0),
    "env.shield_sep_m": Removed("the reactive layers cost hits", 0.0),
    "env.shield_dc_m": Removed("left colliding pairs and cost hits", 0.0),
    "env.shield_dc_s": Removed("with env.shield_dc_m"),
    "env.shield_switch_train": Removed("no gain for its training time"),
    "env.shield_switch_latch": Removed("the switch is always latched (unlatched, it cost hits)"),
    "env.shield_neighbors": Removed("the switch always reads the whole cluster's datalink (the 3 nearest left pairs)"),
    "env.neighbor_intent": Removed("the datalink always carries the intent"),
    "env.conflict_map_regret": Removed("the conflict map always carries each plan's regret", True, "3b7fd21"),
    "env.assign_conflict_km": Removed("the chord-conflict term left as many colliding pairs", None, "7cf1c94"),
    "env.assign_conflict_m": Removed("with env.assign_conflict_km", None, "7cf1c94"),
    "reward.w_conflict": Removed("no fewer collisions", 0.0),
    "reward.conflict_m": Removed("with reward.w_conflict"),
    "reward.conflict_s": Removed("with reward.w_conflict"),
    "reward.w_edge": Removed("no fewer exits", 0.0),
    "reward.edge_m": Removed("with reward.w_edge"),
    "algo.actor_residual": Removed("no gain", None),
    "algo.actor_authority": Removed("with algo.actor_residual", 0.0),
    "algo.actor_update_every": Removed("no gain"),
    "algo.actor_warmup_updates": Removed("no gain"),
    "algo.critics": Removed(
        "a pair of critics and their minimum grew the residual's tail as one critic did", 1, "80b9d59"
    ),
    "teacher.noise_bias": Removed("a bias held per aircraft in the DAgger flights gave a worse clone", 0.0, "80b9d59"),
    "algo.n_step": Removed("n-step targets did not stop the residual's tail growing", 1, "957fda8"),
    # set by no recipe, test or documented choice: each flies the value it held
    "algo.activation": Removed("no recipe chose another nonlinearity than relu", "relu", "9eae0fd"),
    "algo.anneal_frac": Removed("no recipe changed it: the noise anneals over the first half", 0.5, "9eae0fd"),
    "algo.warmup_episodes": Removed("no recipe set it: updates start with the first full batch", 0, "9eae0fd"),
    "algo.residual_hidden": Removed("no recipe set it: the clone's residual is 2 x 128", 128, "9eae0fd"),
    "algo.residual_depth": Removed("with algo.residual_hidden", 2, "9eae0fd"),
    "teacher.lr_decay": Removed("no recipe set it: the cloning rate falls by 0.6 per round", 0.6, "9eae0fd"),
    "teacher.bc_weight": Removed("the bounded residual keeps the clone; no recipe set a cloning term", 0.0, "9eae0fd"),
    "teacher.q_filter": Removed("with teacher.bc_weight", None, "9eae0fd"),
    "wind.gust_fraction": Removed("no recipe set the gust field: sim.wind holds it", 0.4, "9eae0fd"),
    "wind.modes": Removed("with wind.gust_fraction", 6, "9eae0fd"),
    "wind.wavelength_km": Removed("with wind.gust_fraction", [5.0, 50.0], "9eae0fd"),
    "wind.period_s": Removed("with wind.gust_fraction", [20.0, 200.0], "9eae0fd"),
}
# old key -> new key: the onboard layers' options left the env group for their own node (`onboard`), under one
# name; evaluate.py's exported step is `onboard_step`
RENAMED: dict[str, str] = {
    "env.shield": "onboard.layers",
    "env.shield_fence_m": "onboard.fence_m",
    "env.shield_fence_s": "onboard.fence_s",
    "env.shield_switch_m": "onboard.switch_m",
    "env.shield_switch_s": "onboard.switch_s",
    "env.shield_compile": "onboard.compile",
    "env.conflict_map": "onboard.conflict_map",
    "env.assign_every_s": "onboard.assign_every_s",
    "env.assign_switch_km": "onboard.assign_switch_km",
    "onboard": "onboard_step",
    # evaluate.py: what happens in flight; eval.* is training's evaluation
    "eval.lose_aircraft": "events.lose_aircraft",
}

# fields added since: the value that a saved config or actors.pt without them was made with
ADDED: dict[str, object] = {
    "env.wind_estimate": "sensed",  # before it, the wind cue was the wind sensed at the decision
}

# where an actors.pt keeps a config section under another name: its "actor" entry holds algo.actor_* fields
SAVED_AS = {"actor": ("algo", "actor_")}


def removed_field(part: str, name: str) -> Removed | None:
    """The table's entry for a field `name` of a saved section `part` (a config's or an actors.pt's)."""
    section, prefix = SAVED_AS.get(part, (part, ""))
    return REMOVED.get(f"{section}.{prefix}{name}")


def renamed(sections: dict) -> dict:
    """A saved config's sections ({"env": {...}, "reward": {...}, ...}) with every renamed key moved to its new
    name and section, its value kept (a checkpoint's or a run's config from before the rename), and every field
    added since (ADDED) set, where its section is there, to the value it was saved with."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in sections.items()}
    for old, new in RENAMED.items():
        if "." not in old:
            continue
        (part, name), (new_part, new_name) = old.split(".", 1), new.split(".", 1)
        if isinstance(out.get(part), dict) and name in out[part]:
            value = out[part].pop(name)
            out[new_part] = {**(out.get(new_part) or {}), new_name: value}
    for key, value in ADDED.items():
        part, name = key.split(".", 1)
        if isinstance(out.get(part), dict):
            out[part].setdefault(name, value)
    return out
