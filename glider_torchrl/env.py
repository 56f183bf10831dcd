"""`GliderClusterEnv`: B independent clusters of N gliding aircraft as one batched TorchRL env.

Keys (B = clusters, N = aircraft):
    ("agents", "observation")  [B, N, obs_dim]  each aircraft's own onboard observation
    ("agents", "action")       [B, N, 1]        normalised yaw acceleration in [-1, 1] (u = a u_max)
    ("agents", "reward")       [B, N, 1]        r_t + r_f + r_a (Eqs. 8, 10 and r_a) + r_s (our safety shaping)
    ("agents", "done"/"terminated") [B, N, 1]   True at t = t_f for every aircraft
    ("agents", "info", ...)    [B, N, 1]        reward terms and episode metrics, for logging
    "done"/"terminated"        [B, 1]

Everything is tensor arithmetic over [B, N]: no Python loop over clusters or aircraft.
"""
from __future__ import annotations

import hashlib
import warnings
from dataclasses import replace

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import dynamics, reward, scenario
from .config import ConfigError, EnvConfig, RewardConfig, WindConfig, from_mapping
from .wind import WindField

WIND_SCALE = 30.0  # m/s, fixed normalisation of the wind cue (independent of wind.max)
EXCESS_SCALE = 10000.0  # m, normalisation of the range excess
ARC_RATE_CLIP = 3.0  # units of r_max, largest arc turn rate observed (keeps the feature of order one)
ARC_KP = 4.6  # 1/rad, flight-director gain: a heading error closes in about 5 s (1 / (5 s * r_max))

INFO_KEYS = ("r_d", "r_u", "r_f", "r_a", "r_s", "distance_km", "path_error_km",
             "min_separation_km", "collisions", "collided", "out_of_area")


# features for the onboard shield only (env.neighbor_intent): the learned policies read the layout before them
DATALINK_ONLY = ("neighbor_target_xy", "neighbor_precedes")


def observation_layout(cfg: EnvConfig) -> list[tuple[str, int]]:
    """Names and sizes of the observation features, in order."""
    layout = [
        ("position_xyz", 3), ("heading_cos_sin", 2), ("v_z", 1), ("target_xy", 2), ("yaw_rate", 1),
        ("ground_velocity", 2), ("target_body", 2), ("distance", 1), ("los_cos_sin", 2),
        ("range_excess", 1), ("time_to_go", 1), ("previous_action", 1),
    ]
    if cfg.wind_cue:
        layout += [("wind_cue", 2), ("aim_body", 2), ("aim_excess", 1)]
    if cfg.arc_features:
        layout += [("arc_heading_error", 2), ("arc_turn_rate", 1), ("arc_command", 2)]
    if cfg.neighbors > 0:
        layout += [("neighbor_rel_pos", 2 * cfg.neighbors), ("neighbor_rel_vel", 2 * cfg.neighbors),
                   ("neighbor_distance", cfg.neighbors), ("neighbor_yaw_rate", cfg.neighbors)]
        if cfg.conflict_features:
            layout += [("neighbor_cpa_body", 2 * cfg.neighbors), ("neighbor_t_cpa", cfg.neighbors)]
    if cfg.edge_features:
        layout += [("edge_distance", 1), ("edge_bearing_cos_sin", 2)]
    if cfg.neighbors > 0 and cfg.neighbor_intent:  # last: an actor trained without it reads the prefix
        layout += [("neighbor_target_xy", 2 * cfg.neighbors), ("neighbor_precedes", cfg.neighbors)]
    return layout


def shield_switch_gains(cfg: EnvConfig) -> dict:
    """The classical law's gains of env.shield's planner switch (empty when it is off): neighbours on
    their intent (the law to their own targets) where the datalink carries it, and each conflict kept on
    the side the nominal paths pass."""
    if cfg.shield_switch_m <= 0:
        return {}
    return dict(switch=1.0, avoid_m=cfg.shield_switch_m, avoid_horizon_s=cfg.shield_switch_s,
                avoid_intent=float(cfg.neighbor_intent), avoid_sense=1.0)


def layout_slices(layout) -> tuple[dict[str, slice], int]:
    """Where each named feature block sits in the observation's last axis, and the total width."""
    out, i = {}, 0
    for name, size in layout:
        out[name] = slice(i, i + size)
        i += size
    return out, i


