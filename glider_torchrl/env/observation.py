"""The observation and datalink layouts: one object that encodes and decodes features by name.

Two keys come out of the env for each aircraft:
    ("agents", "observation") [B, N, layout.width]     what the aircraft senses and its actor reads
    ("agents", "datalink")    [B, N, datalink.width]   every other aircraft's track and intent, shared over
                                                       the cluster's datalink (with `datalink=True`; read
                                                       by the onboard planner switch, never by a network)
    ("agents", "mission")     [B, N, mission.width]    the cluster's broadcast state (each aircraft's world
                                                       position, heading, target and whether it is lost, in
                                                       callsign order) and the mission's target set and values,
                                                       in SI units (with env.assignment != preassigned; read by
                                                       the onboard allocation, glider_torchrl.mission)
All are built here from the cluster's state (`encode`, `encode_datalink`) and read back here in SI
units (`Layout.own_state`, `Layout.tracks`): the scales below are written once.
"""

from __future__ import annotations

import hashlib

import torch

from ..sim import dynamics
from ..sim.config import ScenarioConfig

WIND_SCALE = 30.0  # m/s, fixed normalisation of the wind cue (independent of wind.max)
EXCESS_SCALE = 10000.0  # m, normalisation of the range excess
ARC_RATE_CLIP = 3.0  # units of r_max, largest arc turn rate observed (keeps the feature of order one)
ARC_KP = 4.6  # 1/rad, flight-director gain: a heading error closes in about 5 s (1 / (5 s * r_max))

NEIGHBOR_TRACK = ("neighbor_rel_pos", "neighbor_rel_vel", "neighbor_distance", "neighbor_yaw_rate")


class Layout:
    """Named feature blocks laid end to end on the last axis: names, sizes, slices, and the decoders."""

    def __init__(self, entries, cfg: ScenarioConfig):
        self.entries = tuple((str(n), int(s)) for n, s in entries)
        self.cfg = cfg
        self.slices, i = {}, 0
        for name, size in self.entries:
            self.slices[name] = slice(i, i + size)
            i += size
        self.width = i
        rp = self.slices.get("neighbor_rel_pos")
        self.k = 0 if rp is None else (rp.stop - rp.start) // 2  # neighbours it carries

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def get(self, x: torch.Tensor, name: str) -> torch.Tensor:
        return x[..., self.slices[name]]

    def to_list(self) -> list[list]:
        return [[n, s] for n, s in self.entries]

    def signature(self) -> str:
        """The layout's entries and, where it is not the sensed wind, what the wind cue estimates: actors trained
        on one cue are refused on the other."""
        sensed = "wind_cue" not in self or self.cfg.wind_estimate == "sensed"
        mark = [] if sensed else [("wind_estimate", self.cfg.wind_estimate)]
        return layout_signature(list(self.entries) + mark)

    # ------------------------------------------------------------------ decoders (SI units)
    def own_state(self, obs: torch.Tensor) -> dict:
        """The aircraft's own state from its observation: x, y, xf, yf (m), phi (rad), r (rad/s), t_go (s)
        and the wind wx, wy (m/s: the wind cue, env.wind_estimate, else ground velocity less air velocity)."""
        c, v = self.cfg, self.cfg.v_xy
        pos, hd, tgt = self.get(obs, "position_xyz"), self.get(obs, "heading_cos_sin"), self.get(obs, "target_xy")
        st = dict(
            x=(pos[..., 0] + 1) * 0.5 * c.space_x,
            y=(pos[..., 1] + 1) * 0.5 * c.space_y,
            phi=torch.atan2(hd[..., 1], hd[..., 0]),
            xf=(tgt[..., 0] + 1) * 0.5 * c.space_x,
            yf=(tgt[..., 1] + 1) * 0.5 * c.space_y,
            r=self.get(obs, "yaw_rate")[..., 0] * c.yaw_rate_max,
            t_go=(self.get(obs, "time_to_go")[..., 0] * c.t_f).clamp_min(0.0),
        )
        if "wind_cue" in self:
            w = self.get(obs, "wind_cue") * WIND_SCALE
            st["wx"], st["wy"] = w[..., 0], w[..., 1]
        else:
            gv = self.get(obs, "ground_velocity") * v
            st["wx"], st["wy"] = gv[..., 0] - v * hd[..., 0], gv[..., 1] - v * hd[..., 1]
        return st

    def ground_velocity(self, obs: torch.Tensor) -> torch.Tensor:
        """m/s, [..., 2]: the aircraft's own ground velocity."""
        return self.get(obs, "ground_velocity") * self.cfg.v_xy

    def tracks(self, x: torch.Tensor) -> dict:
        """The neighbours this layout carries, nearest first, in the body frame: rel (m) and relv (m/s)
        [..., k, 2], yaw_rate (rad/s) [..., k]; with the intent blocks also target (m, world frame)
        [..., k, 2] and precedes [..., k] (1 where the neighbour's callsign comes first)."""
        c, k = self.cfg, self.k
        out = dict(
            rel=self.get(x, "neighbor_rel_pos").unflatten(-1, (k, 2)) * c.neighbor_scale,
            relv=self.get(x, "neighbor_rel_vel").unflatten(-1, (k, 2)) * c.v_xy,
            yaw_rate=self.get(x, "neighbor_yaw_rate") * c.yaw_rate_max,
        )
        if "neighbor_target_xy" in self:
            t = self.get(x, "neighbor_target_xy").unflatten(-1, (k, 2))
            out["target"] = torch.stack([(t[..., 0] + 1) * 0.5 * c.space_x, (t[..., 1] + 1) * 0.5 * c.space_y], -1)
            out["precedes"] = self.get(x, "neighbor_precedes")
        return out

    def mission(self, x: torch.Tensor) -> dict:
        """The mission broadcast (mission_layout) in SI units: x, y (m), phi (rad), the wind cue each has wx, wy
        (m/s), lost (bool), target (index) [..., N] of every aircraft in callsign order; tx, ty (m), value [..., M]
        of the target set; t_go (s) [...]."""
        g = lambda n: self.get(x, n)  # noqa: E731
        return dict(
            x=g("cluster_x"),
            y=g("cluster_y"),
            phi=g("cluster_heading"),
            wx=g("cluster_wind_x"),
            wy=g("cluster_wind_y"),
            lost=g("cluster_lost") > 0.5,
            target=g("cluster_target").round().long(),
            tx=g("set_x"),
            ty=g("set_y"),
            value=g("set_value"),
            t_go=g("time_to_go")[..., 0],
        )


