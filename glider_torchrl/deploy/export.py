"""The deterministic actor, exported for an onboard computer: ONNX (torch.onnx.export, dynamo=True) or an
AOTInductor package (torch.export, then torch._inductor.aoti_compile_and_package).

What is exported is one aircraft's policy as a plain graph: observation [n, obs_dim] (and, for actors that
read it, the conflict map [n, map width]) -> action [n, 1], the normalised yaw acceleration u / u_max in
[-1, 1]. Its input standardisation and tanh bound are inside the graph. With parameter-shared actors the rows
are any n aircraft (one onboard computer runs n = 1); with one network per aircraft the rows are the N
aircraft of the cluster, in callsign order. The file's metadata (`metadata`) names the observation layout,
the scenario constants its features are scaled by, and the action's meaning.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import torch
from torch import nn

from ..checks import from_mapping
from ..env.cluster import GliderClusterEnv
from ..env.reward import RewardConfig
from ..guidance.conflict_map import choice_action
from ..keys import MAP, OBS
from ..onboard.stack import flight_stack
from ..rl.checkpoint import CheckpointError, flown_onboard, load_actors, resolve_checkpoint
from ..rl.models import Actor, PlannerResidual, ResidualActor
from ..sim.config import ScenarioConfig, WindConfig

FORMATS = {"onnx": ".onnx", "pt2": ".pt2"}
METADATA_FORMAT = "glider-torchrl/onboard-actor/v1"
INPUTS = ("observation", "conflict_map")


class OnboardActor(nn.Module):
    """A trained Actor (or ResidualActor) as a plain torch module, MultiAgentMLP unrolled: the exporters see Linear
    layers only."""

    def __init__(self, actor: Actor | ResidualActor | PlannerResidual):
        super().__init__()
        self.planner = isinstance(actor, PlannerResidual)
        if self.planner:  # the correction alone: its base is the planner's action in the map
            self.shared, self.nets = bool(actor.mlp.share_params), None
            self.residual = _plain_nets(actor.mlp, self.shared)
            self.authority, self.norm = actor.authority, False
            return
        base = actor.base if isinstance(actor, ResidualActor) else actor
        self.shared = bool(base.mlp.share_params)
        self.nets = _plain_nets(base.mlp, self.shared)
        self.residual = _plain_nets(actor.residual, self.shared) if isinstance(actor, ResidualActor) else None
        self.authority = float(getattr(actor, "authority", 0.0))
        self.norm = base.norm
        if self.norm:
            self.register_buffer("loc", base.loc.detach().clone())
            self.register_buffer("scale", base.scale.detach().clone())

    @staticmethod
    def _run(nets: nn.ModuleList, x: torch.Tensor, shared: bool) -> torch.Tensor:
        if shared:
            return nets[0](x)
        return torch.stack([net(x[..., i, :]) for i, net in enumerate(nets)], -2)

    def forward(self, observation: torch.Tensor, conflict_map: torch.Tensor | None = None) -> torch.Tensor:
        x = Actor.features(observation, conflict_map)
        if self.planner:  # models.PlannerResidual
            base = choice_action(conflict_map).unsqueeze(-1)
            return (base + self.authority * torch.tanh(self._run(self.residual, x, self.shared))).clamp(-1.0, 1.0)
        if self.norm:
            x = (x - self.loc) / self.scale
        a = torch.tanh(self._run(self.nets, x, self.shared))
        if self.residual is not None:  # models.ResidualActor
            a = (a + self.authority * torch.tanh(self._run(self.residual, x, self.shared))).clamp(-1.0, 1.0)
        return a


def _plain_nets(mlp, shared: bool) -> nn.ModuleList:
    nets = []
    for i in range(1 if shared else mlp.n_agents):
        net = _plain_copy(mlp._empty_net)
        net.load_state_dict((mlp.params if shared else mlp.params[i]).flatten_keys(".").to_dict())
        nets.append(net)
    return nn.ModuleList(nets)


def _plain_copy(meta_net: nn.Module) -> nn.Module:
    """The same layers as torchrl's MLP (Linear and activations in sequence), with real parameters."""
    layers = [nn.Linear(m.in_features, m.out_features) if isinstance(m, nn.Linear) else type(m)() for m in meta_net]
    return nn.Sequential(*layers)


def metadata(payload: dict, source: str, fmt: str) -> dict[str, str]:
    """String key -> string value (what ONNX metadata_props and AOTInductor package metadata hold)."""
    spec, env = payload["actor"], payload["env"]
    shared = bool(spec["share_params"])
    plans = int(spec.get("map_plans", 0))
    inputs = [{"name": "observation", "shape": ["n", int(spec["obs_dim"])], "dtype": "float32"}]
    if plans:
        inputs.append(
            {
                "name": "conflict_map",
                "shape": ["n", plans],
                "dtype": "float32",
                "layout": "conflict depth (km) of each of the planner's turn-on plans, then each plan's "
                "regret (its cost above the cheapest, capped): glider_torchrl.guidance.conflict_map",
            }
        )
    return {
        "format": METADATA_FORMAT,
        "export": fmt,
        "source": source,
        "algo": str(payload.get("algo")),
        "episodes": str(payload.get("episodes")),
        "rows": "any number of aircraft, each on its own observation"
        if shared
        else f"the {spec['n_agents']} aircraft of the cluster, in callsign order (one network each)",
        "shared": json.dumps(shared),
        "inputs": json.dumps(inputs),
        "observation_layout": json.dumps(payload["layout"]),
        "layout_signature": str(payload.get("layout_signature")),
        "action": json.dumps(
            {
                "name": "action",
                "shape": ["n", 1],
                "meaning": "normalised yaw acceleration u/u_max in [-1, 1]",
                "u_max_rad_s2": env.get("u_max"),
                "decision_interval_s": env.get("dt"),
            }
        ),
        "scenario": json.dumps(env),
        "onboard": json.dumps(payload.get("onboard")),
    }


