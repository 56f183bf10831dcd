"""The classical planner as teacher: DAgger (Ross et al. 2011) before the MADDPG stage (`teacher=dagger`).

Round 0 flies the teacher itself; every later round flies the current actors (deterministic, through the training
stack) and the teacher labels each state they visited. With `teacher.noise` every round's pilot flies its action
plus white noise (DART, Laskey et al. 2017), and the label stays the teacher's noise-free action. The actors are
fitted by mean-squared error to the teacher's actions on every labelled state so far (the aggregate).

The teacher reads what the aircraft read (its observation and the datalink); the wind is never read. Its
planner runs batched over every cluster of a round, one decision slice at a time.
"""

from __future__ import annotations

import time
from dataclasses import replace

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..env.cluster import GliderClusterEnv
from ..guidance.policy import baseline_policy
from ..keys import ACTION, AGENTS, DATALINK, LINK, MAP, NEIGHBOR_INDEX, OBS, OWN, SEEN, TEACHER
from ..onboard.stack import training_stack
from .config import TeacherConfig
from .models import AnySize

LR_DECAY = 0.6  # the cloning rate's factor per round: the aggregate grows, the fit settles
# the DAgger rounds' seeds start here past the run's seed (a prime): their scenarios, flight noise and size order
# stay apart from the training's (seed) and the evaluation's (eval.seed)
TEACHER_SEED_OFFSET = 7919


class Perturbed(torch.nn.Module):
    """A pilot whose action [.., N, 1] is perturbed (DART): plus white noise of std `noise` at each decision, from
    its own seeded generator; the pilot's own action is kept under TEACHER (the label of a round the teacher
    flies). The env clamps what is flown."""

    def __init__(self, pilot, noise: float, seed: int):
        super().__init__()
        self.pilot, self.noise = pilot, noise
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td: TensorDict) -> TensorDict:
        td = self.pilot(td)
        a = td.get(ACTION)
        td.set(TEACHER, a)
        return td.set(ACTION, a + self.noise * torch.randn(a.shape, generator=self.gen).to(a))