def layout_signature(entries) -> str:
    return hashlib.sha1(repr([tuple(e) for e in entries]).encode()).hexdigest()[:12]


def observation_layout(cfg: ScenarioConfig) -> Layout:
    """What each aircraft senses: its own state, the wind cue, the arcs, its k nearest neighbours."""
    entries = [
        ("position_xyz", 3),
        ("heading_cos_sin", 2),
        ("v_z", 1),
        ("target_xy", 2),
        ("yaw_rate", 1),
        ("ground_velocity", 2),
        ("target_body", 2),
        ("distance", 1),
        ("los_cos_sin", 2),
        ("range_excess", 1),
        ("time_to_go", 1),
        ("previous_action", 1),
    ]
    if cfg.wind_cue:
        entries += [("wind_cue", 2), ("aim_body", 2), ("aim_excess", 1)]
    if cfg.arc_features:
        entries += [("arc_heading_error", 2), ("arc_turn_rate", 1), ("arc_command", 2)]
    entries += _track_entries(int(cfg.neighbors))
    return Layout(entries, cfg)


def datalink_layout(cfg: ScenarioConfig) -> Layout:
    """Every other aircraft of the cluster, nearest first: its track and its intent (target, callsign order)."""
    k = int(cfg.agents) - 1
    return Layout(_track_entries(k) + ([("neighbor_target_xy", 2 * k), ("neighbor_precedes", k)] if k else []), cfg)


def mission_layout(cfg: ScenarioConfig) -> Layout:
    """The mission broadcast: every aircraft's world state and target in callsign order, the target set."""
    n = int(cfg.agents)
    return Layout(
        [
            ("cluster_x", n),
            ("cluster_y", n),
            ("cluster_heading", n),
            ("cluster_wind_x", n),
            ("cluster_wind_y", n),
            ("cluster_lost", n),
            ("cluster_target", n),
            ("set_x", n),
            ("set_y", n),
            ("set_value", n),
            ("time_to_go", 1),
        ],
        cfg,
    )


def _track_entries(k: int) -> list:
    if k <= 0:
        return []
    return [
        ("neighbor_rel_pos", 2 * k),
        ("neighbor_rel_vel", 2 * k),
        ("neighbor_distance", k),
        ("neighbor_yaw_rate", k),
    ]


