"""`GliderClusterEnv`: B independent clusters of N gliding aircraft as one batched TorchRL env.

Keys (B = clusters, N = aircraft):
    ("agents", "observation")  [B, N, obs_dim]  each aircraft's own onboard observation (env.observation)
    ("agents", "datalink")     [B, N, D]        every other aircraft's track and intent (with datalink=True)
    ("agents", "neighbor_index") [B, N, k]      which aircraft fill the observation's neighbour slots (critics)
    ("agents", "action")       [B, N, 1]        normalised yaw acceleration in [-1, 1] (u = a u_max)
    ("agents", "reward")       [B, N, 1]        K1 r_d + K2 r_u + r_f + r_a (Eqs. 8, 10 and r_a)
    ("agents", "done"/"terminated") [B, N, 1]   True at t = t_f for every aircraft
    ("agents", "info", ...)    [B, N, 1]        reward terms and episode metrics, for logging
    "done"/"terminated"        [B, 1]

The env is the world: physics, reward and what each aircraft senses. The onboard layers that rewrite an
action before it is flown (geofence, planner switch) are TorchRL transforms around it (`glider_torchrl.safety`).
Everything is tensor arithmetic over [B, N]: no Python loop over clusters or aircraft.
"""
from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..checks import ConfigError, from_mapping
from ..sim import dynamics, scenario
from ..sim.config import ScenarioConfig, WindConfig
from ..sim.wind import WindField
from . import observation, reward
from .reward import RewardConfig

# the env's agent-grouped keys (B clusters, N aircraft)
OBS, DATALINK, ACTION = ("agents", "observation"), ("agents", "datalink"), ("agents", "action")
NEIGHBOR_INDEX = ("agents", "neighbor_index")
INFO_KEYS = ("r_d", "r_u", "r_f", "r_a", "distance_km", "path_error_km", "min_separation_km", "collisions",
             "collided", "out_of_area")


def closest_pairs(x, y, diag_inf, radius: float, x0=None, y0=None):
    """Pair geometry of every cluster, laid out [other j, cluster b, aircraft i]: the offsets rx, ry = p_j - p_i
    and distances pd (m, inf for an aircraft and itself) at (x, y), the distance of each aircraft to its nearest
    other one [B, N] and the pairs closer than `radius` [N, B, N]. With the positions x0, y0 at the start of
    the step, the last two are taken over the whole step: the closest approach of the relative motion on a
    straight line between the decision instants (at Mach 2 a pair closes up to 2.7 km in a 2 s step, so a
    check at the instants alone could miss a pass through the radius; the true paths bend off that line by
    under 20 m)."""
    rx = x.t().unsqueeze(-1) - x.unsqueeze(0)  # [j, b, i]: x_j - x_i
    ry = y.t().unsqueeze(-1) - y.unsqueeze(0)
    pd = torch.hypot(rx, ry) + diag_inf
    if x0 is None:
        return rx, ry, pd, pd.amin(0), pd < radius
    rx0 = x0.t().unsqueeze(-1) - x0.unsqueeze(0)
    ry0 = y0.t().unsqueeze(-1) - y0.unsqueeze(0)
    drx, dry = rx - rx0, ry - ry0
    s = (-(rx0 * drx + ry0 * dry) / (drx * drx + dry * dry).clamp_min(1e-6)).clamp(0.0, 1.0)
    closest = torch.hypot(rx0 + s * drx, ry0 + s * dry) + diag_inf
    return rx, ry, pd, closest.amin(0), closest < radius


