"""Random wind fields, one per cluster and episode, bounded by `wind.max` (m/s).

- none: no wind.
- constant: uniform speed in [0, max] and uniform direction, the same everywhere and always.
- gusty: a mean wind plus a sum of random travelling Fourier modes in space and time,
  w(p, t) = w_mean + sum_m A_m cos(k_m . p - omega_m t + psi_m), with the total speed clipped to max.

All parameters live in tensors of shape [B, ...], so a field is evaluated for every aircraft of
every cluster in one call and can be re-evaluated on a grid for plots.
"""

from __future__ import annotations

import math

import torch

from .config import WindConfig

# the gust field (wind.mode=gusty), the same in every recipe: its share of wind.max, its random Fourier modes, and
# the log-uniform ranges of their wavelengths (km) and periods (s), from the gusts of a front to those of a cell
GUST_FRACTION = 0.4  # the mean wind takes the rest
GUST_MODES = 6
GUST_WAVELENGTH_KM = (5.0, 50.0)
GUST_PERIOD_S = (20.0, 200.0)


class WindField:
    def __init__(self, cfg: WindConfig, batch: int, device, dtype=torch.float32):
        self.cfg = cfg
        self.batch = batch
        m = GUST_MODES
        z = lambda *s: torch.zeros(*s, device=device, dtype=dtype)  # noqa: E731
        # Storage is mode-first ([component, mode, cluster]) so that a field evaluation is a few
        # broadcast elementwise ops and a sum over the leading axis, which on CPU is far cheaper than
        # a batched matmul or a reduction over a short last axis. The attributes below are
        # batch-first views of it: writing through them (env.wind.amp[:, 0] = ...) writes the field.
        self.mean = z(batch, 2)  # m/s
        self._amp = z(2, m, batch)  # m/s, amplitude vector of each mode
        self._k = z(2, m, batch)  # rad/m, wave vector
        self._omega = z(m, batch)  # rad/s
        self._psi = z(m, batch)  # rad, phase

    amp = property(lambda self: self._amp.permute(2, 1, 0))  # [B, M, 2]

    k = property(lambda self: self._k.permute(2, 1, 0))  # [B, M, 2]
    omega = property(lambda self: self._omega.t())  # [B, M]
    psi = property(lambda self: self._psi.t())  # [B, M]

    @property
    def version(self) -> tuple:
        """Changes whenever the field is redrawn (its tensors' version counters): a key for caching the wind."""
        return (self.mean._version, self._amp._version, self._k._version, self._omega._version, self._psi._version)

    def params(self) -> dict:
        return {"mean": self.mean, "amp": self.amp, "k": self.k, "omega": self.omega, "psi": self.psi}

    def load(self, params: dict, mask: torch.Tensor | None = None) -> None:
        for name, value in params.items():
            dst = getattr(self, name)
            if mask is None:
                dst.copy_(value)
            else:
                dst[mask] = value[mask] if value.shape[0] == dst.shape[0] else value

    def draw(self, mask: torch.Tensor, gen: torch.Generator) -> dict:
        """New fields for the clusters in mask, drawn as `sample` draws them, as params(); the live field, and so
        the wind of an episode in progress, is left as it was."""
        current = {k: v.clone() for k, v in self.params().items()}
        self.sample(mask, gen)
        drawn = {k: v.clone() for k, v in self.params().items()}
        self.load(current)
        return drawn

    def sample(self, mask: torch.Tensor, gen: torch.Generator) -> None:
        """Draw new fields for the clusters where mask [B] is True."""
        cfg, b = self.cfg, int(mask.sum())
        if b == 0:
            return
        dev, dt = self.mean.device, self.mean.dtype
        rand = lambda *s: torch.rand(*s, generator=gen, device=dev, dtype=dt)  # noqa: E731
        if cfg.mode == "none" or cfg.max == 0:
            self.mean[mask] = 0.0
            self.amp[mask] = 0.0
            return
        gust = GUST_FRACTION if cfg.mode == "gusty" else 0.0
        speed = rand(b) * cfg.max * (1.0 - gust)
        ang = rand(b) * 2 * math.pi
        self.mean[mask] = torch.stack([speed * torch.cos(ang), speed * torch.sin(ang)], -1)
        m = GUST_MODES
        if gust == 0.0:
            self.amp[mask] = 0.0
            return
        # mode amplitudes: random directions, magnitudes summing to at most gust * max
        w = rand(b, m)
        mag = w / w.sum(-1, keepdim=True) * (gust * cfg.max) * rand(b, 1)
        a_ang = rand(b, m) * 2 * math.pi
        self.amp[mask] = torch.stack([mag * torch.cos(a_ang), mag * torch.sin(a_ang)], -1)
        lo, hi = (v * 1000.0 for v in GUST_WAVELENGTH_KM)
        lam = lo * (hi / lo) ** rand(b, m)  # m, log-uniform wavelength
        k_ang = rand(b, m) * 2 * math.pi
        kk = 2 * math.pi / lam
        self.k[mask] = torch.stack([kk * torch.cos(k_ang), kk * torch.sin(k_ang)], -1)
        plo, phi_ = GUST_PERIOD_S
        period = plo * (phi_ / plo) ** rand(b, m)
        self.omega[mask] = 2 * math.pi / period
        self.psi[mask] = rand(b, m) * 2 * math.pi

    def __call__(self, x: torch.Tensor, y: torch.Tensor, t) -> tuple[torch.Tensor, torch.Tensor]:
        """Wind (m/s) at positions x, y [B, ...] (m) and time t (s: a scalar, or one time per cluster)."""
        extra = x.dim() - 1
        view = (self.batch,) + (1,) * extra
        wx = self.mean[:, 0].view(view).expand_as(x)
        wy = self.mean[:, 1].view(view).expand_as(x)
        if self.cfg.mode != "gusty":
            return wx, wy
        # phase [M, B, P] = k_m . p + psi_m - omega_m t, by broadcasting over the mode axis
        shape = x.shape
        px, py = x.reshape(1, self.batch, -1), y.reshape(1, self.batch, -1)  # [1, B, P]
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device).reshape(1, -1)  # [1, 1] or [1, B]
        offset = (self._psi - self._omega * t).unsqueeze(-1)  # [M, B, 1]
        phase = self._k[0].unsqueeze(-1) * px + self._k[1].unsqueeze(-1) * py + offset  # (addcmul broadcasts slower)
        c = torch.cos(phase)
        wx = wx + (self._amp[0].unsqueeze(-1) * c).sum(0).reshape(shape)
        wy = wy + (self._amp[1].unsqueeze(-1) * c).sum(0).reshape(shape)
        scale = (self.cfg.max / torch.hypot(wx, wy).clamp_min(1e-9)).clamp(max=1.0)  # |w| <= wind.max
        return wx * scale, wy * scale