# ---------------------------------------------------------------------- encoders
def nearest(pd: torch.Tensor, slot: torch.Tensor, k: int):
    """The k nearest others of each aircraft, by k rounds of min over the leading (other-aircraft) axis of
    the [j, b, i] distance matrix pd (m, inf on the diagonal); ties go to the lowest index j. Returns their
    distances [k, B, N] (m) and indices [k, B, N].

    A cluster with fewer than k others (N - 1 < k: a parameter-shared actor flown on a smaller cluster than
    it was trained on) fills the slots past N - 1 with the farthest other again: the actor then reads a
    neighbour it already sees, never an invented one."""
    N = pd.shape[0]
    real = min(k, N - 1)
    if real < 1 <= k:
        raise ValueError(f"{k} neighbour slot(s) need a cluster of 2 aircraft or more (it has {N})")
    nd, idx = [], []
    for s_ in range(real):  # over neighbour slots (k is small), not over aircraft
        val = pd.amin(0)
        j = torch.where(pd == val, slot, float(N)).amin(0)
        nd.append(val)
        idx.append(j)
        if s_ + 1 < real:
            pd = torch.where(slot == j, float("inf"), pd)
    nd += nd[-1:] * (k - real)
    idx += idx[-1:] * (k - real)
    return torch.stack(nd, 0), torch.stack(idx, 0).long()


def _track_blocks(cfg, s: dict, pairs: dict, k: int, r_max: float, intent: bool):
    """Feature blocks [F, B, N] of the k nearest neighbours (and their intent); their indices [k, B, N]."""
    v = cfg.v_xy
    B, N = s["x"].shape
    cphi, sphi = s["cphi"], s["sphi"]
    gvx, gvy = s["gvx"], s["gvy"]
    nd, idx = nearest(pairs["pd"], pairs["slot"], k)
    take = lambda t: torch.gather(t, 0, idx)  # noqa: E731  pair matrix [N, B, N] -> [k, B, N]
    theirs = lambda t: take(t.t().unsqueeze(-1).expand(N, B, N))  # noqa: E731  [B, N]: the neighbours' values
    rx, ry = take(pairs["rx"]), take(pairs["ry"])
    rvx, rvy, r_j = theirs(gvx) - gvx, theirs(gvy) - gvy, theirs(s["r"])  # m/s; r_j rad/s, their own
    inv = 1.0 / cfg.neighbor_scale
    bx, by = (cphi * rx + sphi * ry) * inv, (cphi * ry - sphi * rx) * inv  # body frame
    bvx, bvy = (cphi * rvx + sphi * rvy) / v, (cphi * rvy - sphi * rvx) / v
    blocks = [
        torch.stack([bx, by], 1).reshape(2 * k, B, N),
        torch.stack([bvx, bvy], 1).reshape(2 * k, B, N),
        nd * inv,
        r_j / r_max,
    ]
    if intent:
        tgt = torch.stack([theirs(s["xf"] / cfg.space_x * 2 - 1), theirs(s["yf"] / cfg.space_y * 2 - 1)], 1)
        # whether the neighbour's callsign (aircraft index) comes before this aircraft's: an order both
        # aircraft of a pair read alike
        precedes = (idx < torch.arange(N, device=idx.device)).to(s["x"].dtype)
        blocks += [tgt.reshape(2 * k, B, N), precedes]
    return blocks, idx


