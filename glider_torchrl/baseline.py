"""A classical, non-learning guidance law for `GliderClusterEnv`: range-excess matching.

Each aircraft reads only its own row of ("agents", "observation"); everything is tensor arithmetic
over the leading dimensions (clusters, aircraft, candidate plans). Python loops run only over the
time steps of the internal prediction and over Newton iterations, never over aircraft.

The law
-------
1. Remaining air path L = v_xy t_go (t_go = z / v_z) and the wind-corrected aim point
   A = target - w t_go, w = ground velocity - air velocity (the "wind_cue"; without the cue,
   ground_velocity - v_xy (cos phi, sin phi)). In a steady wind A is fixed in the air frame, so the
   task is: fly an air path of length exactly L that ends at A. Its range excess is E = L - D.
2. Excess matching: the circular arc of length L from the aircraft to A leaves the line of sight
   (LOS) at the angle theta with theta / sin(theta) = L / D = 1 + E / D (theta ~ sqrt(6 E / D) for a
   small excess: the offset grows with the excess). Commanded heading psi = LOS + s theta, s the
   side the nose is on, with the arc's own turn rate 2 v sin(theta) / D fed forward. Flown exactly
   it burns the excess and arrives at t_f; re-solved every step it corrects wind and tracking errors.
   When L <= D (no excess left), or within `final_s` of t_f, the aircraft flies straight at A.
3. Turn-on and side choice (a predictor-corrector on one parameter): the plans "turn to the heading
   phi + delta, then follow the law of 2." for delta on a grid over [-max_turn_deg, max_turn_deg]
   (then a finer grid around the best) are simulated to t_f with the env's kinematics and the same
   control loop in a steady wind w, and the plan of least cost is taken:
     predicted miss (km)
     + w_boundary * intrusion of the predicted ground track into a `boundary_m` margin of the task space
     + w_avoid * approach of an observed neighbour (predicted from its rel_pos/rel_vel features on
       its observed yaw rate) within `avoid_m` (+ a growth allowance) over `avoid_horizon_s`
     + w_turn * |delta| + w_curv * (arc turn rate the plan relies on beyond `curv_soft` r_max).
   This chooses the side of the arc (away from the edges and from neighbours), a turn-on where the
   heading is far from both arcs, and in hopeless cases the least-bad miss inside the area.
4. Yaw-acceleration loop: a PD law on the heading error e = wrap(psi - phi), written as a yaw-rate
   demand limited to the yaw-rate bound, r_d = clamp(kp e + r_ff / r_max, -1, 1), tracked by
   a = clamp(kd (r_d - r / r_max), -1, 1) (below saturation a = kp kd e + kd r_ff / r_max - kd r / r_max).
5. Reflex (`escape_m` > 0, on by default): a straight-line closest approach nearer than
   `escape_m` within `escape_s` overrides the plan with a full-rate turn away from that point.
6. Separation layer (`sep_m` > 0, on by default): each neighbour predicted on its own yaw rate and
   the aircraft under its plan for `sep_horizon_s`; a closest approach below `sep_m` replaces the
   plan by the gentlest turn that keeps `sep_m`.
6b. Look-ahead deconfliction (`dc_m` > 0; off in the law, whose planner looks ahead itself; an option of
   the env's shield): the plan and heading-offset turns flown `dc_horizon_s` ahead against each
   neighbour on its own yaw rate; where the plan comes within `dc_m`, the offset that keeps `dc_m` with
   the least change of heading and the least loss of the range excess the target needs.
7. Geofence (`fence_m` > 0; off in the law, on in the env's shield): the action, held for one decision,
   then the better full-rate turn back, is flown ahead for `fence_s` (up to t_f); where that recovery
   would come within `fence_m` of an edge, the aircraft turns now, to the target's side if that turn
   keeps `fence_m`.

The law needs only the observation; it never reads the env's state or the true wind.
"""
from __future__ import annotations

import math
import warnings

import torch
from tensordict.nn import TensorDictModule

from .config import EnvConfig
from .dynamics import arc_half_angle  # noqa: F401  (re-exported: part of the law)
from .dynamics import yaw_at
from .env import WIND_SCALE, closest_approach_time, layout_slices

DEFAULT_GAINS = dict(
    kp=4.6,  # heading error (rad) -> yaw-rate demand in units of r_max: 1 / (5 s * r_max)
    kd=1.0,  # yaw-rate error (units of r_max) -> normalised yaw acceleration; r_max / (u_max dt) = 1.08
    final_s=2.0,  # s: fly straight at the aim point when t_go is below this
    turn_step_deg=10.0,  # spacing of the candidate turn-ons (plans) over [-max_turn_deg, max_turn_deg]
    max_turn_deg=170.0,  # largest candidate turn-on (below 180: the turn direction stays unambiguous)
    fine_step_deg=2.5,  # then candidates this far apart around the best one (0: none)
    reach_deg=5.0,  # a turn-on is complete within this of its heading
    boundary_m=2500.0,  # predicted ground track kept this far inside the task space ...
    w_boundary=20.0,  # ... at this cost (km per km of intrusion): above w_avoid, so avoidance never pushes out
    avoid_m=800.0,  # predicted distance to an observed neighbour below which ...
    avoid_grow=0.0,  # (+ this fraction of a full-rate turn's lateral offset, as the neighbour may turn)
    w_avoid=20.0,  # ... a plan costs this much (km per unit of (radius - distance) / radius)
    avoid_horizon_s=20.0,  # s, look-ahead of the neighbour check: 27 km of closing at 1360 m/s, early enough
    # that a small change of plan clears the conflict (neighbours predicted on their arcs, see avoid_arc)
    give_way=0.0,  # 1: only the aircraft that sees the neighbour on its right (or head-on) avoids it
    avoid_arc=1.0,  # 1: neighbours predicted on their observed yaw rates (circles); 0: straight lines
    avoid_intent=0.0,  # 1: with env.neighbor_intent, neighbours predicted flying this law to their own targets
    avoid_sense=0.0,  # 1: a plan must pass each neighbour in the sense the nominal plan does (see _evaluate)
    avoid_priority=0.0,  # 1: avoid only the neighbours with less range excess (they have the right of way);
    # 2: only those whose callsign comes first (env.neighbor_intent's neighbor_precedes)
    escape_m=600.0,  # reflex: a straight-line closest approach below this (m) ...
    escape_s=8.0,  # ... within this many seconds overrides the plan with a full-rate turn away
    sep_m=800.0,  # separation layer: a predicted approach below this (m) ...
    sep_horizon_s=10.0,  # ... within this horizon (both aircraft on their current turn rates) ...
    sep_step_s=0.5,  # (prediction step, s) ... replaces the plan by the gentlest turn that keeps sep_m,
    sep_give_way=0.0,  # 1: only the aircraft that has the other on its right (or head-on) turns
    sep_rates=(0.25, 0.5, 1.0),  # ... among turns to these yaw rates (units of r_max), both sides
    dc_m=0.0,  # deconfliction (off in the law, whose planner looks ahead itself): a predicted approach below
    dc_horizon_s=20.0,  # this (m) within this horizon, the aircraft on its plan and each neighbour on its own
    dc_step_s=1.0,  # yaw rate (prediction step, s), replaces the plan by the turn to the heading offset ...
    dc_turns_deg=(5.0, 10.0, 20.0, 35.0, 60.0, 90.0),  # ... among these (deg, both sides) that keeps dc_m
    w_dc_turn=1.0,  # at the least cost: this much per rad its heading at the horizon differs from the plan's
    dc_excess_m=1000.0,  # ... plus w_dc_excess per km by which the range excess left after the horizon (less
    w_dc_excess=2.0,  # the turn back) falls short of dc_excess_m (spending the excess the target needs is a miss)
    dc_give_way=0.0,  # 1: only the aircraft that has the other on its right (or head-on) turns
    switch=0.0,  # 1: planner switch (the shield's; off in the law): where another policy's action, then this law,
    # comes within avoid_m of a neighbour (predicted as the planner does), fly the planner's plan this step
    fence_m=0.0,  # geofence (the shield's; off in the law, whose planner keeps the margin): when the action,
    fence_s=40.0,  # held for dt and then followed by the better full-rate turn, flown for fence_s (and no
    # further than t_f), would come within fence_m of the task space's edge, a full-rate turn now overrides it
    w_turn=0.3,  # plan cost (km) per rad of turn-on
    curv_soft=0.6,  # plans whose arcs need more than this fraction of the yaw-rate bound ...
    w_curv=1.0,  # ... cost this much (km per unit beyond it): a margin for later corrections
    use_wind=1.0,  # 1: wind-corrected aim point; 0: ignore the wind estimate
)