class Teacher:
    def __init__(self, cfg: TeacherConfig, train_cfg, device, batch_size: int):
        """train_cfg: the run's TrainConfig (its scenario, wind, reward and onboard layers)."""
        self.cfg, self.train_cfg, self.device = cfg, train_cfg, device
        self.n_train = int(train_cfg.env.agents)
        self.sizes = [int(n) for n in cfg.agents] or [self.n_train]
        self.mixed = bool(cfg.agents)  # per-aircraft demonstrations, from clusters of several sizes
        self.envs, self.policies = {}, {}
        self.env = self._env(self.n_train)
        self.policy = self.policies[self.n_train]
        self.inputs = [OBS, NEIGHBOR_INDEX] + ([MAP] if MAP in self.env.observation_spec.keys(True) else [])
        self.keys = self.inputs + [TEACHER]  # what a demonstration holds: the actors' (and critic's) inputs, the label
        rows = (cfg.rounds + 1) * cfg.clusters * self.env.base_env.max_steps
        if self.mixed:  # one row per aircraft decision; the critic's neighbour indices mean nothing across sizes
            self.keys = [k for k in self.keys if k != NEIGHBOR_INDEX]
            rows = self.env.base_env.max_steps * sum(
                self._clusters(n) * n for n in map(self.size, range(cfg.rounds + 1))
            )
        self.demos = TensorDictReplayBuffer(
            storage=LazyTensorStorage(rows, device=device), sampler=RandomSampler(), batch_size=batch_size
        )
        self.tick = lambda n=1: None  # progress: called per decision step flown or labelled and per fitting pass

    def _env(self, n: int):
        """The teacher's env at cluster size n (built once), with its own planner; clusters scaled by n_train / n."""
        if n not in self.envs:
            c, tc = self.cfg, self.train_cfg
            scn = replace(tc.env.scenario(), clusters=self._clusters(n), agents=n)  # the k neighbours trained with
            # its own scenarios: a seed apart from the MADDPG episodes' and the evaluations'
            env = training_stack(
                GliderClusterEnv(
                    scn,
                    tc.wind,
                    tc.reward,
                    device=self.device,
                    seed=tc.seed + TEACHER_SEED_OFFSET + n - self.n_train,
                    datalink=True,
                ),
                tc.onboard,
            )
            self.envs[n], self.policies[n] = env, baseline_policy(env, c.baseline)
            if tc.onboard.compile:
                self.policies[n].planner.compile()
        return self.envs[n]

    def _clusters(self, n: int) -> int:
        """Clusters per round at size n: as many aircraft decisions as `clusters` clusters of the run's size."""
        return max(1, round(self.cfg.clusters * self.n_train / n))

    def size(self, k: int) -> int:
        """The cluster size of round k: the sizes in a seeded random order, every size once per len(sizes) rounds."""
        m = len(self.sizes)
        order = torch.randperm(
            m, generator=torch.Generator().manual_seed(self.train_cfg.seed + TEACHER_SEED_OFFSET + k // m)
        )
        return self.sizes[int(order[k % m])]

    @torch.no_grad()
    def label(self, td: TensorDict, policy=None) -> torch.Tensor:
        """The teacher's action [B, T, N, 1] at each visited state, one decision slice at a time."""
        policy = policy or self.policy
        out = torch.empty_like(td.get(ACTION))
        for t in range(td.shape[1]):
            out[:, t] = policy(td[:, t].select(OBS, DATALINK, OWN, LINK, SEEN, strict=False).clone()).get(ACTION)
            self.tick(1)
        return out

    @torch.no_grad()
    def fly(self, k: int, actor) -> TensorDict:
        """Round k: the teacher (k = 0) or the actors fly one episode per cluster; their states, labelled, join
        the aggregate. Returns the rollout [B, T]."""
        n = self.size(k)
        env, teacher = self._env(n), self.policies[n]
        pilot = (
            teacher
            if k == 0
            else actor
            if n == self.n_train
            else TensorDictModule(AnySize(actor.module, self.n_train), in_keys=actor.in_keys, out_keys=actor.out_keys)
        )
        noisy = self.cfg.noise > 0
        if noisy:
            pilot = Perturbed(pilot, self.cfg.noise, seed=self.train_cfg.seed + TEACHER_SEED_OFFSET + k)
        t0 = time.perf_counter()
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(env.base_env.max_steps, pilot, callback=lambda *_: self.tick(1), break_when_any_done=False)
        t1 = time.perf_counter()
        if k == 0 and not noisy:
            td.set(TEACHER, td.get(ACTION))
        elif k > 0:  # the teacher's action on the states the actors reached (with a noisy k = 0: Perturbed's)
            td.set(TEACHER, self.label(td, teacher))
        # s: the round's flight (with the conflict map and the geofence) and the teacher's labels, all clusters
        self.timing = {
            "perf/round_flight_s": t1 - t0,
            "perf/teacher_label_s": time.perf_counter() - t1,
            "train/teacher_agents": float(n),
        }
        demos = td.select(*self.keys).reshape(-1)
        if self.mixed:
            rows = demos.get(AGENTS).reshape(-1)
            demos = TensorDict({AGENTS: rows}, batch_size=rows.batch_size)
        self.demos.extend(demos)
        if k == 0 and getattr(actor.module, "norm", False):  # the actors' inputs standardised on the teacher's states
            actor.module.set_norm(actor.module.features(td.get(OBS), td.get(MAP, None)))
        return td

    def round(self, k: int, actor, params) -> tuple[TensorDict, float, float]:
        """DAgger round k: fly and label, then fit; the rollout, the fit's last-pass loss and the flight's time
        (s, flight and labels)."""
        data = self.fly(k, actor)
        return (
            data,
            self.fit(k, actor, params),
            self.timing["perf/round_flight_s"] + self.timing["perf/teacher_label_s"],
        )

    def rng_states(self) -> dict:
        return {str(n): env.base_env.rng.get_state() for n, env in self.envs.items()}

    def set_rng_states(self, states: dict) -> None:
        for n, state in states.items():
            self._env(int(n)).base_env.rng.set_state(state.cpu())

    def fit(self, k: int, actor, params) -> float:
        """Mean-squared error of the actors to the teacher over the aggregate, `epochs` passes; the last pass's
        mean loss."""
        c = self.cfg
        opt = torch.optim.Adam(params, lr=c.lr * LR_DECAY**k)
        data = self.demos[:]
        n = len(data)
        batch = c.batch * self.n_train if self.mixed else c.batch  # rows: aircraft decisions, else cluster decisions
        rows = AnySize(actor.module, self.n_train)
        for _ in range(c.epochs):
            perm = torch.randperm(n, device=data.device)
            total = 0.0
            for i in range(0, n, batch):
                b = data[perm[i : i + batch]]
                pred = rows(b.get(OBS), b.get(MAP, None)) if self.mixed else actor(b.select(*self.inputs)).get(ACTION)
                loss = (pred - b.get(TEACHER)).pow(2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(b)
            self.tick(1)
        return total / n