def encode(cfg: ScenarioConfig, s: dict, pairs: dict, r_max: float):
    """Each aircraft's observation [B, N, width] in the order of `observation_layout`, and the indices of
    the neighbours it shows [B, N, k] (None without neighbours). s: the cluster's state [B, N] (x, y, z,
    xf, yf in m; phi rad, cphi, sphi its cosine and sine; r rad/s; a_prev; gvx, gvy ground velocity m/s; wcx, wcy
    the wind cue m/s, env.wind_estimate; dist_km); pairs: the [j, b, i]
    offsets rx, ry and distances pd (m) and the slot index."""
    v = cfg.v_xy
    x, y, z, phi, r = s["x"], s["y"], s["z"], s["phi"], s["r"]
    cphi, sphi = s["cphi"], s["sphi"]
    gvx, gvy = s["gvx"], s["gvy"]
    t_go = z / cfg.v_z  # s, Eq. 3
    path_left = t_go * v  # m
    total = v * cfg.t_f
    dx, dy = s["xf"] - x, s["yf"] - y
    dist = s["dist_km"] * 1000.0
    los = torch.atan2(dy, dx) - phi
    f = [
        x / cfg.space_x * 2 - 1,
        y / cfg.space_y * 2 - 1,
        z / cfg.z0,
        cphi,
        sphi,
        torch.full_like(x, cfg.v_z / v),
        s["xf"] / cfg.space_x * 2 - 1,
        s["yf"] / cfg.space_y * 2 - 1,
        r / r_max,
        gvx / v,
        gvy / v,
        (cphi * dx + sphi * dy) / total,
        (-sphi * dx + cphi * dy) / total,  # target in the body frame
        dist / total,
        torch.cos(los),
        torch.sin(los),
        (path_left - dist) / EXCESS_SCALE,
        t_go / cfg.t_f,
        s["a_prev"],
    ]
    ex, ey = s["wcx"], s["wcy"]  # m/s, the wind cue (env.wind_estimate)
    ax, ay = dx - ex * t_go, dy - ey * t_go  # m, aim point that cancels the estimated drift
    aim = torch.hypot(ax, ay)
    if cfg.wind_cue:
        f += [
            ex / WIND_SCALE,
            ey / WIND_SCALE,
            (cphi * ax + sphi * ay) / total,
            (-sphi * ax + cphi * ay) / total,
            (path_left - aim) / EXCESS_SCALE,
        ]
    if cfg.arc_features:
        # the two circular arcs of length path_left that end at the aim point (they burn the range excess
        # exactly; dynamics.arc_half_angle): heading error to the one leaving the line of sight on the left
        # and on the right (rad / pi), their turn rate 2 v sin(theta) / D (units of r_max, clipped at
        # ARC_RATE_CLIP), and a flight director's command on each: a yaw-rate demand ARC_KP e + the arc's
        # own rate (within the bound), tracked by the normalised yaw acceleration
        aim = aim.clamp_min(1.0)
        theta = dynamics.arc_half_angle(path_left / aim)
        eps = torch.atan2(ay, ax) - phi
        e_left, e_right = dynamics.wrap_angle(eps + theta), dynamics.wrap_angle(eps - theta)
        rate = (2 * v * torch.sin(theta) / aim / r_max).clamp(max=ARC_RATE_CLIP)
        r_n = r / r_max
        cmd_left = ((ARC_KP * e_left - rate).clamp(-1.0, 1.0) - r_n).clamp(-1.0, 1.0)
        cmd_right = ((ARC_KP * e_right + rate).clamp(-1.0, 1.0) - r_n).clamp(-1.0, 1.0)
        f += [e_left / torch.pi, e_right / torch.pi, rate, cmd_left, cmd_right]
    blocks, idx = [torch.stack(f, 0)], None  # [F0, B, N]
    k = int(cfg.neighbors)
    if k > 0:
        tb, idx = _track_blocks(cfg, s, pairs, k, r_max, intent=False)
        blocks += tb
    # features on a leading axis, viewed as [B, N, F]: far cheaper on CPU than interleaving them
    obs = torch.cat(blocks, 0).movedim(0, -1) if len(blocks) > 1 else blocks[0].movedim(0, -1)
    return obs, (None if idx is None else idx.movedim(0, -1))


def encode_datalink(cfg: ScenarioConfig, s: dict, pairs: dict, r_max: float) -> torch.Tensor:
    """[B, N, datalink width]: every other aircraft's track and intent, nearest first."""
    k = int(cfg.agents) - 1
    B, N = s["x"].shape
    if k <= 0:
        return s["x"].new_zeros(B, N, 0)
    blocks, _ = _track_blocks(cfg, s, pairs, k, r_max, intent=True)
    return torch.cat(blocks, 0).movedim(0, -1)


def encode_mission(cfg: ScenarioConfig, s: dict) -> torch.Tensor:
    """[B, N, mission width]: the same broadcast in every aircraft's row. s: x, y (m), phi (rad), its cosine
    and sine cphi, sphi, ground velocity gvx, gvy (m/s), lost (bool),
    target (index) [B, N]; targets [B, M, 2] (m), values [B, M]; z (m) [B, N]."""
    B, N = s["x"].shape
    wx, wy = s["wcx"], s["wcy"]  # m/s, the wind cue (env.wind_estimate)
    row = torch.cat(
        [
            s["x"],
            s["y"],
            s["phi"],
            wx,
            wy,
            s["lost"].to(s["x"].dtype),
            s["target"].to(s["x"].dtype),
            s["targets"][..., 0],
            s["targets"][..., 1],
            s["values"],
            s["z"][:, :1] / cfg.v_z,
        ],
        -1,
    )
    return row.unsqueeze(1).expand(B, N, row.shape[-1]).clone()
