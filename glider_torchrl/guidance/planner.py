"""The classical planner: a predictor-corrector over turn-ons, each plan flown to t_f.

The plans "turn to the heading phi + delta, then follow the law" (guidance.law) for delta on a grid over
[-max_turn_deg, max_turn_deg] (then a finer grid around the best) are simulated to t_f with the env's
kinematics and the same control loop in the sensed (steady) wind, and the plan of least cost is flown:
    predicted miss (km)
    + w_boundary * intrusion of the predicted ground track into a `boundary_m` margin of the task space
    + w_avoid * approach of a neighbour within `avoid_m` over `avoid_horizon_s` (neighbours on their observed
      yaw rates, or with `intent` flying this law to their own targets, from the datalink)
    + w_turn * |delta| + w_curv * (arc turn rate the plan relies on beyond `curv_soft` r_max).
With `sense`, a plan that passes a neighbour on the other side than the nominal plan counts as a conflict
`sense_penalty` avoid_m nearer than its pass; with `avoid_fade_mps`, a pass t s ahead counts as t * avoid_fade_mps
wider than predicted (the later conflicts, which later decisions still resolve, count less than the imminent).

Inputs are the aircraft's own state (`Layout.own_state`) and its neighbour tracks (`Layout.tracks` of the
observation or of the datalink) over any leading shape [...]; Python loops run over predicted time steps
only, never over aircraft.
"""

from __future__ import annotations

import math
import warnings

import torch

from ..sim.config import ScenarioConfig
from .gains import LawGains, PlannerGains
from .law import Law, swept_closest

_COMPILED: dict = {}  # (scenario, gains, law) -> one compiled Planner, shared by every layer of a process


def compiled_planner(
    cfg: ScenarioConfig, gains: PlannerGains = PlannerGains(), law: LawGains = LawGains()
) -> "Planner":
    """A compiled Planner of these constants, built once per process: the maps of a run's training and evaluation
    envs share one compiled predictor (dynamic shapes: any batch), instead of compiling it once per layer."""
    key = (repr(cfg), repr(gains), repr(law))
    if key not in _COMPILED:
        _COMPILED[key] = Planner(cfg, gains, law).compile()
    return _COMPILED[key]


