"""The whole onboard step of an aircraft as one module, exported as one artefact, and flown back in the env.

    observation [n, obs_dim], datalink [n, D], switched [n] bool (the switch's latch)
      -> action [n] (the normalised yaw acceleration flown), switch_active [n], geofence_override [n],
         switched [n] (the latch after this decision)

Each row is one aircraft on what it has: its observation (own state, sensed wind, target and its nearest
neighbours), the datalink it receives, and its latch; the target it flies to is the one in its observation. The
step is the flight stack's own code in the flight stack's order, not a copy: env.decoded.decode, then
ConflictMap.conflict_map (where the actors read it), the actor, PlannerSwitch.decide, Barrier.decide (or
Separation.decide) and Geofence.decide, each
from the layers `onboard.stack.flight_stack` builds for the checkpoint. Traced (`Planner.traced`), the planner's
time loops are torch while_loops, so that torch.export sees one step of the prediction once, and AOTInductor
compiles it to C++ (`export_onboard`). `ExportedStep` flies such an artefact inside the env in place of the eager
stack (`python evaluate.py onboard_step=<artefact>`); `redecide` makes an eager flight's decisions again with a step.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import torch
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..checks import from_mapping
from ..env.cluster import GliderClusterEnv
from ..env.decoded import decode
from ..guidance.conflict_map import ConflictMap
from ..keys import ACTION, DATALINK, FENCE, LATCH, LINK, OBS, OWN, SEEN, SWITCH_ACTIVE
from ..onboard.barrier import Barrier
from ..onboard.geofence import Geofence
from ..onboard.separation import Separation
from ..onboard.stack import OnboardConfig, flight_stack
from ..onboard.switch import PlannerSwitch, SwitchLatch
from ..rl.checkpoint import CheckpointError, flown_onboard, load_actors, resolve_checkpoint
from ..sim.config import ScenarioConfig
from .export import OnboardActor, metadata

STEP_FORMAT = "glider-torchrl/onboard-step/v1"
STEP_OUTPUTS = ("action", "switch_active", "geofence_override", "switched")


class OnboardStep(nn.Module):
    """One decision of the flight stack for n aircraft, each row on its own inputs (module docstring)."""

    def __init__(
        self,
        layout,
        datalink,
        actor: nn.Module,
        cmap: ConflictMap | None,
        switch: PlannerSwitch | None,
        fence: Geofence | None,
        sep: Barrier | Separation | None = None,
    ):
        super().__init__()
        self.layout, self.datalink, self.actor = layout, datalink, actor
        self.cmap, self.switch, self.fence, self.sep = cmap, switch, fence, sep

    def forward(self, observation: torch.Tensor, datalink: torch.Tensor, switched: torch.Tensor):
        v = decode(self.layout, self.datalink, observation, datalink)
        st, nb = v[OWN], v[LINK]
        cmap = self.cmap.conflict_map(st, nb, v.get(SEEN)) if self.cmap is not None else None
        a = self.actor(observation, cmap).squeeze(-1)
        fly = torch.zeros_like(switched)
        if self.switch is not None:
            a, fly = self.switch.decide(st, nb, a, switched, cmap if self.switch.read_map else None)
        if self.sep is not None:  # its flag is not a step output: the flight stack reports the layer's share
            a = self.sep.decide(st, v[LINK] if isinstance(self.sep, Barrier) else v[SEEN], a)[0]
        fenced = torch.zeros_like(switched)
        if self.fence is not None:
            a, fenced = self.fence.decide(st, a)
        return a, fly, fenced, switched | fly

    def traced(self) -> "OnboardStep":
        """The planner's loops as graph operators (torch.export); the same decisions."""
        for layer in (self.cmap, self.switch):
            if layer is not None:
                layer.planner.traced = True
        return self


def eager_onboard(payload: dict) -> OnboardConfig:
    """The onboard layers a checkpoint flies (the conflict map where its actors read one), with the eager
    predictor: what its onboard step computes."""
    return flown_onboard(payload, compile=False)


def onboard_step(checkpoint) -> tuple[OnboardStep, dict, GliderClusterEnv]:
    """The checkpoint's onboard step, its payload, and a one-cluster env of its scenario (the layers are the
    ones flight_stack builds for it, eager)."""
    actor, payload = load_actors(checkpoint)
    onboard = eager_onboard(payload)
    if not onboard.datalink:
        raise CheckpointError(
            f"{checkpoint}: its flight stack reads no datalink (no switch, no map); export the "
            f"network alone (python export.py)"
        )
    saved = dict(payload["env"]) | {"clusters": 1, "record": False}
    base = GliderClusterEnv(from_mapping(ScenarioConfig, saved, ignore_unknown=True), seed=0, datalink=True)
    layers = list(flight_stack(base, onboard).transform)
    pick = lambda kind: next((t for t in layers if isinstance(t, kind)), None)  # noqa: E731
    step = OnboardStep(
        base.layout,
        base.datalink,
        OnboardActor(actor.module).eval(),
        pick(ConflictMap),
        pick(PlannerSwitch),
        pick(Geofence),
        pick((Barrier, Separation)),
    )
    return step, payload, base