def example_inputs(spec: dict, n: int = 4) -> tuple[torch.Tensor, ...]:
    """Random inputs of the exported graph's shapes, for tracing (values do not matter)."""
    g = torch.Generator().manual_seed(0)
    rows = n if spec["share_params"] else int(spec["n_agents"])
    xs = [torch.randn(rows, int(spec["obs_dim"]), generator=g)]
    if int(spec.get("map_plans", 0)):
        xs.append(torch.rand(rows, int(spec["map_plans"]), generator=g))
    return tuple(xs)


def _dynamic_shapes(spec: dict, count: int):
    if not spec["share_params"]:
        return None
    rows = torch.export.Dim("n", min=1, max=4096)
    return tuple({0: rows} for _ in range(count))


def export_actor(checkpoint, fmt: str, out: Path | None = None) -> Path:
    """Write the checkpoint's deterministic actor as `fmt` (onnx | pt2); returns the file written. out defaults
    to actor.onnx / actor.pt2 beside the checkpoint. The file appears whole or not at all."""
    if fmt not in FORMATS:
        raise CheckpointError(f"format={fmt!r}: expected one of {sorted(FORMATS)}")
    file = resolve_checkpoint(checkpoint)
    actor, payload = load_actors(file)
    module = OnboardActor(actor.module).eval()
    spec = payload["actor"]
    args = example_inputs(spec)
    names = list(INPUTS[: len(args)])
    meta = metadata(payload, str(file), fmt)
    out = Path(out) if out else file.parent / f"actor{FORMATS[fmt]}"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(dir=out.parent, prefix=".export-"))
    tmp = tmp_dir / out.name
    try:
        with torch.no_grad():
            if fmt == "onnx":
                program = torch.onnx.export(
                    module,
                    args,
                    input_names=names,
                    output_names=["action"],
                    dynamic_shapes=_dynamic_shapes(spec, len(args)),
                    dynamo=True,
                    external_data=False,
                )
                program.model.metadata_props.update(meta)
                program.save(str(tmp), external_data=False)
            else:
                from torch._inductor import aoti_compile_and_package

                ep = torch.export.export(module, args, dynamic_shapes=_dynamic_shapes(spec, len(args)))
                aoti_compile_and_package(ep, package_path=str(tmp), inductor_configs={"aot_inductor.metadata": meta})
        tmp.replace(out)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return out


def read_metadata(path) -> dict[str, str]:
    """The metadata written by export_actor, from an .onnx file (needs onnx) or a .pt2 package."""
    path = Path(path)
    if path.suffix == ".onnx":
        import onnx

        return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return dict(torch._inductor.aoti_load_package(str(path)).get_metadata())


def load_exported(path):
    """A callable (numpy-free): inputs as torch tensors -> action tensor [n, 1]. ONNX runs on onnxruntime."""
    path = Path(path)
    if path.suffix == ".onnx":
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        names = [i.name for i in sess.get_inputs()]

        def run(*xs):
            out = sess.run(None, {n: x.detach().cpu().numpy() for n, x in zip(names, xs)})[0]
            return torch.from_numpy(out)

        return run
    loader = torch._inductor.aoti_load_package(
        str(path)
    ).loader  # its run() skips the pytree wrapping, a large share of a call
    return lambda *xs: loader.run(list(xs))[0]


@torch.no_grad()
def recorded_inputs(
    checkpoint, agents: int | None = None, clusters: int = 2, seed: int = 0, compile: bool = False
) -> tuple[torch.Tensor, ...]:
    """What the actors read in flight: their observations (and conflict maps) over `clusters` rounds of their own
    scenario at `agents` aircraft (default: the trained size), flown by them in the default flight (gusty wind
    up to 30 m/s), one cluster-decision per row: [M, N, obs_dim] (and [M, N, map width])."""
    actor, payload = load_actors(checkpoint, agents=agents)
    saved = dict(payload["env"]) | {"clusters": int(clusters), "record": False}
    if agents is not None:
        saved["agents"] = int(agents)
    scn = from_mapping(ScenarioConfig, saved, ignore_unknown=True)
    onboard = flown_onboard(payload, compile=compile)
    env = flight_stack(
        GliderClusterEnv(scn, WindConfig(), RewardConfig(), seed=seed, datalink=onboard.datalink), onboard
    )
    td = env.rollout(env.base_env.max_steps, actor, break_when_any_done=False)
    return tuple(td[k].flatten(0, 1).float() for k in (OBS, MAP)[: len(actor.in_keys)])