def make_specs(B: int, N: int, obs_dim: int, k: int, datalink, dev):
    """Observation, action, reward and done specs of B clusters of N aircraft, agent-grouped."""
    info = Composite({key: Unbounded(shape=(B, N, 1), device=dev) for key in INFO_KEYS}, shape=(B, N), device=dev)
    agents = dict(observation=Unbounded(shape=(B, N, obs_dim), device=dev), info=info)
    if k > 0:  # which aircraft fill the neighbour slots (for critics, not actors)
        agents["neighbor_index"] = Unbounded(shape=(B, N, k), dtype=torch.long, device=dev)
    if datalink is not None:
        agents["datalink"] = Unbounded(shape=(B, N, datalink.width), device=dev)
    group = lambda **v: Composite(agents=Composite(**v, shape=(B, N), device=dev), shape=(B,), device=dev)  # noqa: E731
    flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool, device=dev)  # noqa: E731
    done = Composite(done=flag(B, 1), terminated=flag(B, 1),
                     agents=Composite(done=flag(B, N, 1), terminated=flag(B, N, 1), shape=(B, N), device=dev),
                     shape=(B,), device=dev)
    return (group(**agents), group(action=Bounded(-1.0, 1.0, shape=(B, N, 1), device=dev)),
            group(reward=Unbounded(shape=(B, N, 1), device=dev)), done)


def reset_mask(tensordict: TensorDictBase | None, batch: int, device) -> torch.Tensor:
    """[B] bool: the clusters a reset call resets (all where it names none), from "_reset" or
    ("agents", "_reset")."""
    mask = None
    if tensordict is not None:
        for key in ("_reset", ("agents", "_reset")):
            m = tensordict.get(key, None)
            if m is not None:
                m = m.reshape(batch, -1).any(-1)
                mask = m if mask is None else mask | m
    return torch.ones(batch, dtype=torch.bool, device=device) if mask is None else mask


SUBSTEPS = 1  # RK4 substeps per decision: the heading turns <= 0.09 rad per step, one RK4 step is mm-accurate