@torch.no_grad()
def redecide(checkpoint, run, rounds: int, seed: int, latched_from: int | None = None):
    """Every decision of an eager flight-stack flight of the checkpoint's actors (`rounds` scenarios of its size),
    made again by `run` (an onboard step) on the same inputs: the stack's and the step's actions, switch flags and
    geofence flags, each [3, B, T, N]. The states are the stack's own, so a float-rounding difference does not grow
    along the flight. latched_from: aircraft 0 of each cluster latched from that decision on (the planner's
    recovery is compared where the flight would not switch)."""
    actor, payload = load_actors(checkpoint)
    scn = from_mapping(
        ScenarioConfig, dict(payload["env"]) | {"clusters": rounds, "record": False}, ignore_unknown=True
    )
    env = flight_stack(GliderClusterEnv(scn, seed=seed, datalink=True), eager_onboard(payload))
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(env.base_env.max_steps, actor, break_when_any_done=False)
        ref, got = [], []
        for t in range(td.shape[1]):
            x = td[:, t].clone()
            if latched_from is not None:
                x.get(LATCH)[:, 0] |= t >= latched_from
            now = env.transform.inv(actor(x.clone()))
            ref.append(torch.stack([now.get(k).squeeze(-1).float() for k in (ACTION, SWITCH_ACTIVE, FENCE)]))
            rows = lambda k: x.get(k).flatten(0, 1).contiguous()  # noqa: E731
            out = run(rows(OBS), rows(DATALINK), rows(LATCH).squeeze(-1))
            got.append(torch.stack([o.reshape(x.get(OBS).shape[:-1]).float() for o in out[:3]]))
    return torch.stack(ref, 2), torch.stack(got, 2)


def example_step_inputs(env: GliderClusterEnv) -> tuple[torch.Tensor, ...]:
    """Real inputs (a reset of the paper's scenarios) of the step's shapes, for tracing."""
    env.set_seed(2024)
    td = env.reset()
    obs, link = td.get(OBS)[0].contiguous(), td.get(DATALINK)[0].contiguous()
    return obs, link, torch.zeros(obs.shape[0], dtype=torch.bool)


def export_program(step: OnboardStep, args, rows: int | None = None) -> torch.export.ExportedProgram:
    """rows: None, any number of rows (a dynamic dimension); a number, exactly that many (static shapes)."""
    if rows is not None:
        args = tuple(a[:1].expand(rows, *a.shape[1:]).contiguous() for a in args)
    n = torch.export.Dim("n", min=1, max=4096)
    with torch.no_grad():
        return torch.export.export(
            step.traced(), args, dynamic_shapes=None if rows is not None else tuple({0: n} for _ in args)
        )


def step_metadata(payload: dict, source: str, step: OnboardStep, rows: int | None = None) -> dict[str, str]:
    meta = metadata(payload, source, "pt2")
    meta.update(
        format=STEP_FORMAT,
        rows="any number of aircraft, each on its own inputs" if rows is None else f"exactly {rows} (static shapes)",
        inputs=json.dumps(
            [
                {"name": "observation", "shape": ["n", step.layout.width], "dtype": "float32"},
                {
                    "name": "datalink",
                    "shape": ["n", step.datalink.width],
                    "dtype": "float32",
                    "layout": step.datalink.to_list(),
                },
                {
                    "name": "switched",
                    "shape": ["n"],
                    "dtype": "bool",
                    "meaning": "the planner switch's latch: False at launch, then the last output",
                },
            ]
        ),
        outputs=json.dumps(list(STEP_OUTPUTS)),
        layers=json.dumps(
            {
                "conflict_map": step.cmap is not None,
                "switch": step.switch is not None,
                "geofence": step.fence is not None,
                "separation": step.sep is not None,
            }
        ),
    )
    return meta


def export_onboard(checkpoint, out: Path | None = None, rows: int | None = None) -> Path:
    """Write the checkpoint's whole onboard step as an AOTInductor package (onboard.pt2 beside the checkpoint
    by default), for any number of rows or (`rows`) exactly that many; it appears whole or not at all."""
    from torch._inductor import aoti_compile_and_package

    file = resolve_checkpoint(checkpoint)
    step, payload, env = onboard_step(file)
    program = export_program(step, example_step_inputs(env), rows)
    out = Path(out) if out else file.parent / "onboard.pt2"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(dir=out.parent, prefix=".export-"))
    try:
        tmp = tmp_dir / out.name
        aoti_compile_and_package(
            program,
            package_path=str(tmp),
            inductor_configs={"aot_inductor.metadata": step_metadata(payload, str(file), step, rows)},
        )
        tmp.replace(out)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return out


class ExportedStep(SwitchLatch):
    """Flies an onboard step (an exported artefact's run(), or an OnboardStep) in place of the flight stack:
    the policy's action is ignored, each aircraft's action is the step's on its own observation, datalink and
    latch. Writes the switch's flag and latch, and the geofence's flag, as the stack does."""

    flag_keys = (SWITCH_ACTIVE, FENCE)

    def __init__(self, run):
        super().__init__()
        self.run = run

    def rewrite(self, td, a):
        shape = a.shape
        rows = lambda t: t.reshape(-1, t.shape[-1]).contiguous()  # noqa: E731
        out = self.run(rows(td.get(OBS)), rows(td.get(DATALINK)), td.get(LATCH).reshape(-1).contiguous())
        act, fly, fenced = (t.reshape(shape) for t in out[:3])
        return act.to(a.dtype), {SWITCH_ACTIVE: fly, FENCE: fenced}


def load_step(path):
    """An exported onboard step: (run, metadata); run(observation, datalink, switched) -> the four outputs."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"onboard_step={path}: no such file (write one with python export.py what=onboard)")
    package = torch._inductor.aoti_load_package(str(path))
    meta = dict(package.get_metadata())
    if meta.get("format") != STEP_FORMAT:
        raise CheckpointError(
            f"onboard_step={path}: not an onboard step (format {meta.get('format')!r}, expected {STEP_FORMAT!r})"
        )
    loader = package.loader
    return (lambda *xs: loader.run(list(xs))), meta