def closest_approach_time(rx, ry, rvx, rvy) -> torch.Tensor:
    """s, >= 0: when a relative position (rx, ry) (m) moving on a straight line at (rvx, rvy) (m/s)
    comes closest to the origin (0 for a pair already drawing apart)."""
    return (-(rx * rvx + ry * rvy) / (rvx * rvx + rvy * rvy).clamp_min(1e-6)).clamp(min=0.0)


def layout_signature(layout) -> str:
    return hashlib.sha1(repr(list(map(tuple, layout))).encode()).hexdigest()[:12]


class GliderClusterEnv(EnvBase):
    batch_locked = True

    def __init__(self, env: EnvConfig | dict | None = None, wind: WindConfig | dict | None = None,
                 reward_cfg: RewardConfig | dict | None = None, device="cpu", seed: int | None = None):
        self.cfg = from_mapping(EnvConfig, env or {}).validate()
        self.wind_cfg = from_mapping(WindConfig, wind or {}).validate()
        self.reward_cfg = from_mapping(RewardConfig, reward_cfg or {}).validate()
        c = self.cfg
        self.n_agents = int(c.agents)
        B, N = int(c.clusters), self.n_agents
        super().__init__(batch_size=torch.Size([B]), device=torch.device(device))
        self.layout = observation_layout(c)
        self.obs_dim = sum(s for _, s in self.layout)
        # what actors and critics read: all but the datalink-only features, which come last
        self.policy_obs_dim = sum(s for n, s in self.layout if n not in DATALINK_ONLY)
        self.max_steps = c.steps
        self.r_max = c.yaw_rate_max
        self.rng = torch.Generator(device=self.device)
        self.rng.manual_seed(0 if seed is None else int(seed))
        self.wind = WindField(self.wind_cfg, B, self.device)
        scenario.path_window(c, self.wind_cfg)  # fails early on an empty geometry
        self._make_specs(B, N)
        self._alloc_state(B, N)
        self.recording: list[dict] | None = [] if c.record else None
        # env.compile: fuse the whole step into one graph with torch.compile (one-off compile cost)
        self._advance = self._advance_first_compiled if c.compile else self._advance_impl
        # env.shield: the onboard safety layers of the classical law (escape reflex, separation layer,
        # geofence) act on every policy's action before it is flown (imported here: baseline imports env)
        self._shield = None
        # the planner switch may see more neighbours on its datalink than the policy's observation shows
        k_dl = N - 1 if int(c.shield_neighbors) < 0 else int(c.shield_neighbors)
        self._shield_k = k_dl if (c.shield and c.shield_switch_m > 0 and k_dl > int(c.neighbors)) else 0
        self.shield_layout = observation_layout(replace(c, neighbors=self._shield_k)) if self._shield_k else self.layout
        if c.shield:
            from .baseline import RangeExcessGuidance

            self._shield = RangeExcessGuidance(c, self.shield_layout, fence_m=c.shield_fence_m, fence_s=c.shield_fence_s,
                                               escape_m=c.shield_escape_m, sep_m=c.shield_sep_m,
                                               dc_m=c.shield_dc_m, dc_horizon_s=c.shield_dc_s,
                                               **shield_switch_gains(c))
            if c.shield_compile and c.shield_switch_m > 0:
                self._shield.compile()
        # a trial draw: fails at construction when the geometry leaves no reachable target
        trial = torch.Generator(device=self.device)
        trial.manual_seed(12345)
        scenario.sample(c, self.wind_cfg, min(B, 8), trial, self.device)

    # ------------------------------------------------------------------ specs and state
    def _make_specs(self, B: int, N: int) -> None:
        dev = self.device
        info = Composite({k: Unbounded(shape=(B, N, 1), device=dev) for k in INFO_KEYS}, shape=(B, N), device=dev)
        agents = dict(observation=Unbounded(shape=(B, N, self.obs_dim), device=dev), info=info)
        if int(self.cfg.neighbors) > 0:  # which aircraft fill the neighbour slots (for critics, not actors)
            agents["neighbor_index"] = Unbounded(shape=(B, N, int(self.cfg.neighbors)), dtype=torch.long, device=dev)
        self.observation_spec = Composite(agents=Composite(**agents, shape=(B, N), device=dev), shape=(B,), device=dev)
        self.action_spec = Composite(
            agents=Composite(action=Bounded(-1.0, 1.0, shape=(B, N, 1), device=dev), shape=(B, N), device=dev),
            shape=(B,), device=dev)
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(B, N, 1), device=dev), shape=(B, N), device=dev),
            shape=(B,), device=dev)
        flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool, device=dev)  # noqa: E731
        self.done_spec = Composite(
            done=flag(B, 1), terminated=flag(B, 1),
            agents=Composite(done=flag(B, N, 1), terminated=flag(B, N, 1), shape=(B, N), device=dev),
            shape=(B,), device=dev)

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
        self.switched = torch.zeros(B, N, dtype=torch.bool, device=self.device)  # the planner switch flew it once
        self.t = torch.zeros(B, dtype=torch.long, device=self.device)  # decisions taken

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))

    # ------------------------------------------------------------------ scenario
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
        self.switched[mask] = False
        if self.recording is not None and bool(mask.all()):
            self.recording = []
            self._record(torch.zeros_like(self.x))
        zero = torch.zeros(B, self.n_agents, device=self.device)
        terms = {"r_d": zero, "r_u": zero, "r_f": zero, "r_a": zero, "r_s": zero}
        wind = self._wind_now()
        self._wind_cache = (self._wind_key(), wind)
        return self._pack(self._outputs(terms, dist_km, d, zero.bool(), wind=wind), with_reward=False)

    # ------------------------------------------------------------------ TorchRL hooks
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            root = tensordict.get("_reset", None)
            nested = tensordict.get(("agents", "_reset"), None)
            if root is not None:
                mask = root.reshape(self.batch_size[0], -1).any(-1)
            if nested is not None:
                m = nested.reshape(self.batch_size[0], -1).any(-1)
                mask = m if mask is None else (mask | m)
        if mask is None:
            mask = torch.ones(self.batch_size[0], dtype=torch.bool, device=self.device)
        scn = self.sample_scenario(mask)
        return self.load_scenario(scn, mask)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        a = tensordict.get(("agents", "action"))
        if a.shape != (B, N, 1):
            raise ValueError(f"('agents', 'action') has shape {tuple(a.shape)}; expected {(B, N, 1)} "
                             f"(clusters, agents, 1) with values in [-1, 1]")
        a = a.squeeze(-1).to(self.x.dtype).clamp(-1.0, 1.0)
        overridden = None
        if self._shield is not None:  # each aircraft's layer reads only its own observation (and datalink)
            obs = self._shield_obs if self._shield_k else tensordict.get(("agents", "observation"))
            # env.shield_switch_latch: an aircraft the switch flew once stays with the planner to t_f
            shielded = self._shield.shield(obs.to(a.dtype), a, self.switched if self.cfg.shield_switch_latch else None)
            if self.cfg.shield_switch_m > 0:  # off in the training episodes: nothing to record there
                self.switched = self.switched | self._shield.switched
            overridden = (shielded - a).abs() > 1e-6
            a = shielded
        out, wind = self._advance(a, self._cached_wind())
        if overridden is not None and self.reward_cfg.w_override > 0:  # r_s: the shield had to act
            pay = -self.reward_cfg.w_override * overridden.to(out["reward"].dtype).unsqueeze(-1)
            out["reward"] = out["reward"] + pay
            out["info"]["r_s"] = out["info"]["r_s"] + pay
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
            self.x, self.y, self.phi, self.r, u, t0, c.dt, int(c.substeps), c.v_xy, self.r_max, self.wind,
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
        if rc.w_conflict > 0 or rc.w_edge > 0:  # our shaping ahead of r_a (reward.safety_shaping)
            edge = torch.minimum(torch.minimum(self.x, c.space_x - self.x), torch.minimum(self.y, c.space_y - self.y))
            r_s = reward.safety_shaping(self._predicted_approach(), edge, rc)
        else:
            r_s = torch.zeros_like(d)
        self.min_sep = torch.minimum(self.min_sep, sep)
        self.pair_hit = self.pair_hit | close
        self.out = self.out | outside
        self.d_prev, self.a_prev = d, a
        total = rc.K1 * r_d + rc.K2 * r_u + r_f + r_a + r_s  # Eq. 8 plus r_f, r_a and r_s
        wind = self._wind_now()
        terms = {"r_d": r_d, "r_u": r_u, "r_f": r_f, "r_a": r_a, "r_s": r_s}
        return self._outputs(terms, dist_km, d, done, total, wind), wind

    # ------------------------------------------------------------------ helpers
    def _separation(self, x0=None, y0=None):
        """m: distance of each aircraft to its nearest neighbour [B, N]; pairs closer than the
        collision radius [N, B, N] (other, cluster, aircraft). With the positions x0, y0 at the start
        of the step, both are taken over the whole step: the closest approach of the relative motion
        interpolated on a straight line between the two decision instants (at Mach 2 two aircraft
        close up to 2.7 km in a 2 s step, so a check at the instants alone could miss a pass through
        the radius; the true paths bend off that line by under 20 m). Caches the neighbour offsets
        and distances at the current instant (m, inf for an aircraft and itself) for the observation."""
        self._rx = self.x.t().unsqueeze(-1) - self.x.unsqueeze(0)  # [j, b, i]: x_j - x_i
        self._ry = self.y.t().unsqueeze(-1) - self.y.unsqueeze(0)
        self._pd = torch.hypot(self._rx, self._ry) + self._diag_inf
        if x0 is None:
            return self._pd.amin(0), self._pd < self.cfg.collision_radius
        rx0 = x0.t().unsqueeze(-1) - x0.unsqueeze(0)
        ry0 = y0.t().unsqueeze(-1) - y0.unsqueeze(0)
        drx, dry = self._rx - rx0, self._ry - ry0
        s = (-(rx0 * drx + ry0 * dry) / (drx * drx + dry * dry).clamp_min(1e-6)).clamp(0.0, 1.0)
        closest = torch.hypot(rx0 + s * drx, ry0 + s * dry) + self._diag_inf
        return closest.amin(0), closest < self.cfg.collision_radius

    def _predicted_approach(self) -> torch.Tensor:
        """m, [B, N]: closest approach of each aircraft to its nearest other one if both flew straight
        on from now, within reward.conflict_s (and before t_f). Air velocities: the wind, nearly uniform
        over a few km, drifts a pair alike. Uses the pair offsets cached by _separation."""
        v, rc = self.cfg.v_xy, self.reward_cfg
        vx, vy = v * torch.cos(self.phi), v * torch.sin(self.phi)
        rvx = vx.t().unsqueeze(-1) - vx.unsqueeze(0)  # [j, b, i]: v_j - v_i, m/s
        rvy = vy.t().unsqueeze(-1) - vy.unsqueeze(0)
        horizon = (self.z[:, :1] / self.cfg.v_z).clamp(max=rc.conflict_s).unsqueeze(0)  # s, [1, B, 1]
        tc = torch.minimum(closest_approach_time(self._rx, self._ry, rvx, rvy), horizon)
        return (torch.hypot(self._rx + rvx * tc, self._ry + rvy * tc) + self._diag_inf).amin(0)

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

    def _observation(self, dist_km, wind=None, k: int | None = None) -> torch.Tensor:
        """Each aircraft's observation, with its k nearest neighbours (default env.neighbors; the
        shield's own datalink with env.shield_neighbors)."""
        c = self.cfg
        policy = k is None
        B, N = self.batch_size[0], self.n_agents
        v = c.v_xy
        cphi, sphi = torch.cos(self.phi), torch.sin(self.phi)
        gvx, gvy, wx, wy = self._ground_velocity(wind)
        t_go = self.z / c.v_z  # s, Eq. 3
        path_left = t_go * v  # m
        total = v * c.t_f
        dx, dy = self.xf - self.x, self.yf - self.y
        dist = dist_km * 1000.0

        los = torch.atan2(dy, dx) - self.phi
        # scalar features [B, N], stacked once, in the order of observation_layout
        f = [self.x / c.space_x * 2 - 1, self.y / c.space_y * 2 - 1, self.z / c.z0,
             cphi, sphi, torch.full_like(self.x, c.v_z / v),
             self.xf / c.space_x * 2 - 1, self.yf / c.space_y * 2 - 1, self.r / self.r_max,
             gvx / v, gvy / v,
             (cphi * dx + sphi * dy) / total, (-sphi * dx + cphi * dy) / total,  # target in the body frame
             dist / total, torch.cos(los), torch.sin(los),
             (path_left - dist) / EXCESS_SCALE, t_go / c.t_f, self.a_prev]
        # wind estimate from onboard sensing: ground velocity minus air velocity
        ex, ey = gvx - v * cphi, gvy - v * sphi
        ax, ay = dx - ex * t_go, dy - ey * t_go  # m, aim point that cancels the estimated drift
        aim = torch.hypot(ax, ay)
        if c.wind_cue:
            f += [ex / WIND_SCALE, ey / WIND_SCALE, (cphi * ax + sphi * ay) / total, (-sphi * ax + cphi * ay) / total,
                  (path_left - aim) / EXCESS_SCALE]
        if c.arc_features:
            # the two circular arcs of length path_left that end at the aim point (they burn the range
            # excess exactly; dynamics.arc_half_angle): heading error to the one leaving the line of
            # sight on the left and on the right (rad / pi), and their turn rate 2 v sin(theta) / D
            # (units of r_max, clipped at ARC_RATE_CLIP: beyond the bound an arc is not flyable anyway;
            # the left arc turns clockwise, the right one anticlockwise)
            aim = aim.clamp_min(1.0)
            theta = dynamics.arc_half_angle(path_left / aim)
            eps = torch.atan2(ay, ax) - self.phi
            e_left, e_right = dynamics.wrap_angle(eps + theta), dynamics.wrap_angle(eps - theta)
            rate = (2 * v * torch.sin(theta) / aim / self.r_max).clamp(max=ARC_RATE_CLIP)
            # and the command of a flight director on each arc: a yaw-rate demand ARC_KP e + the arc's
            # own rate (within the bound), tracked by the normalised yaw acceleration
            r_n = self.r / self.r_max
            cmd_left = ((ARC_KP * e_left - rate).clamp(-1.0, 1.0) - r_n).clamp(-1.0, 1.0)
            cmd_right = ((ARC_KP * e_right + rate).clamp(-1.0, 1.0) - r_n).clamp(-1.0, 1.0)
            f += [e_left / torch.pi, e_right / torch.pi, rate, cmd_left, cmd_right]
        blocks = [torch.stack(f, 0)]  # [F0, B, N]
        k = int(c.neighbors) if k is None else int(k)
        if k > 0:
            # k nearest neighbours by k rounds of min over the leading (other-aircraft) axis of the
            # [j, b, i] distance matrix; ties go to the lowest index j
            pd, slot = self._pd, self._slot
            nd, idx = [], []
            for s_ in range(k):  # over neighbour slots (k is small), not over aircraft
                val = pd.amin(0)
                j = torch.where(pd == val, slot, float(N)).amin(0)
                nd.append(val)
                idx.append(j)
                if s_ + 1 < k:
                    pd = torch.where(slot == j, float("inf"), pd)
            idx = torch.stack(idx, 0).long()  # [k, B, N]
            if policy:
                self._neighbor_index = idx.movedim(0, -1)  # [B, N, k]
            pairs = lambda t: torch.gather(t, 0, idx)  # noqa: E731  pair matrix [N, B, N] -> [k, B, N]
            theirs = lambda t: pairs(t.t().unsqueeze(-1).expand(N, B, N))  # noqa: E731  [B, N]: the neighbours' values
            rx, ry = pairs(self._rx), pairs(self._ry)
            rvx, rvy, r_j = theirs(gvx) - gvx, theirs(gvy) - gvy, theirs(self.r)  # m/s; r_j rad/s, their own
            inv = 1.0 / c.neighbor_scale
            bx, by = (cphi * rx + sphi * ry) * inv, (cphi * ry - sphi * rx) * inv  # body frame
            bvx, bvy = (cphi * rvx + sphi * rvy) / v, (cphi * rvy - sphi * rvx) / v
            blocks += [torch.stack([bx, by], 1).reshape(2 * k, B, N), torch.stack([bvx, bvy], 1).reshape(2 * k, B, N),
                       torch.stack(nd, 0) * inv, r_j / self.r_max]
            if c.conflict_features:  # straight-line closest approach on ground velocities, within the horizon
                H = c.conflict_horizon_s
                tc = closest_approach_time(rx, ry, rvx, rvy).clamp(max=H)  # s
                cx, cy = rx + rvx * tc, ry + rvy * tc  # m, world frame
                cs = 1.0 / c.conflict_scale
                cbx = ((cphi * cx + sphi * cy) * cs).clamp(-1.0, 1.0)
                cby = ((cphi * cy - sphi * cx) * cs).clamp(-1.0, 1.0)
                blocks += [torch.stack([cbx, cby], 1).reshape(2 * k, B, N), (tc / H).reshape(k, B, N)]
            if c.neighbor_intent:
                intent = torch.stack([theirs(self.xf / c.space_x * 2 - 1), theirs(self.yf / c.space_y * 2 - 1)], 1)
        if c.edge_features:  # nearest edge of the task space: distance and bearing in the body frame
            gaps = torch.stack([self.x, c.space_x - self.x, self.y, c.space_y - self.y], 0)  # m, [4, B, N]
            gap, side = gaps.min(0)
            ex_, ey_ = [torch.tensor(v, dtype=self.x.dtype, device=self.device)[side] for v in
                        ((-1.0, 1.0, 0.0, 0.0), (0.0, 0.0, -1.0, 1.0))]  # outward normal of that edge
            blocks += [(gap / c.edge_scale).clamp(max=1.0).unsqueeze(0),
                       torch.stack([cphi * ex_ + sphi * ey_, cphi * ey_ - sphi * ex_], 0)]
        if k > 0 and c.neighbor_intent:
            # and whether the neighbour's callsign (aircraft index) comes before this aircraft's: an order
            # both aircraft of a pair read alike, for a rule of who gives way
            precedes = (idx < torch.arange(N, device=idx.device)).to(self.x.dtype)  # [k, B, N]
            blocks += [intent.reshape(2 * k, B, N), precedes]
        # features on a leading axis, viewed as [B, N, F]: far cheaper on CPU than interleaving
        # them into the last axis
        return torch.cat(blocks, 0).movedim(0, -1) if len(blocks) > 1 else blocks[0].movedim(0, -1)

    def _outputs(self, terms, dist_km, d, done, total=None, wind=None) -> dict:
        info = dict(terms)
        collisions = self.pair_hit.sum(0).to(d.dtype)  # other aircraft met so far
        info.update(distance_km=dist_km, path_error_km=d, min_separation_km=self.min_sep / 1000.0,
                    collisions=collisions, collided=(collisions > 0).to(d.dtype),
                    out_of_area=self.out.to(d.dtype))
        out = {"info": {k: v.unsqueeze(-1) for k, v in info.items()}, "observation": self._observation(dist_km, wind),
               "done": done.unsqueeze(-1)}
        if self._shield_k:  # the shield's datalink shows more neighbours than the policy's observation
            out["shield_observation"] = self._observation(dist_km, wind, k=self._shield_k)
        if total is not None:
            out["reward"] = total.unsqueeze(-1)
        return out

    def _pack(self, out: dict, with_reward: bool) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        if "shield_observation" in out:  # kept for the shield's next decision, from the same state
            self._shield_obs = out["shield_observation"]
        done = out["done"]
        agents = {"observation": out["observation"], "info": TensorDict(out["info"], batch_size=(B, N)),
                  "done": done.clone(), "terminated": done.clone()}
        if int(self.cfg.neighbors) > 0:
            agents["neighbor_index"] = self._neighbor_index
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

    def wind_grid(self, cluster: int, t: float, nx: int = 43, ny: int = 31):
        """Wind (m/s) of one cluster on a regular grid over the task space at time t (s), for plots."""
        gx = torch.linspace(0, self.cfg.space_x, nx, device=self.device)
        gy = torch.linspace(0, self.cfg.space_y, ny, device=self.device)
        X, Y = torch.meshgrid(gx, gy, indexing="xy")
        Xb = X.reshape(1, -1).expand(self.batch_size[0], -1)
        Yb = Y.reshape(1, -1).expand(self.batch_size[0], -1)
        wx, wy = self.wind(Xb, Yb, t)
        return X.cpu(), Y.cpu(), wx[cluster].reshape(ny, nx).cpu(), wy[cluster].reshape(ny, nx).cpu()