class GliderClusterEnv(EnvBase):
    batch_locked = True

    def __init__(self, env: ScenarioConfig | dict | None = None, wind: WindConfig | dict | None = None,
                 reward_cfg: RewardConfig | dict | None = None, device="cpu", seed: int | None = None,
                 datalink: bool = False):
        """datalink: also emit ("agents", "datalink"), every other aircraft's track and intent (what the
        onboard planner switch reads; `glider_torchrl.safety.flight_env` asks for it)."""
        self.cfg = from_mapping(ScenarioConfig, env or {}).validate()
        self.wind_cfg = from_mapping(WindConfig, wind or {}).validate()
        self.reward_cfg = from_mapping(RewardConfig, reward_cfg or {}).validate()
        c = self.cfg
        self.n_agents = int(c.agents)
        B, N = int(c.clusters), self.n_agents
        super().__init__(batch_size=torch.Size([B]), device=torch.device(device))
        self.layout = observation.observation_layout(c)
        self.obs_dim = self.layout.width
        self.datalink = observation.datalink_layout(c) if datalink else None
        self.max_steps = c.steps
        self.r_max = c.yaw_rate_max
        self.rng = torch.Generator(device=self.device)
        self.rng.manual_seed(0 if seed is None else int(seed))
        self.wind = WindField(self.wind_cfg, B, self.device)
        scenario.path_window(c, self.wind_cfg)  # fails early on an empty geometry
        specs = make_specs(B, N, self.obs_dim, int(c.neighbors), self.datalink, self.device)
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = specs
        self._alloc_state(B, N)
        self.recording: list[dict] | None = [] if c.record else None
        # env.compile: fuse the whole step into one graph with torch.compile (one-off compile cost)
        self._advance = self._advance_first_compiled if c.compile else self._advance_impl
        # a trial draw: fails at construction when the geometry leaves no reachable target
        trial = torch.Generator(device=self.device)
        trial.manual_seed(12345)
        scenario.sample(c, self.wind_cfg, min(B, 8), trial, self.device)

    # ------------------------------------------------------------------ specs and state
    def _alloc_state(self, B: int, N: int) -> None:
        z = lambda *s: torch.zeros(*s, device=self.device)  # noqa: E731
        self.x, self.y, self.z, self.phi, self.r = z(B, N), z(B, N), z(B, N), z(B, N), z(B, N)
        self.xf, self.yf = z(B, N), z(B, N)
        self.a_prev, self.d_prev = z(B, N), z(B, N)
        self.min_sep = z(B, N)  # m, running minimum distance to the nearest other aircraft (over time)
        # pair matrices are laid out [other j, cluster b, aircraft i]: a reduction over the other
        # aircraft is then over the leading axis, many times cheaper on CPU than over a short last axis
        self.pair_hit = torch.zeros(N, B, N, dtype=torch.bool, device=self.device)
        self._diag_inf = torch.zeros(N, 1, N, device=self.device)
        self._diag_inf[torch.arange(N), 0, torch.arange(N)] = float("inf")
        self._slot = torch.arange(N, device=self.device, dtype=torch.float32).view(N, 1, 1)  # float: amin is slow on int
        self._wind_cache = None  # wind at the current state, reused as the first RK4 stage
        self.out = torch.zeros(B, N, dtype=torch.bool, device=self.device)
        self.t = torch.zeros(B, dtype=torch.long, device=self.device)  # decisions taken

    # ------------------------------------------------------------------ scenario
    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))

    def sample_scenario(self, mask: torch.Tensor | None = None) -> dict:
        """Draw initial conditions, targets and wind fields for the clusters in mask (all by default),
        as a dict of [B, ...] tensors (entries of clusters outside mask are unspecified)."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        scn = scenario.sample(self.cfg, self.wind_cfg, int(mask.sum()), self.rng, self.device)
        full = {k: torch.zeros(B, self.n_agents, device=self.device) for k in scn}
        for k, v in scn.items():
            full[k][mask] = v
        # draw into the live field (it holds the parameter tensors), copy the draw out, then put the
        # current field back: sampling must not change the wind of the episode in progress
        current = {k: v.clone() for k, v in self.wind.params().items()}
        self.wind.sample(mask, self.rng)
        full.update({"wind_" + k: v.clone() for k, v in self.wind.params().items()})
        self.wind.load(current)
        return full

    def load_scenario(self, scn: dict, mask: torch.Tensor | None = None) -> TensorDictBase:
        """Set the clusters in mask (all by default) to the initial state of scenario `scn`
        (as returned by sample_scenario, or sliced from one) and return the reset observation."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        self.wind.load({k[5:]: v for k, v in scn.items() if k.startswith("wind_")}, mask)
        self.x[mask], self.y[mask], self.phi[mask] = scn["x0"][mask], scn["y0"][mask], scn["phi0"][mask]
        self.xf[mask], self.yf[mask] = scn["xf"][mask], scn["yf"][mask]
        self.z[mask] = self.cfg.z0
        self.r[mask] = 0.0
        self.a_prev[mask] = 0.0
        self.t[mask] = 0
        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)
        d = reward.path_error_km(self.z, dist_km, self.cfg.v_xy, self.cfg.v_z)
        self.d_prev[mask] = d[mask]
        sep = self._separation()[0]  # N == 1: inf
        self.min_sep[mask] = sep[mask]
        self.pair_hit[:, mask] = False
        self.out[mask] = False
        if self.recording is not None and bool(mask.all()):
            self.recording = []
            self._record(torch.zeros_like(self.x))
        zero = torch.zeros(B, self.n_agents, device=self.device)
        terms = {"r_d": zero, "r_u": zero, "r_f": zero, "r_a": zero}
        wind = self._wind_now()
        self._wind_cache = (self._wind_key(), wind)
        return self._pack(self._outputs(terms, dist_km, d, zero.bool(), wind=wind), with_reward=False)

    # ------------------------------------------------------------------ TorchRL hooks
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = reset_mask(tensordict, self.batch_size[0], self.device)
        return self.load_scenario(self.sample_scenario(mask), mask)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        a = tensordict.get(ACTION)
        if a.shape != (B, N, 1):
            raise ValueError(f"('agents', 'action') has shape {tuple(a.shape)}; expected {(B, N, 1)} "
                             f"(clusters, agents, 1) with values in [-1, 1]")
        a = a.squeeze(-1).to(self.x.dtype).clamp(-1.0, 1.0)
        out, wind = self._advance(a, self._cached_wind())
        self._wind_cache = (self._wind_key(), wind)  # outside the (optionally compiled) pure step
        if self.recording is not None:
            self._record(a)
        return self._pack(out, with_reward=True)

    def _advance_first_compiled(self, a, wind_start):
        """First step with env.compile=true: compile _advance_impl (inductor needs a C++ compiler on
        CPU); where compiling fails, warn once and go on in eager mode, which gives the same numbers."""
        compiled = torch.compile(self._advance_impl, dynamic=False)
        try:
            out = compiled(a, wind_start)
        except Exception as e:  # noqa: BLE001  (any backend failure: missing compiler, unsupported op)
            warnings.warn(f"env.compile=true but torch.compile failed ({type(e).__name__}: {e}); "
                          f"stepping in eager mode", RuntimeWarning, stacklevel=3)
            self._advance = self._advance_impl
            return self._advance_impl(a, wind_start)
        self._advance = compiled
        return out

    def _advance_impl(self, a: torch.Tensor, wind_start) -> tuple[dict, tuple]:
        """One decision for every aircraft of every cluster: Eq. 1, the reward terms, the next
        observation; also returns the wind at the new state. Pure tensor code (compiled as one graph
        with env.compile=true). wind_start: the wind at the current state, or None to evaluate it."""
        c, rc = self.cfg, self.reward_cfg
        B, N = self.batch_size[0], self.n_agents
        u = a * c.u_max  # rad/s^2
        t0 = (self.t.to(self.x.dtype) * c.dt).unsqueeze(-1)  # s, [B, 1]
        x0, y0 = self.x, self.y
        self.x, self.y, self.phi, self.r = dynamics.step(
            self.x, self.y, self.phi, self.r, u, t0, c.dt, SUBSTEPS, c.v_xy, self.r_max, self.wind,
            wind_start=wind_start)
        self.phi = dynamics.wrap_angle(self.phi)
        self.t = self.t + 1
        self.z = (c.z0 - c.v_z * c.dt * self.t.to(self.x.dtype)).clamp_min(0.0).unsqueeze(-1).expand(B, N).clone()
        done = (self.t >= self.max_steps).unsqueeze(-1).expand(B, N)

        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)  # Eq. 4
        d = reward.path_error_km(self.z, dist_km, c.v_xy, c.v_z)  # Eq. 5
        r_d = reward.path_reward(d, self.d_prev, rc)  # Eq. 6
        r_u = reward.control_reward(a, self.a_prev)  # Eq. 7
        r_f = torch.where(done, reward.terminal_reward(dist_km, rc), torch.zeros_like(d))  # Eqs. 9-10
        sep, close = self._separation(x0, y0)
        outside = ((self.x - 0.5 * c.space_x).abs() > 0.5 * c.space_x) | ((self.y - 0.5 * c.space_y).abs() > 0.5 * c.space_y)
        r_a = reward.safety_penalty(sep < c.collision_radius, outside, rc)  # nearest closer than the radius
        self.min_sep = torch.minimum(self.min_sep, sep)
        self.pair_hit = self.pair_hit | close
        self.out = self.out | outside
        self.d_prev, self.a_prev = d, a
        total = rc.K1 * r_d + rc.K2 * r_u + r_f + r_a  # Eq. 8 plus r_f and r_a
        wind = self._wind_now()
        terms = {"r_d": r_d, "r_u": r_u, "r_f": r_f, "r_a": r_a}
        return self._outputs(terms, dist_km, d, done, total, wind), wind

    # ------------------------------------------------------------------ helpers
    def _separation(self, x0=None, y0=None):
        """Nearest-neighbour distance [B, N] (m) and pairs inside the collision radius [N, B, N], over the
        step from (x0, y0) where given (`closest_pairs`); caches the current pair offsets for the observation."""
        self._rx, self._ry, self._pd, sep, close = closest_pairs(self.x, self.y, self._diag_inf,
                                                                 self.cfg.collision_radius, x0, y0)
        return sep, close

    def _cached_wind(self):
        """Wind (m/s) at the current positions and time, as last evaluated for the observation, or
        None when the state or the field changed since (tracked by the tensors' version counters)."""
        key = self._wind_key()
        return self._wind_cache[1] if self._wind_cache is not None and self._wind_cache[0] == key else None

    def _wind_key(self):
        w = self.wind
        return (id(self.x), id(self.y), self.x._version, self.y._version, self.t._version, id(self.t),
                w.mean._version, w._amp._version, w._k._version, w._omega._version, w._psi._version)

    def _wind_now(self):
        """Wind (m/s) at every aircraft's current position and time."""
        return self.wind(self.x, self.y, (self.t.to(self.x.dtype) * self.cfg.dt).unsqueeze(-1))

    def _ground_velocity(self, wind=None):
        wx, wy = self._wind_now() if wind is None else wind
        return self.cfg.v_xy * torch.cos(self.phi) + wx, self.cfg.v_xy * torch.sin(self.phi) + wy, wx, wy

    def _outputs(self, terms, dist_km, d, done, total=None, wind=None) -> dict:
        info = dict(terms)
        collisions = self.pair_hit.sum(0).to(d.dtype)  # other aircraft met so far
        info.update(distance_km=dist_km, path_error_km=d, min_separation_km=self.min_sep / 1000.0,
                    collisions=collisions, collided=(collisions > 0).to(d.dtype),
                    out_of_area=self.out.to(d.dtype))
        wx, wy = self._wind_now() if wind is None else wind
        cphi, sphi = torch.cos(self.phi), torch.sin(self.phi)  # once per step, for every feature
        s = dict(x=self.x, y=self.y, z=self.z, phi=self.phi, r=self.r, xf=self.xf, yf=self.yf, a_prev=self.a_prev,
                 cphi=cphi, sphi=sphi, gvx=self.cfg.v_xy * cphi + wx, gvy=self.cfg.v_xy * sphi + wy, dist_km=dist_km)
        pairs = dict(rx=self._rx, ry=self._ry, pd=self._pd, slot=self._slot)
        obs, self._neighbor_index = observation.encode(self.cfg, s, pairs, self.r_max)
        out = {"info": {k: v.unsqueeze(-1) for k, v in info.items()}, "observation": obs, "done": done.unsqueeze(-1)}
        if self.datalink is not None:
            out["datalink"] = observation.encode_datalink(self.cfg, s, pairs, self.r_max)
        if total is not None:
            out["reward"] = total.unsqueeze(-1)
        return out

    def _pack(self, out: dict, with_reward: bool) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        done = out["done"]
        agents = {"observation": out["observation"], "info": TensorDict(out["info"], batch_size=(B, N)),
                  "done": done.clone(), "terminated": done.clone()}
        if int(self.cfg.neighbors) > 0:
            agents["neighbor_index"] = self._neighbor_index
        if "datalink" in out:
            agents["datalink"] = out["datalink"]
        if with_reward:
            agents["reward"] = out["reward"]
        root_done = done.all(-2)
        return TensorDict({"agents": TensorDict(agents, batch_size=(B, N)), "done": root_done,
                           "terminated": root_done.clone()}, batch_size=(B,), device=self.device)

    def _record(self, a) -> None:
        gvx, gvy, wx, wy = self._ground_velocity(self._cached_wind())
        self.recording.append({
            "position": torch.stack([self.x, self.y, self.z], -1).cpu(), "heading": self.phi.cpu(),
            "yaw_rate": self.r.cpu(), "action": a.cpu(), "wind": torch.stack([wx, wy], -1).cpu()})

    def trajectory(self) -> dict:
        """Recorded steps stacked on a time axis: position [T+1, B, N, 3] (m), heading (rad),
        yaw_rate (rad/s), action (normalised; entry t is the action that led to state t, entry 0 is 0),
        wind [T+1, B, N, 2] (m/s, at each aircraft), target [B, N, 2] (m), dt (s)."""
        if self.recording is None:
            raise ConfigError("env.record=false: construct the env with env.record=true to keep trajectories")
        out = {k: torch.stack([s[k] for s in self.recording]) for k in self.recording[0]}
        out["target"] = torch.stack([self.xf, self.yf], -1).cpu()
        out["dt"] = self.cfg.dt
        return out