class Planner:
    def __init__(self, cfg: ScenarioConfig, gains: PlannerGains = PlannerGains(), law: LawGains = LawGains()):
        self.cfg, self.g, self.law = cfg, gains.validate(), Law(cfg, law)
        st = float(gains.turn_step_deg)
        n = int(round(gains.max_turn_deg / st))
        self._grid = (n, math.radians(st))
        self.deltas = self.turn_ons(torch.empty(0))
        self.straight = n  # the index of the straight-on plan (delta = 0): the pass sense's reference
        fs = float(gains.fine_step_deg)
        nf = int(round(0.5 * st / fs - 1e-9)) if fs > 0 else 0
        self.fine = [i * math.radians(fs) for i in range(-nf, nf + 1) if i != 0]
        self.compiled = False
        # traced: the prediction's time loop as a torch while_loop (a graph of one step, for torch.export:
        # deploy.step), not a Python loop
        self.traced = False

    def turn_ons(self, like: torch.Tensor) -> torch.Tensor:
        """rad [J]: the coarse turn-ons, in `like`'s dtype and device, built afresh (a traced graph captures no
        tensor constant)."""
        n, step = self._grid
        return torch.arange(-n, n + 1, dtype=torch.float32, device=like.device).to(like.dtype) * step

    def compile(self) -> "Planner":
        """Fuse the predictor's per-decision step with torch.compile: ~100 small operations on a few hundred
        plans, whose cost on a CPU is their overhead. Results equal the eager ones to float rounding (which can
        flip a near-tie between plans); where a compile fails, a warning, and eager from then on."""
        compiled = torch.compile(self._plan_step, dynamic=True)

        def guarded(*args):
            try:
                return compiled(*args)
            except Exception as e:  # noqa: BLE001  (any backend failure: missing compiler, unsupported op)
                warnings.warn(
                    f"the planner's compiled predictor failed ({type(e).__name__}: {e}); running it eager",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self.compiled = False
                return self._plan_step(*args)

        self._plan_step_compiled = guarded
        self.compiled = True
        return self

    # ------------------------------------------------------------------ the plans
    def plan(self, st: dict, nb: dict | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The best plan per aircraft, its first action and its turn-on (rad) [...]: a coarse grid of turn-ons,
        then a finer one around the best."""
        d = self.turn_ons(st["x"]).expand(*st["x"].shape, -1)
        a, best = self.evaluate(st, nb, d, nominal_plan=self.straight)[:2]
        return self.refine(st, nb, a, best)

    def refine(
        self, st: dict, nb: dict | None, a: torch.Tensor, best: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The finer grid around the best coarse turn-on `best` [...] (rad; `a` its first action): the best plan's
        first action and turn-on [...]. The second half of `plan`, for a caller that has the coarse plans."""
        fine = torch.tensor(self.fine, dtype=best.dtype, device=best.device)
        if fine.numel() == 0:
            return a, best
        lim = math.radians(self.g.max_turn_deg)
        d2 = torch.cat([best.unsqueeze(-1), (best.unsqueeze(-1) + fine).clamp(-lim, lim)], -1)
        # the fine grid's column 0 is the best coarse plan: with `sense` the pass sense is taken from it
        return tuple(self.evaluate(st, nb, d2, nominal_plan=0)[:2])

    def with_first(self, st: dict, nb: dict, first: torch.Tensor) -> torch.Tensor:
        """The cheapest of: `first` [...] (another policy's action) for one decision then the law, and every
        coarse turn-on; its first action [...]."""
        d = self.turn_ons(first)
        d = torch.cat([torch.zeros_like(d[:1]), d])
        return self.evaluate(st, nb, d.expand(*first.shape, -1), first=first)[0]

    def conflict(self, st: dict, nb: dict, first: torch.Tensor, chosen: torch.Tensor | None = None) -> torch.Tensor:
        """[...] bool: `first` loses separation the planner would keep: the best recovery from it (a plan that
        flies `first` for one decision, then turns on by a coarse delta and follows the law to t_f) comes
        deeper within avoid_m of a neighbour than the planner's own choice among its coarse turn-ons (the
        cheapest by its cost) does. `chosen` [...]: that choice's depth, where known (the conflict map's, of
        the same gains): only the recoveries, and the planner's straight plan for the pass sense, are flown."""
        d = self.turn_ons(first).expand(*first.shape, -1)
        J = d.shape[-1]
        straight = self.straight
        rec = first.unsqueeze(-1).expand_as(d)
        if chosen is None:
            own = torch.full_like(d, float("nan"))  # NaN: the law's own first action
            *_, close, cost = self.evaluate(
                st, nb, torch.cat([d, d], -1), first=torch.cat([rec, own], -1), nominal_plan=J + straight
            )
            chosen = torch.gather(close[..., J:], -1, cost[..., J:].argmin(-1, keepdim=True)).squeeze(-1)
        else:
            own = torch.full_like(d[..., :1], float("nan"))
            close = self.evaluate(
                st,
                nb,
                torch.cat([d, d[..., straight : straight + 1]], -1),
                first=torch.cat([rec, own], -1),
                nominal_plan=J,
            )[3]
        return close[..., :J].amin(-1) > chosen + self.CONFLICT_TOL

    # depth (of avoid_m) by which the best recovery may be worse than the planner's choice: float rounding only
    CONFLICT_TOL = 1e-3

    def _plan_step(self, s, const, first, track_demand, near: bool, intent: bool, radius):
        """One decision of the plans: the law's action (replaced by `first` when given: [..., J] every plan's
        where not NaN, [...] plan 0's), the own
        aircraft and (when `near`, within the avoidance horizon; `radius` m the conflict distance) its
        neighbours advanced over dt, and the running margin to the edges, closeness and arc-rate demand.
        A pure function of tensors (`s`, `const` are left unchanged), so that `compile` can fuse it."""
        c, law = self.cfg, self.law
        s = dict(s)
        x, y, phi, r, t_go = s["x"], s["y"], s["phi"], s["r"], s["t_go"]
        xf, yf, wx, wy = const["xf"], const["yf"], const["wx"], const["wy"]
        live = t_go > 1e-6
        a, err, ff = law.command(x, y, phi, r, t_go, xf, yf, wx, wy, s["head"], s["turning"])
        demand = torch.maximum(s["demand"], torch.where(live, ff.abs(), torch.zeros_like(ff)))
        s["demand"] = torch.where(track_demand, demand, s["demand"])
        if first is not None:
            f = first.to(a.dtype)
            a = (
                torch.where(torch.isnan(f), a, f)
                if f.shape == a.shape
                else torch.cat([f.unsqueeze(-1), a[..., 1:]], -1)
            )
        s["turning"] = s["turning"] & (err.abs() > math.radians(self.g.reach_deg))
        px, py = x, y
        x, y, phi, r = law.advance(x, y, phi, r, a, wx, wy, live)
        s.update(x=x, y=y, phi=phi, r=r, t_go=(t_go - c.dt).clamp_min(0.0))
        m = torch.minimum(torch.minimum(x, c.space_x - x), torch.minimum(y, c.space_y - y))
        s["margin"] = torch.minimum(s["margin"], m)
        if near:
            nx, ny, n_psi, n_r = s["nx"], s["ny"], s["n_psi"], s["n_r"]
            wxk, wyk = const["wxk"], const["wyk"]
            # the neighbour over this step, then the closest approach over the step: relative motion on
            # a straight line between instants
            if intent:
                n_tgo = s["n_tgo"]
                na = neighbour_action(law, s, const, math.radians(self.g.reach_deg))
                qx, qy, n_psi_next, n_r = law.advance(nx, ny, n_psi, n_r, na, wxk, wyk, n_tgo > 1e-6)
                s["n_tgo"] = (n_tgo - c.dt).clamp_min(0.0)
            else:  # a chord of its circle
                psi_m = n_psi + 0.5 * n_r * c.dt
                qx = nx + c.dt * (c.v_xy * torch.cos(psi_m) + wxk)
                qy = ny + c.dt * (c.v_xy * torch.sin(psi_m) + wyk)
                n_psi_next = n_psi + n_r * c.dt
            r0x = px.unsqueeze(-1) - nx.unsqueeze(-2)  # [..., J, k]
            r0y = py.unsqueeze(-1) - ny.unsqueeze(-2)
            drx = x.unsqueeze(-1) - qx.unsqueeze(-2) - r0x
            dry = y.unsqueeze(-1) - qy.unsqueeze(-2) - r0y
            s.update(nx=qx, ny=qy, n_psi=n_psi_next, n_r=n_r)
            cpx, cpy = swept_closest(r0x, r0y, drx, dry)
            dist = torch.hypot(cpx, cpy)
            if self.g.avoid_fade_mps > 0:  # a conflict further ahead counts as a wider pass: t s ahead, + fade t m
                s["t_ahead"] = s["t_ahead"] + c.dt  # s, the end of this step
                dist = dist + self.g.avoid_fade_mps * s["t_ahead"]
            if "sense" in s:  # per neighbour: nearest approach so far and the sense it passes in
                turn = torch.sign(cpx * dry - cpy * drx)  # sign of r x dr
                nearer = (dist < s["dmin_k"]) & live.unsqueeze(-1)
                s["dmin_k"], s["sense"] = torch.where(nearer, dist, s["dmin_k"]), torch.where(nearer, turn, s["sense"])
            dist = torch.where(const["ok"].unsqueeze(-2), dist, torch.full_like(dist, float("inf"))).amin(-1)
            dist = torch.where(live, dist, torch.full_like(dist, float("inf")))
            s["close"] = torch.maximum(s["close"], ((radius - dist) / radius).clamp_min(0.0))
        return a, s

    def _neighbours(self, st: dict, nb: dict):
        """The neighbours in the world frame, ready for the prediction: state s and constants const."""
        c0, s0 = torch.cos(st["phi"]).unsqueeze(-1), torch.sin(st["phi"]).unsqueeze(-1)
        rel, relv, gv = nb["rel"], nb["relv"], nb["gv"]
        nx, ny = track_positions(st, rel)
        nvx = gv[..., 0:1] + c0 * relv[..., 0] - s0 * relv[..., 1]
        nvy = gv[..., 1:2] + s0 * relv[..., 0] + c0 * relv[..., 1]
        ok = torch.isfinite(nx) & torch.isfinite(nvx)
        nx, ny = nx.nan_to_num(1e9, 1e9, 1e9), ny.nan_to_num(1e9, 1e9, 1e9)
        nvx, nvy = torch.where(ok, nvx, torch.zeros_like(nvx)), torch.where(ok, nvy, torch.zeros_like(nvy))
        # its air heading (ground velocity less the own wind estimate) turning at its observed yaw rate
        wxk, wyk = st["wx"].unsqueeze(-1), st["wy"].unsqueeze(-1)
        s = dict(nx=nx, ny=ny, n_psi=torch.atan2(nvy - wyk, nvx - wxk), n_r=nb["yaw_rate"].nan_to_num(0.0))
        const = dict(wxk=wxk, wyk=wyk, ok=ok)
        intent = self.g.intent and "target" in nb
        if intent:  # the neighbour flies this law (no turn-on) to its own target: its path to t_f
            tgt = nb["target"].nan_to_num(0.0)
            const.update(nxf=tgt[..., 0], nyf=tgt[..., 1], no_turn=torch.zeros_like(nx, dtype=torch.bool))
            s["n_tgo"] = st["t_go"].unsqueeze(-1).expand_as(nx)
        return s, const, intent

    def _predict(self, s: dict, const: dict, first, t_go: torch.Tensor, watch: bool, intent: bool, like: torch.Tensor):
        """The plans' state s once every aircraft of the batch has landed (the latest t_go), and every plan's
        first action. `traced`: the decisions after the first run as one torch while_loop of the same step."""
        c, g = self.cfg, self.g
        # tensors, not Python numbers, so that the compiled step is one graph for every later step
        track_flags = (torch.tensor(False, device=like.device), torch.tensor(True, device=like.device))
        radius = torch.tensor(g.avoid_m, dtype=like.dtype, device=like.device)
        if not self.traced:
            steps = int(math.ceil(float(t_go.max()) / c.dt - 1e-6)) if t_go.numel() else 0
            if steps == 0:  # t_go = 0 everywhere
                return torch.zeros_like(like), s
        # the first decision (which may fly `first`) eager, the rest compiled with `compile`: one graph
        a0, s = self._plan_step(
            s, const, first, track_flags[False], watch and c.dt <= g.avoid_horizon_s, intent, radius
        )
        if not self.traced:
            step = self._plan_step_compiled if self.compiled else self._plan_step
            for k in range(1, steps):  # loop over predicted time steps, never over aircraft
                near = watch and (k + 1) * c.dt <= g.avoid_horizon_s
                s = step(s, const, None, track_flags[k >= 2], near, intent, radius)[1]
            return a0, s
        from torch._higher_order_ops.while_loop import while_loop

        keys = sorted(s)
        # a loop's inputs may not alias each other (the decoded state is views of one observation)
        const = {n: v.clone(memory_format=torch.contiguous_format) for n, v in const.items()}
        s = {n: v.clone(memory_format=torch.contiguous_format) for n, v in s.items()}
        horizon = torch.tensor(g.avoid_horizon_s, dtype=like.dtype, device=like.device)
        watched = ("close", "dmin_k", "sense", "t_ahead", "nx", "ny", "n_psi", "n_r", "n_tgo")

        def body(k, *vals):
            old = dict(zip(keys, vals))
            new = self._plan_step(old, const, None, k >= 2, watch, intent, radius)[1]
            near = (k + 1).to(
                like.dtype
            ) * c.dt <= horizon  # past the horizon nothing watched moves: the eager loop's `near`
            new = {n: torch.where(near, v, old[n]) if n in watched else v for n, v in new.items()}
            # a loop's outputs may not alias its inputs, and keep their layout
            new = {
                n: v.clone(memory_format=torch.contiguous_format) if v is old[n] else v.contiguous()
                for n, v in new.items()
            }
            return (k + 1, *(new[n] for n in keys))

        # as the Python loop, in double precision as Python's float: to the latest landing
        steps = torch.ceil(t_go.amax().double() / c.dt - 1e-6).long()
        k0 = torch.ones((), dtype=torch.int64, device=like.device)
        out = while_loop(lambda k, *vals: k < steps, body, (k0, *(s[n] for n in keys)))
        return torch.where(steps > 0, a0, torch.zeros_like(a0)), dict(zip(keys, out[1:]))

    def evaluate(self, st: dict, nb: dict | None, d: torch.Tensor, first=None, nominal_plan=0):
        """Simulate the plans "turn on by d [..., J] (rad), then the law" to t_f; returns the first action of
        the cheapest plan, its turn-on, its cost, every plan's approach to the neighbours [..., J] (0 =
        clear of avoid_m) and every plan's cost [..., J]. With `first` [...], plan 0 flies that action for the first
        decision instead; with `first` [..., J], every plan does."""
        g = self.g
        J = d.shape[-1]
        e = lambda t: t.unsqueeze(-1).expand(*t.shape, J)  # noqa: E731
        x = e(st["x"])
        s = dict(
            x=x,
            y=e(st["y"]),
            phi=e(st["phi"]),
            r=e(st["r"]),
            t_go=e(st["t_go"]),
            head=e(st["phi"]) + d,
            turning=d.abs() > math.radians(g.reach_deg),
            margin=torch.full_like(x, float("inf")),
            close=torch.zeros_like(x),
            demand=torch.zeros_like(x),
        )
        const = dict(xf=e(st["xf"]), yf=e(st["yf"]), wx=e(st["wx"]), wy=e(st["wy"]))
        watch = nb is not None and nb["rel"].shape[-2] > 0 and g.avoid_m > 0
        intent = False
        if watch:
            ns, nconst, intent = self._neighbours(st, nb)
            s.update(ns)
            const.update(nconst)
            if g.sense:
                s["dmin_k"] = torch.full(x.shape + (ns["nx"].shape[-1],), float("inf"), dtype=x.dtype, device=x.device)
                s["sense"] = torch.zeros_like(s["dmin_k"])
            if g.avoid_fade_mps > 0:
                s["t_ahead"] = torch.zeros((), dtype=x.dtype, device=x.device)  # s, the predicted time of the step
        a0, s = self._predict(s, const, first, st["t_go"], watch, intent, x)
        close = s["close"]
        if watch and g.sense:
            close = sensed_depth(s["dmin_k"], s["sense"], const["ok"], nominal_plan, g.avoid_m, g.sense_penalty)
        miss = torch.sqrt((s["x"] - const["xf"]) ** 2 + (s["y"] - const["yf"]) ** 2)
        cost = (
            miss / 1000.0
            + g.w_boundary * (g.boundary_m - s["margin"]).clamp_min(0.0) / 1000.0
            + g.w_avoid * close
            + g.w_turn * d.abs()
            + g.w_curv * (s["demand"] - g.curv_soft).clamp_min(0.0)
        )
        best = torch.argmin(cost, -1, keepdim=True)
        pick = lambda t: torch.gather(t, -1, best).squeeze(-1)  # noqa: E731
        return pick(a0), pick(d), pick(cost), close, cost


def sensed_depth(dmin_k, sense, ok, nominal_plan: int, R: float, penalty: float) -> torch.Tensor:
    """Every plan's conflict depth [..., J] under the pass sense, from each neighbour's nearest predicted approach
    dmin_k and its sense [..., J, k] (m; the sign of r x dv) and whether its track is known, ok [..., k]. The pair
    keeps the sense in which its nominal paths pass (the sign is the same seen from either aircraft): a plan that
    passes the other way counts as a conflict `penalty` R nearer than its pass, so both aircraft widen the gap on
    the same side; free beyond 3 R."""
    nominal = sense[..., nominal_plan : nominal_plan + 1, :]
    rule = (dmin_k[..., nominal_plan : nominal_plan + 1, :] < 3 * R) & (nominal != 0)
    d_eff = torch.where(rule & (sense != nominal), dmin_k - penalty * R, dmin_k)
    d_eff = torch.where(ok.unsqueeze(-2), d_eff, torch.full_like(d_eff, float("inf"))).amin(-1)
    return ((R - d_eff) / R).clamp_min(0.0)


def neighbour_action(law: Law, s: dict, const: dict, reach: float) -> torch.Tensor:
    """The neighbours' action [..., k] flying the law to their own targets."""
    na, _, _ = law.command(
        s["nx"],
        s["ny"],
        s["n_psi"],
        s["n_r"],
        s["n_tgo"],
        const["nxf"],
        const["nyf"],
        const["wxk"],
        const["wyk"],
        s["n_psi"],
        const["no_turn"],
    )
    return na


def track_positions(st: dict, rel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame positions (m) [..., k] of the neighbour tracks at `rel` [..., k, 2] (m, in each aircraft's
    body frame)."""
    c0, s0 = torch.cos(st["phi"]).unsqueeze(-1), torch.sin(st["phi"]).unsqueeze(-1)
    return (
        st["x"].unsqueeze(-1) + c0 * rel[..., 0] - s0 * rel[..., 1],
        st["y"].unsqueeze(-1) + s0 * rel[..., 0] + c0 * rel[..., 1],
    )