def _gives_way(rel: torch.Tensor, right_deg: float) -> torch.Tensor:
    """Rules of the air, per neighbour [..., k]: give way to one seen on the right, from the nose to
    `right_deg` (deg) round to the right, or head-on (within 15 deg of the nose, where both give
    way); one on the left keeps its plan. rel: body-frame relative positions [..., k, 2] (+y = left)."""
    bearing = torch.atan2(rel[..., 1], rel[..., 0])  # rad, + = left
    return ((bearing < 0) & (bearing >= -math.radians(right_deg))) | (bearing.abs() < math.radians(15))


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def _swept_closest(r0x, r0y, drx, dry):
    """The closest relative position (m) over a prediction step of a relative position moving on a
    straight line from (r0x, r0y) by (drx, dry)."""
    sc = (-(r0x * drx + r0y * dry) / (drx * drx + dry * dry).clamp_min(1e-6)).clamp(0.0, 1.0)
    return r0x + sc * drx, r0y + sc * dry


def _swept_distance(r0x, r0y, drx, dry):
    """m, closest approach over a prediction step (see _swept_closest)."""
    return torch.hypot(*_swept_closest(r0x, r0y, drx, dry))


class RangeExcessGuidance:
    """Observation [..., N, obs_dim] -> normalised yaw acceleration [..., N, 1] in [-1, 1]."""

    def __init__(self, env_cfg: EnvConfig, layout: list[tuple[str, int]], **gains):
        unknown = sorted(set(gains) - set(DEFAULT_GAINS))
        if unknown:
            raise ValueError(f"unknown gain(s) {unknown}; allowed: {sorted(DEFAULT_GAINS)}")
        self.cfg = env_cfg
        self.gains = {**DEFAULT_GAINS, **gains}
        self.sl, self.obs_dim = layout_slices(layout)
        for need in ("position_xyz", "heading_cos_sin", "target_xy", "yaw_rate", "ground_velocity",
                     "time_to_go"):
            if need not in self.sl:
                raise ValueError(f"observation layout lacks {need!r}")
        nd = self.sl.get("neighbor_distance")
        self.k = 0 if nd is None else nd.stop - nd.start
        st = float(self.gains["turn_step_deg"])
        n = int(round(self.gains["max_turn_deg"] / st))
        self.deltas = torch.arange(-n, n + 1, dtype=torch.float32) * math.radians(st)
        fs = float(self.gains["fine_step_deg"])
        nf = int(round(0.5 * st / fs - 1e-9)) if fs > 0 else 0
        self.fine = [i * math.radians(fs) for i in range(-nf, nf + 1) if i != 0]
        self.debug = None  # set to a dict to receive intermediate tensors
        self.compiled = False
        self.switched = None  # [..., N] bool: which aircraft the planner switch flew at the last call

    def compile(self) -> "RangeExcessGuidance":
        """Fuse the predictor's per-decision step with torch.compile: it is ~100 small operations on a few
        hundred plans, so on a CPU its cost is the operations' overhead, not their arithmetic. Needs a C++
        compiler for inductor; the first calls compile (tens of seconds). Results equal the eager ones to
        float rounding, which can flip a near-tie between plans."""
        compiled = torch.compile(self._plan_step, dynamic=True)

        def guarded(*args):  # where a compile fails (first call or a later shape), warn and go on eager
            try:
                return compiled(*args)
            except Exception as e:  # noqa: BLE001  (any backend failure: missing compiler, unsupported op)
                warnings.warn(f"the planner's compiled predictor failed ({type(e).__name__}: {e}); running it "
                              f"eager", RuntimeWarning, stacklevel=3)
                self.compiled = False
                return self._plan_step(*args)

        self._plan_step_compiled = guarded
        self.compiled = True
        return self

    def _f(self, obs, name):
        return obs[..., self.sl[name]]

    def _neighbours(self, obs):
        """The k observed neighbours in the body frame: relative position (m) and ground velocity
        (m/s), each [..., k, 2]."""
        rel = self._f(obs, "neighbor_rel_pos").unflatten(-1, (self.k, 2)) * self.cfg.neighbor_scale
        relv = self._f(obs, "neighbor_rel_vel").unflatten(-1, (self.k, 2)) * self.cfg.v_xy
        return rel, relv

    def _neighbour_tracks(self, obs, give_way: bool):
        """The observed neighbours for a prediction in the body frame: relative position (m) and ground
        velocity (m/s) [..., k, 2], own yaw rate (rad/s) and heading (rad) [..., k], and which slots to
        heed [..., k] (filled; with give_way only those the rules of the air make this aircraft avoid)."""
        rel, relv = self._neighbours(obs)
        r_j = self._f(obs, "neighbor_yaw_rate") * self.cfg.yaw_rate_max
        ok = torch.isfinite(rel).all(-1) & torch.isfinite(relv).all(-1) & torch.isfinite(r_j)
        rel, relv, r_j = rel.nan_to_num(0.0), relv.nan_to_num(0.0), r_j.nan_to_num(0.0)
        if give_way:
            ok = ok & _gives_way(rel, right_deg=110.0)
        psi_j = torch.atan2(relv[..., 1], self.cfg.v_xy + relv[..., 0])  # air velocities differ by relv
        return rel, relv, r_j, psi_j, ok

    # ------------------------------------------------------------------ observation -> state
    def _state(self, obs):
        c, g, v = self.cfg, self.gains, self.cfg.v_xy
        pos = self._f(obs, "position_xyz")
        hd = self._f(obs, "heading_cos_sin")
        tgt = self._f(obs, "target_xy")
        st = dict(
            x=(pos[..., 0] + 1) * 0.5 * c.space_x, y=(pos[..., 1] + 1) * 0.5 * c.space_y,
            phi=torch.atan2(hd[..., 1], hd[..., 0]),
            xf=(tgt[..., 0] + 1) * 0.5 * c.space_x, yf=(tgt[..., 1] + 1) * 0.5 * c.space_y,
            r=self._f(obs, "yaw_rate")[..., 0] * c.yaw_rate_max,  # rad/s
            t_go=(self._f(obs, "time_to_go")[..., 0] * c.t_f).clamp_min(0.0))
        if "wind_cue" in self.sl:
            w = self._f(obs, "wind_cue") * WIND_SCALE
            wx, wy = w[..., 0], w[..., 1]
        else:
            gv = self._f(obs, "ground_velocity") * v
            wx, wy = gv[..., 0] - v * hd[..., 0], gv[..., 1] - v * hd[..., 1]
        st["wx"], st["wy"] = wx * g["use_wind"], wy * g["use_wind"]
        return st

    # ------------------------------------------------------------------ 2 + 4: the excess-matching law
    def _command(self, x, y, phi, r, t_go, xf, yf, wx, wy, head, turning):
        """Normalised action of the law at one state; `head` is a turn-on heading (rad) flown while
        `turning`, else the arc law. Also returns the heading error (rad)."""
        g, v, r_max = self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        L = v * t_go
        dx, dy = xf - wx * t_go - x, yf - wy * t_go - y  # to the aim point
        D = torch.sqrt(dx * dx + dy * dy).clamp_min(1.0)
        eps = _wrap(torch.atan2(dy, dx) - phi)  # LOS off the nose
        theta = arc_half_angle(L / D)
        s = torch.where(eps >= 0, -torch.ones_like(eps), torch.ones_like(eps))  # side of the LOS the nose is on
        err = _wrap(eps + s * theta)
        ff = -s * 2 * v * torch.sin(theta) / D / r_max  # the arc's turn rate, units of r_max
        straight = (t_go <= g["final_s"]) | (L <= D)
        err = torch.where(straight, eps, err)
        ff = torch.where(straight, torch.zeros_like(ff), ff)
        err = torch.where(turning, _wrap(head - phi), err)
        ff = torch.where(turning, torch.zeros_like(ff), ff)
        r_d = (g["kp"] * err + ff).clamp(-1.0, 1.0)
        return (g["kd"] * (r_d - r / r_max)).clamp(-1.0, 1.0), err, ff

    # ------------------------------------------------------------------ 3: predictor over turn-ons
    def _select(self, st, obs):
        """First action of the best plan per aircraft: a coarse grid of turn-ons, then a finer one
        around the best."""
        d = self.deltas.to(st["x"].device, st["x"].dtype).expand(*st["x"].shape, -1)
        a, best, _, _ = self._evaluate(st, obs, d, nominal_plan=int(self.deltas.abs().argmin()))
        fine = torch.tensor(self.fine, dtype=d.dtype, device=d.device)
        if fine.numel() == 0:
            return a
        lim = math.radians(self.gains["max_turn_deg"])
        d2 = (best.unsqueeze(-1) + fine).clamp(-lim, lim)
        d2 = torch.cat([best.unsqueeze(-1), d2], -1)
        # the fine grid's column 0 is the best coarse plan: with avoid_sense the pass sense is taken from it
        a2, _, _, _ = self._evaluate(st, obs, d2, nominal_plan=0)
        return a2

    def _advance(self, x, y, phi, r, a, wx, wy, live):
        """One decision (dt) of the env's kinematics under the normalised action a, in a steady wind
        (exact yaw, Simpson's rule for the position); frozen where not `live` (landed)."""
        c, v, r_max = self.cfg, self.cfg.v_xy, self.cfg.yaw_rate_max
        u = a * c.u_max
        ph_m, _ = yaw_at(phi, r, u, 0.5 * c.dt, r_max)
        ph_e, r_e = yaw_at(phi, r, u, c.dt, r_max)
        cx = (torch.cos(phi) + 4 * torch.cos(ph_m) + torch.cos(ph_e)) / 6.0
        sy = (torch.sin(phi) + 4 * torch.sin(ph_m) + torch.sin(ph_e)) / 6.0
        x = torch.where(live, x + c.dt * (v * cx + wx), x)
        y = torch.where(live, y + c.dt * (v * sy + wy), y)
        return x, y, torch.where(live, ph_e, phi), torch.where(live, r_e, r)

    def _plan_step(self, s, const, first, track_demand, near: bool, intent: bool, radius):
        """One decision of _evaluate's plans: the law's action (plan 0's replaced by `first` when given),
        the own aircraft and (when `near`, within the avoidance horizon; `radius` m the conflict distance
        at that instant) its neighbours advanced
        over dt, and the running margin to the edges, closeness and arc-rate demand. Returns the action and
        the new state; `s` and `const` are dicts of tensors, left unchanged."""
        c, g, v, r_max = self.cfg, self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        s = dict(s)
        x, y, phi, r, t_go = s["x"], s["y"], s["phi"], s["r"], s["t_go"]
        xf, yf, wx, wy = const["xf"], const["yf"], const["wx"], const["wy"]
        live = t_go > 1e-6
        a, err, ff = self._command(x, y, phi, r, t_go, xf, yf, wx, wy, s["head"], s["turning"])
        demand = torch.maximum(s["demand"], torch.where(live, ff.abs(), torch.zeros_like(ff)))
        s["demand"] = torch.where(track_demand, demand, s["demand"])
        if first is not None:
            a = torch.cat([first.unsqueeze(-1).to(a.dtype), a[..., 1:]], -1)
        s["turning"] = s["turning"] & (err.abs() > math.radians(g["reach_deg"]))
        px, py = x, y
        x, y, phi, r = self._advance(x, y, phi, r, a, wx, wy, live)
        s.update(x=x, y=y, phi=phi, r=r, t_go=(t_go - c.dt).clamp_min(0.0))
        m = torch.minimum(torch.minimum(x, c.space_x - x), torch.minimum(y, c.space_y - y))
        s["margin"] = torch.minimum(s["margin"], m)
        if near:
            nx, ny, n_psi, n_r = s["nx"], s["ny"], s["n_psi"], s["n_r"]
            wxk, wyk = const["wxk"], const["wyk"]
            # the neighbour over this step (a chord of its circle), then the closest approach over
            # the step: relative motion on a straight line between instants
            if intent:
                n_tgo = s["n_tgo"]
                nlive = n_tgo > 1e-6
                na, _, _ = self._command(nx, ny, n_psi, n_r, n_tgo, const["nxf"], const["nyf"], wxk, wyk, n_psi,
                                         const["no_turn"])
                qx, qy, n_psi_next, n_r = self._advance(nx, ny, n_psi, n_r, na, wxk, wyk, nlive)
                s["n_tgo"] = (n_tgo - c.dt).clamp_min(0.0)
            else:
                psi_m = n_psi + 0.5 * n_r * c.dt
                qx = nx + c.dt * (v * torch.cos(psi_m) + wxk)
                qy = ny + c.dt * (v * torch.sin(psi_m) + wyk)
                n_psi_next = n_psi + n_r * c.dt
            r0x = px.unsqueeze(-1) - nx.unsqueeze(-2)  # [..., J, k]
            r0y = py.unsqueeze(-1) - ny.unsqueeze(-2)
            drx = x.unsqueeze(-1) - qx.unsqueeze(-2) - r0x
            dry = y.unsqueeze(-1) - qy.unsqueeze(-2) - r0y
            s.update(nx=qx, ny=qy, n_psi=n_psi_next, n_r=n_r)
            cpx, cpy = _swept_closest(r0x, r0y, drx, dry)
            dist = torch.hypot(cpx, cpy)
            if "sense" in s:  # per neighbour: nearest approach so far and the sense it passes in
                turn = torch.sign(cpx * dry - cpy * drx)  # sign of r x dr
                nearer = (dist < s["dmin_k"]) & live.unsqueeze(-1)
                s["dmin_k"], s["sense"] = torch.where(nearer, dist, s["dmin_k"]), torch.where(nearer, turn, s["sense"])
            ok = const["ok"]
            dist = torch.where(ok.unsqueeze(-2), dist, torch.full_like(dist, float("inf"))).amin(-1)
            dist = torch.where(live, dist, torch.full_like(dist, float("inf")))
            s["close"] = torch.maximum(s["close"], ((radius - dist) / radius).clamp_min(0.0))
        return a, s

    def _evaluate(self, st, obs, d, first=None, nominal_plan=0):
        """Simulate the plans "turn on by d [..., J] (rad), then the law of 2." to t_f; returns the
        first action of the cheapest plan, its turn-on, its cost, and every plan's approach to the
        neighbours [..., J] (0 = clear of avoid_m). With `first` [...], plan 0 flies that action for the
        first decision instead (another policy's action), then the law."""
        c, g, v, r_max = self.cfg, self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        J = d.shape[-1]
        e = lambda t: t.unsqueeze(-1).expand(*t.shape, J)  # noqa: E731
        x, y, phi, r, t_go = e(st["x"]), e(st["y"]), e(st["phi"]), e(st["r"]), e(st["t_go"])
        xf, yf, wx, wy = e(st["xf"]), e(st["yf"]), e(st["wx"]), e(st["wy"])
        head = phi + d
        turning = d.abs() > math.radians(g["reach_deg"])
        margin = torch.full_like(x, float("inf"))
        intent = False  # neighbours predicted on the law to their own targets (below, where they are watched)
        close = torch.zeros_like(x)
        demand = torch.zeros_like(x)  # largest arc turn rate (units of r_max) the plan relies on
        # neighbours: straight-line extrapolation, in the world frame
        if self.k > 0 and g["avoid_m"] > 0:
            c0, s0 = torch.cos(st["phi"]).unsqueeze(-1), torch.sin(st["phi"]).unsqueeze(-1)
            rel, relv = self._neighbours(obs)
            gv = self._f(obs, "ground_velocity") * v
            nx = st["x"].unsqueeze(-1) + c0 * rel[..., 0] - s0 * rel[..., 1]  # [..., k]
            ny = st["y"].unsqueeze(-1) + s0 * rel[..., 0] + c0 * rel[..., 1]
            nvx = gv[..., 0:1] + c0 * relv[..., 0] - s0 * relv[..., 1]
            nvy = gv[..., 1:2] + s0 * relv[..., 0] + c0 * relv[..., 1]
            ok = torch.isfinite(nx) & torch.isfinite(nvx)
            if g["give_way"] > 0:
                ok = ok & _gives_way(rel, right_deg=180.0)
            nx, ny = nx.nan_to_num(1e9, 1e9, 1e9), ny.nan_to_num(1e9, 1e9, 1e9)
            nvx, nvy = torch.where(ok, nvx, torch.zeros_like(nvx)), torch.where(ok, nvy, torch.zeros_like(nvy))
            # neighbour model: its air heading (ground velocity less the own wind estimate) turning at
            # its observed yaw rate (avoid_arc=1, the arcs the law flies are circles) or held (0)
            wxk, wyk = st["wx"].unsqueeze(-1), st["wy"].unsqueeze(-1)
            n_psi = torch.atan2(nvy - wyk, nvx - wxk)
            n_r = torch.zeros_like(n_psi)
            if g["avoid_arc"] > 0 and "neighbor_yaw_rate" in self.sl:
                n_r = (self._f(obs, "neighbor_yaw_rate") * r_max).nan_to_num(0.0)
            intent = g["avoid_intent"] > 0 and "neighbor_target_xy" in self.sl
            if intent:  # the neighbour flies this law (no turn-on) to its own target: its path to t_f
                ntg = self._f(obs, "neighbor_target_xy").unflatten(-1, (self.k, 2)).nan_to_num(0.0)
                nxf, nyf = (ntg[..., 0] + 1) * 0.5 * c.space_x, (ntg[..., 1] + 1) * 0.5 * c.space_y
                n_tgo = st["t_go"].unsqueeze(-1).expand_as(nx)
                no_turn = torch.zeros_like(nx, dtype=torch.bool)
                if g["avoid_priority"] >= 2:  # right of way to the neighbour whose callsign comes first
                    ok = ok & (self._f(obs, "neighbor_precedes") > 0.5)
                elif g["avoid_priority"] > 0:  # right of way to the neighbour with less range excess
                    tg = st["t_go"].unsqueeze(-1)
                    e_own = v * tg - torch.hypot(st["xf"].unsqueeze(-1) - wxk * tg - st["x"].unsqueeze(-1),
                                                 st["yf"].unsqueeze(-1) - wyk * tg - st["y"].unsqueeze(-1))
                    e_nb = v * tg - torch.hypot(nxf - wxk * tg - nx, nyf - wyk * tg - ny)
                    ok = ok & (e_nb < e_own)
        steps = int(math.ceil(float(st["t_go"].max()) / c.dt - 1e-6)) if st["t_go"].numel() else 0
        sense = None
        if self.k > 0 and g["avoid_m"] > 0 and g["avoid_sense"] > 0:
            dmin_k = torch.full(x.shape + (self.k,), float("inf"), dtype=x.dtype, device=x.device)
            sense = torch.zeros_like(dmin_k)
        # the plan's state, advanced one decision at a time by _plan_step (a pure function of tensors, so
        # that `compile` can fuse its ~100 small operations into a few kernels)
        s = dict(x=x, y=y, phi=phi, r=r, t_go=t_go, head=head, turning=turning, margin=margin, close=close,
                 demand=demand)
        const = dict(xf=xf, yf=yf, wx=wx, wy=wy)
        watch = self.k > 0 and g["avoid_m"] > 0
        if watch:
            s.update(nx=nx, ny=ny, n_psi=n_psi, n_r=n_r)
            const.update(wxk=wxk, wyk=wyk, ok=ok)
            if intent:
                s["n_tgo"] = n_tgo
                const.update(nxf=nxf, nyf=nyf, no_turn=no_turn)
            if sense is not None:
                s.update(dmin_k=dmin_k, sense=sense)
        a0 = None
        # tensors, not Python numbers, so that the compiled step is one graph for every later step
        track_flags = (torch.tensor(False, device=x.device), torch.tensor(True, device=x.device))
        tensor = lambda r_m: torch.tensor(r_m, dtype=x.dtype, device=x.device)  # noqa: E731
        radius = tensor(g["avoid_m"])
        for k in range(steps):  # loop over predicted time steps, never over aircraft
            tk = (k + 1) * c.dt
            near = watch and tk <= g["avoid_horizon_s"]
            if g["avoid_grow"] > 0:  # m: the neighbour may turn
                radius = tensor(g["avoid_m"] + g["avoid_grow"] * 0.5 * v * r_max * tk * tk)
            # the first decision (which may fly `first`) eager, the rest compiled with `compile`: one graph
            step = self._plan_step_compiled if (self.compiled and k > 0) else self._plan_step
            a, s = step(s, const, first if k == 0 else None, track_flags[k >= 2], near, intent, radius)
            if a0 is None:
                a0 = a
        x, y, margin, close, demand = s["x"], s["y"], s["margin"], s["close"], s["demand"]
        if sense is not None:
            dmin_k, sense = s["dmin_k"], s["sense"]
            # the pair keeps the sense in which its nominal paths pass (the sign of r x dv is the same seen
            # from either aircraft): a plan that passes the other way counts as a conflict as deep as its
            # pass is wide, so both aircraft widen the gap on the same side
            R = g["avoid_m"]
            nominal = sense[..., nominal_plan : nominal_plan + 1, :]
            rule = (dmin_k[..., nominal_plan : nominal_plan + 1, :] < 3 * R) & (nominal != 0)
            d_eff = torch.where(rule & (sense != nominal), dmin_k - 2 * R, dmin_k)  # free beyond 3 R
            d_eff = torch.where(ok.unsqueeze(-2), d_eff, torch.full_like(d_eff, float("inf"))).amin(-1)
            close = ((R - d_eff) / R).clamp_min(0.0)
        miss = torch.sqrt((x - xf) ** 2 + (y - yf) ** 2)
        cost = (miss / 1000.0 + g["w_boundary"] * (g["boundary_m"] - margin).clamp_min(0.0) / 1000.0
                + g["w_avoid"] * close + g["w_turn"] * d.abs()
                + g["w_curv"] * (demand - g["curv_soft"]).clamp_min(0.0))
        best = torch.argmin(cost, -1, keepdim=True)
        if a0 is None:  # t_go = 0 everywhere
            a0 = torch.zeros_like(x)
        if self.debug is not None:
            self.debug.update(delta=d.gather(-1, best).squeeze(-1), cost=cost.gather(-1, best).squeeze(-1),
                              miss_pred=miss.gather(-1, best).squeeze(-1),
                              margin_pred=margin.gather(-1, best).squeeze(-1),
                              close_pred=close.gather(-1, best).squeeze(-1))
        pick = lambda t: torch.gather(t, -1, best).squeeze(-1)  # noqa: E731
        return pick(a0), pick(d), pick(cost), close

    # ------------------------------------------------------------------ the law
    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {observation.shape[-1]} features; the layout has {self.obs_dim}")
        with torch.no_grad():
            st = self._state(observation)
            a = self._safety_layers(st, observation, self._select(st, observation))
        return a.unsqueeze(-1)

    def _safety_layers(self, st, obs, a, handed=None):
        """5-7 on top of an action: planner switch, escape reflex, separation layer, look-ahead deconfliction,
        geofence (each off at a zero gain). `handed` [...]: aircraft the planner flies whatever the check."""
        a, self.switched = self._switch(st, obs, a, handed)
        return self._geofence(st, self._deconflict(st, obs, self._separate(st, obs, self._escape(st, obs, a))))

    # ------------------------------------------------------------------ 5a: planner switch
    def _switch(self, st, obs, a, handed=None):
        """Another policy's action `a`, followed by this law to t_f, is one more plan for the predictor of 3.;
        where that plan comes within `avoid_m` of a neighbour over `avoid_horizon_s` (the neighbours as the
        planner predicts them: with `avoid_intent`, flying this law to their own targets), or where the
        aircraft is `handed` to the planner, it flies the cheapest plan instead (which may still be that
        one). Returns the actions and which aircraft the planner flew [...]."""
        if self.gains["switch"] <= 0 or self.k == 0 or self.gains["avoid_m"] <= 0:
            return a, torch.zeros_like(a, dtype=torch.bool)
        # two stages: the policy's plan alone for every aircraft, then the whole predictor only for those
        # in conflict (a few percent of decisions), gathered into one flat batch
        zero = torch.zeros(*a.shape, 1, dtype=a.dtype, device=a.device)
        _, _, _, close = self._evaluate(st, obs, zero, first=a)
        conflict = close[..., 0] > 0
        if handed is not None:
            conflict = conflict | handed
        if self.debug is not None:
            self.debug.update(switch=conflict)
        if not bool(conflict.any()):
            return a, conflict
        sub = {k: v[conflict] for k, v in st.items()}
        d = torch.cat([torch.zeros(1, dtype=self.deltas.dtype), self.deltas]).to(a.device, a.dtype)
        a_best, _, _, _ = self._evaluate(sub, obs[conflict], d.expand(sub["x"].shape[0], -1), first=a[conflict])
        out = a.clone()
        out[conflict] = a_best
        return out, conflict

    # ------------------------------------------------------------------ 5: last-moment separation
    def _escape(self, st, obs, a):
        """A neighbour whose straight-line closest approach is nearer than `escape_m` within
        `escape_s` (and before t_f) makes the aircraft turn at full rate away from the side of that
        point (right when it is dead ahead); each aircraft's turn widens the miss, so both add up."""
        c, g = self.cfg, self.gains
        if self.k == 0 or g["escape_m"] <= 0:
            return a
        rel, relv = self._neighbours(obs)
        t_cpa = closest_approach_time(rel[..., 0], rel[..., 1], relv[..., 0], relv[..., 1])
        cpa = rel + relv * t_cpa.unsqueeze(-1)
        d_cpa = torch.sqrt((cpa * cpa).sum(-1))
        horizon = torch.minimum(st["t_go"], torch.full_like(st["t_go"], g["escape_s"])).unsqueeze(-1)
        threat = (d_cpa < g["escape_m"]) & (t_cpa > 0) & (t_cpa < horizon) & torch.isfinite(d_cpa)
        urgency = torch.where(threat, t_cpa, torch.full_like(t_cpa, float("inf")))
        j = torch.argmin(urgency, -1, keepdim=True)  # the most imminent threat
        my = torch.gather(cpa[..., 1], -1, j).squeeze(-1)
        dc = torch.gather(d_cpa, -1, j).squeeze(-1)
        away = torch.where((my > 0) | (dc <= 50.0), -torch.ones_like(my), torch.ones_like(my))
        a_esc = (g["kd"] * (away - st["r"] / c.yaw_rate_max)).clamp(-1.0, 1.0)
        hit = threat.any(-1)
        if self.debug is not None:
            self.debug.update(escape=hit)
        return torch.where(hit, a_esc, a)

    # ------------------------------------------------------------------ 6: predictive separation
    def _separate(self, st, obs, a):
        """Predict, in the aircraft's body frame, each observed neighbour on its own current yaw rate
        (a shared state, "neighbor_yaw_rate") and the aircraft itself under its plan (this step's
        action for dt, then a steady rate) and under turns to the yaw rates `sep_rates` (units of
        r_max, both sides). The relative motion is wind-free (both drift alike). If under the plan
        the closest approach over the horizon (swept between prediction instants) falls below `sep_m`
        and nearer than now, fly the gentlest turn that keeps `sep_m` (ties to the right: rules of the
        air), or, if none does, the one that opens the gap most."""
        c, g, v, r_max = self.cfg, self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        if self.k == 0 or g["sep_m"] <= 0 or "neighbor_yaw_rate" not in self.sl:
            return a
        rel, relv, r_j, psi_j, ok = self._neighbour_tracks(obs, g["sep_give_way"] > 0)
        qx, qy = rel[..., 0], rel[..., 1]  # neighbour position, own body frame at t = 0
        # options [..., 1 + 2R]: the plan, then target rates -rho, +rho for each rho (right first)
        rates = []
        for rho in g["sep_rates"]:
            rates += [-float(rho), float(rho)]
        target = torch.tensor(rates, dtype=a.dtype, device=a.device) * r_max  # [2R]
        n_opt = 1 + target.numel()
        shape = a.shape + (n_opt,)
        r0 = st["r"].unsqueeze(-1).expand(shape)
        r, psi = r0, torch.zeros(shape, dtype=a.dtype, device=a.device)
        px, py = torch.zeros_like(psi), torch.zeros_like(psi)
        qx, qy, psi_j, r_j = (t.unsqueeze(-2) for t in (qx, qy, psi_j, r_j))  # [..., 1, k]
        d_now = torch.hypot(qx, qy).squeeze(-2)
        h = float(g["sep_step_s"])
        horizon = torch.minimum(st["t_go"], torch.full_like(st["t_go"], g["sep_horizon_s"])).unsqueeze(-1)
        dmin = torch.full(shape + (self.k,), float("inf"), dtype=a.dtype, device=a.device)
        u_plan = (a * c.u_max).unsqueeze(-1)
        for i in range(int(math.ceil(g["sep_horizon_s"] / h - 1e-9))):  # prediction instants, not aircraft
            t1 = (i + 1) * h
            plan_u = u_plan if t1 <= c.dt + 1e-9 else torch.zeros_like(u_plan)  # the plan holds a for dt
            turn_u = (target - r[..., 1:]).clamp(-c.u_max * h, c.u_max * h) / h
            r_new = (r + torch.cat([plan_u, turn_u], -1) * h).clamp(-r_max, r_max)
            psi_new = psi + 0.5 * h * (r + r_new)
            npx, npy = px + h * v * torch.cos(0.5 * (psi + psi_new)), py + h * v * torch.sin(0.5 * (psi + psi_new))
            nqx = qx + h * v * torch.cos(psi_j + 0.5 * r_j * h)
            nqy = qy + h * v * torch.sin(psi_j + 0.5 * r_j * h)
            r0x, r0y = qx - px.unsqueeze(-1), qy - py.unsqueeze(-1)  # [..., n_opt, k]
            drx, dry = nqx - npx.unsqueeze(-1) - r0x, nqy - npy.unsqueeze(-1) - r0y
            d = _swept_distance(r0x, r0y, drx, dry)
            live = (torch.full_like(horizon, t1 - h) < horizon).unsqueeze(-1)  # [..., 1, 1]
            dmin = torch.where(live, torch.minimum(dmin, d), dmin)
            px, py, psi, r = npx, npy, psi_new, r_new
            qx, qy, psi_j = nqx, nqy, psi_j + r_j * h
        dmin = torch.where(ok.unsqueeze(-2), dmin, torch.full_like(dmin, float("inf"))).amin(-1)  # [..., n_opt]
        now = torch.where(ok, d_now, torch.full_like(d_now, float("inf"))).amin(-1)
        threat = (dmin[..., 0] < g["sep_m"]) & (dmin[..., 0] < now - 1.0)
        turns = dmin[..., 1:]
        safe = turns >= g["sep_m"]
        first_safe = torch.argmax(safe.to(torch.int8), -1)  # the gentlest safe turn (options are ordered)
        widest = torch.argmax(turns, -1)
        pick = torch.where(safe.any(-1), first_safe, widest)
        rate = target[pick] / r_max
        turn = threat & (turns.gather(-1, pick.unsqueeze(-1)).squeeze(-1) > dmin[..., 0] + 1.0)
        a_turn = (g["kd"] * (rate - st["r"] / r_max) * r_max / (c.u_max * c.dt)).clamp(-1.0, 1.0)
        if self.debug is not None:
            self.debug.update(separate=turn)
        return torch.where(turn, a_turn, a)

    # ------------------------------------------------------------------ 6b: look-ahead deconfliction
    def _deconflict(self, st, obs, a):
        """A look-ahead separation layer that keeps the target reachable. In the air frame (wind-free:
        both aircraft drift alike; the aim point A = target - w t_go is fixed there) and the aircraft's
        body axes, each observed neighbour is flown on its own yaw rate and the aircraft on its plan (the
        action for dt, then the yaw rate it reached) for
        `dc_horizon_s` (no further than t_f), at `dc_step_s`. Where the plan comes within `dc_m` of a
        neighbour, and nearer than now, the action is replaced by the law's loop toward a heading offset
        from `dc_turns_deg` (both sides, each flown ahead the same way) that keeps `dc_m` at the least
        cost: w_dc_turn per rad by which its heading at the horizon T differs from the plan's, plus
        w_dc_excess per km by which the range excess it leaves falls short of `dc_excess_m`. That excess
        is v (t_go - T) - |A - p(T)| less what the full-rate turn onto A then costs (R (eps - 2 sin(eps/2)),
        R = v / r_max, eps the heading error to A): a turn that spends the excess the target needs is a
        miss. Where no offset keeps dc_m, the one that opens the gap most."""
        c, g, v, r_max = self.cfg, self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        if self.k == 0 or g["dc_m"] <= 0 or "neighbor_yaw_rate" not in self.sl:
            return a
        rel, relv, r_j, psi_j, ok = self._neighbour_tracks(obs, g["dc_give_way"] > 0)
        psi_j = psi_j.unsqueeze(-2)
        qx, qy, r_j = rel[..., 0].unsqueeze(-2), rel[..., 1].unsqueeze(-2), r_j.unsqueeze(-2)  # [..., 1, k]
        turns = torch.tensor([s * math.radians(t) for t in g["dc_turns_deg"] for s in (-1.0, 1.0)],
                             dtype=a.dtype, device=a.device)  # right (-) before left (+) at equal offsets
        n_opt = 1 + turns.numel()
        shape = a.shape + (n_opt,)
        offset = torch.cat([torch.zeros(1, dtype=a.dtype, device=a.device), turns]).expand(shape)
        is_plan = torch.zeros(n_opt, dtype=torch.bool, device=a.device)
        is_plan[0] = True
        r = st["r"].unsqueeze(-1).expand(shape)
        psi = torch.zeros(shape, dtype=a.dtype, device=a.device)
        px, py = torch.zeros_like(psi), torch.zeros_like(psi)
        u_plan = (a * c.u_max).unsqueeze(-1).expand(shape)
        h = float(g["dc_step_s"])
        t_go = st["t_go"].unsqueeze(-1)
        horizon = t_go.clamp(max=g["dc_horizon_s"])  # [..., 1]
        dmin = torch.full(shape + (self.k,), float("inf"), dtype=a.dtype, device=a.device)
        # the aim point in the air frame and body axes (fixed there in a steady wind)
        c0, s0 = torch.cos(st["phi"]), torch.sin(st["phi"])
        ax = st["xf"] - st["wx"] * st["t_go"] - st["x"]
        ay = st["yf"] - st["wy"] * st["t_go"] - st["y"]
        bx, by = (c0 * ax + s0 * ay).unsqueeze(-1), (-s0 * ax + c0 * ay).unsqueeze(-1)
        for i in range(int(math.ceil(g["dc_horizon_s"] / h - 1e-9))):  # prediction instants, not aircraft
            t1 = (i + 1) * h
            r_d = (g["kp"] * _wrap(offset - psi)).clamp(-1.0, 1.0)
            u_law = (g["kd"] * (r_d - r / r_max)).clamp(-1.0, 1.0) * c.u_max
            # the plan: the action for dt, then the yaw rate it reached (u = 0)
            u_hold = torch.where(torch.full_like(r, t1) <= c.dt + 1e-9, u_plan, torch.zeros_like(u_plan))
            u = torch.where(is_plan, u_hold, u_law)
            psi_new, r_new = yaw_at(psi, r, u, h, r_max)
            live = torch.full_like(horizon, t1 - h) < horizon  # [..., 1]
            npx = torch.where(live, px + h * v * torch.cos(0.5 * (psi + psi_new)), px)
            npy = torch.where(live, py + h * v * torch.sin(0.5 * (psi + psi_new)), py)
            nqx = qx + h * v * torch.cos(psi_j + 0.5 * r_j * h)
            nqy = qy + h * v * torch.sin(psi_j + 0.5 * r_j * h)
            r0x, r0y = qx - px.unsqueeze(-1), qy - py.unsqueeze(-1)  # [..., n_opt, k]
            drx, dry = nqx - npx.unsqueeze(-1) - r0x, nqy - npy.unsqueeze(-1) - r0y
            d = _swept_distance(r0x, r0y, drx, dry)
            dmin = torch.where(live.unsqueeze(-1), torch.minimum(dmin, d), dmin)
            px, py, psi, r = npx, npy, torch.where(live, psi_new, psi), torch.where(live, r_new, r)
            qx, qy, psi_j = nqx, nqy, psi_j + r_j * h
        dmin = torch.where(ok.unsqueeze(-2), dmin, torch.full_like(dmin, float("inf"))).amin(-1)  # [..., n_opt]
        now = torch.where(ok, torch.hypot(rel[..., 0], rel[..., 1]), torch.full_like(r_j[..., 0, :], float("inf"))).amin(-1)
        threat = (dmin[..., 0] < g["dc_m"]) & (dmin[..., 0] < now - 1.0)
        # excess left after the horizon, less what turning onto the aim point then takes at full rate
        # (radius R = v / r_max; a turn by eps flies R eps for a chord of 2 R sin(eps / 2))
        eps = _wrap(torch.atan2(by - py, bx - px) - psi).abs()
        excess = (v * (t_go - horizon) - torch.hypot(bx - px, by - py)
                  - v / r_max * (eps - 2.0 * torch.sin(0.5 * eps)))  # m, [..., n_opt]
        cost = (g["w_dc_turn"] * _wrap(psi - psi[..., :1]).abs()  # rad of heading away from the plan's
                + g["w_dc_excess"] * (g["dc_excess_m"] - excess).clamp_min(0.0) / 1000.0)
        cost, gap = cost[..., 1:], dmin[..., 1:]
        safe = gap >= g["dc_m"]
        pick = torch.where(safe.any(-1), torch.where(safe, cost, torch.full_like(cost, float("inf"))).argmin(-1),
                           gap.argmax(-1))
        turn = threat & (gap.gather(-1, pick.unsqueeze(-1)).squeeze(-1) > dmin[..., 0] + 1.0)
        head = turns[pick]
        r_d = (g["kp"] * head).clamp(-1.0, 1.0)
        a_turn = (g["kd"] * (r_d - st["r"] / r_max)).clamp(-1.0, 1.0)
        if self.debug is not None:
            self.debug.update(deconflict=turn)
        return torch.where(turn, a_turn, a)

    # ------------------------------------------------------------------ 7: geofence
    def _geofence(self, st, a):
        """Fly the action for one decision (dt) and then a full-rate left or right turn, for `fence_s` in
        all (1 s steps, in the estimated wind, and no further than t_f: the flight ends there). When even
        the better of the two recoveries would come within `fence_m` of an edge of the task space, the
        action is not taken: the aircraft turns now, at full rate, to the side whose turn keeps the most
        margin (the side of the target when its turn keeps `fence_m`). Checking the recovery after the
        action (not from the current state) is what makes this the last moment: the action is held for dt
        before the next decision can turn back."""
        c, g, v, r_max = self.cfg, self.gains, self.cfg.v_xy, self.cfg.yaw_rate_max
        if g["fence_m"] <= 0:
            return a
        # options: [the action, then left; the action, then right; left now; right now]
        side = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=a.dtype, device=a.device)
        holds = torch.tensor([True, True, False, False], device=a.device)
        # all 1 s prediction instants at once, on a trailing time axis [..., 4, S]: the heading is exact
        # in closed form (dynamics.yaw_at: the action held for dt, then the full-rate turn), the position
        # sums 1 s chords at the mid-step heading, in the estimated wind
        e = lambda t: t.unsqueeze(-1).unsqueeze(-1)  # noqa: E731  [...] -> [..., 1, 1]
        n_steps = int(math.ceil(g["fence_s"]))
        ts = torch.arange(1, n_steps + 1, dtype=a.dtype, device=a.device)  # s, end of each step
        n_hold = float(int(math.ceil(c.dt - 1e-9)))  # whole 1 s steps on which the action is held
        t_a = torch.where(holds.unsqueeze(-1), ts.clamp(max=n_hold), torch.zeros_like(ts))  # [4, S]
        phi_a, r_a = yaw_at(e(st["phi"]), e(st["r"]), e(a * c.u_max), t_a, r_max)
        phi_t, _ = yaw_at(phi_a, r_a, (side * c.u_max).unsqueeze(-1), ts - t_a, r_max)  # [..., 4, S]
        phi_0 = e(st["phi"]).expand(*phi_t.shape[:-1], 1)
        mid = 0.5 * (torch.cat([phi_0, phi_t[..., :-1]], -1) + phi_t)
        x = e(st["x"]) + torch.cumsum(v * torch.cos(mid) + e(st["wx"]), -1)
        y = e(st["y"]) + torch.cumsum(v * torch.sin(mid) + e(st["wy"]), -1)
        gap = torch.minimum(torch.minimum(x, c.space_x - x), torch.minimum(y, c.space_y - y))
        flying = (ts - 1.0) < e(st["t_go"])  # only while still flying (the flight ends at t_f)
        margin = torch.where(flying, gap, torch.full_like(gap, float("inf"))).amin(-1)  # [..., 4]
        need = margin[..., :2].amax(-1) < g["fence_m"]
        # the side of the target if its turn keeps fence_m (the other may lead into a corner, away from
        # the target, where the next override has no room left), else the side that keeps the most margin
        los = torch.atan2(st["yf"] - st["y"], st["xf"] - st["x"]) - st["phi"]
        toward = torch.where(torch.sin(los) >= 0, 0, 1)  # 0 = left, 1 = right
        now = margin[..., 2:]
        best = torch.where(now.gather(-1, toward.unsqueeze(-1)).squeeze(-1) >= g["fence_m"], toward,
                           torch.argmax(now, -1))
        if self.debug is not None:
            self.debug.update(fence=need, fence_margin=margin)
        return torch.where(need, side[best], a)

    def shield(self, observation: torch.Tensor, action: torch.Tensor, handed: torch.Tensor | None = None) -> torch.Tensor:
        """The law's safety layers (planner switch, escape reflex, separation layer, deconfliction, geofence)
        applied to another policy's normalised action [..., N] in [-1, 1], from the same observation
        [..., N, obs_dim]; `handed` [..., N]: aircraft the switch's planner flies in any case. Which aircraft
        the planner flew is left in `self.switched`."""
        with torch.no_grad():
            return self._safety_layers(self._state(observation), observation, action, handed)


class _LawModule(torch.nn.Module):
    def __init__(self, law: RangeExcessGuidance):
        super().__init__()
        self.law = law

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.law(observation)


def make_baseline_policy(env, **gains) -> TensorDictModule:
    """A TensorDictModule reading ("agents", "observation") and writing ("agents", "action"),
    so that `env.rollout(env.max_steps, make_baseline_policy(env))` works."""
    law = RangeExcessGuidance(env.cfg, env.layout, **gains)
    return TensorDictModule(_LawModule(law), in_keys=[("agents", "observation")],
                            out_keys=[("agents", "action")])
