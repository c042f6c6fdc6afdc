"""The DDPM noise schedule and the three samplers of the diffusion generator, split as in
diffusers' schedulers: `set_timesteps(steps)` picks the step indices to visit (descending) and
`step(eps, i, x, noise)` moves the sample x from timesteps[i] to the next one, given the model's
noise prediction eps there.

    DDPMScheduler                 Algorithm 2 of DDPM (ancestral, sigma^2 = beta-tilde), every one
                                  of the N steps; draws fresh noise on every step but the last.
    DDIMScheduler                 DDIM with eta = 0 (deterministic), any number of steps.
    DPMSolverMultistepScheduler   DPM-Solver++(2M) (Lu et al. 2022): data prediction, second order
                                  multistep in lambda = log(alpha / sigma); first order on step 1.

Index i = n - 1 everywhere: i = 0 is the least noisy step n = 1. The samplers work in float64
(the caller passes x and eps as float64).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..errors import GestureError

SAMPLERS = ("ddpm", "ddim", "dpmpp")


class NoiseSchedule:
    """DDPM linear-beta schedule and its closed forms (float64 to keep alpha_bar accurate)."""

    def __init__(self, steps: int = 500, beta_start: float = 1e-4, beta_end: float = 0.05):
        self.steps = steps
        self.betas = torch.linspace(beta_start, beta_end, steps, dtype=torch.float64)
        self.alphas = 1.0 - self.betas
        self.alpha_bars = torch.cumprod(self.alphas, dim=0)
        previous = torch.cat([torch.ones(1, dtype=torch.float64), self.alpha_bars[:-1]])
        # beta-tilde: variance of the posterior q(x^{n-1} | x^n, x^0); the paper's sigma_theta
        self.posterior_variances = (1.0 - previous) / (1.0 - self.alpha_bars) * self.betas

    def q_sample(self, x0, index, noise):
        a = self.alpha_bars.to(x0.device)[index].to(x0.dtype).view(-1, *([1] * (x0.dim() - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise


def sampler_timesteps(n_steps: int, steps: int) -> list[int]:
    """Descending step indices from N-1 to 0, evenly spaced."""
    if steps < 1:
        raise GestureError(f"steps must be at least 1, got {steps}")
    steps = min(steps, n_steps)
    return [int(round(v)) for v in np.linspace(n_steps - 1, 0, steps)]


class DDPMScheduler:
    def __init__(self, schedule: NoiseSchedule):
        self.schedule = schedule
        self.timesteps: list[int] = []

    def set_timesteps(self, steps: int | None = None) -> None:
        """Ancestral sampling visits all N steps; `steps` is ignored."""
        self.timesteps = list(range(self.schedule.steps - 1, -1, -1))

    def step(self, eps, i: int, x, noise: Callable[[], torch.Tensor]):
        # x^{n-1} = (x^n - beta / sqrt(1 - alpha_bar) eps) / sqrt(alpha) + sqrt(beta-tilde) z
        s, index = self.schedule, self.timesteps[i]
        x = (x - s.betas[index] / (1 - s.alpha_bars[index]).sqrt() * eps) / s.alphas[index].sqrt()
        if index > 0:
            x = x + s.posterior_variances[index].sqrt() * noise().double()
        return x


class DDIMScheduler:
    def __init__(self, schedule: NoiseSchedule):
        self.schedule = schedule
        self.timesteps: list[int] = []

    def set_timesteps(self, steps: int) -> None:
        self.timesteps = sampler_timesteps(self.schedule.steps, steps)

    def data_prediction(self, eps, i: int, x):
        a_bar = self.schedule.alpha_bars[self.timesteps[i]]
        return (x - (1 - a_bar).sqrt() * eps) / a_bar.sqrt()

    def step(self, eps, i: int, x, noise=None):
        x0 = self.data_prediction(eps, i, x)
        if i + 1 == len(self.timesteps):     # the last step goes to sigma = 0: the data prediction
            return x0
        a_next = self.schedule.alpha_bars[self.timesteps[i + 1]]
        return a_next.sqrt() * x0 + (1 - a_next).sqrt() * eps


class DPMSolverMultistepScheduler(DDIMScheduler):
    """Keeps the previous step's data prediction and lambda step between calls."""

    def set_timesteps(self, steps: int) -> None:
        super().set_timesteps(steps)
        self.previous_x0 = self.previous_h = None

    def step(self, eps, i: int, x, noise=None):
        x0 = self.data_prediction(eps, i, x)
        if i + 1 == len(self.timesteps):
            return x0
        a_bar = self.schedule.alpha_bars[self.timesteps[i]]
        a_next = self.schedule.alpha_bars[self.timesteps[i + 1]]
        alpha_t, sigma_t = a_bar.sqrt(), (1 - a_bar).sqrt()
        alpha_s, sigma_s = a_next.sqrt(), (1 - a_next).sqrt()
        h = torch.log(alpha_s / sigma_s) - torch.log(alpha_t / sigma_t)
        if self.previous_x0 is None:
            d = x0
        else:
            r = self.previous_h / h
            d = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * self.previous_x0
        self.previous_x0, self.previous_h = x0, h
        return (sigma_s / sigma_t) * x - alpha_s * torch.expm1(-h) * d


SCHEDULERS = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler, "dpmpp": DPMSolverMultistepScheduler}


def make_scheduler(sampler: str, schedule: NoiseSchedule, steps: int | None):
    """The scheduler of `sampler` with its timesteps set (`steps` defaults to 20 for the fast ones)."""
    if sampler not in SCHEDULERS:
        raise GestureError(f"unknown sampler {sampler!r}: choose one of {', '.join(SAMPLERS)}")
    scheduler = SCHEDULERS[sampler](schedule)
    scheduler.set_timesteps(steps or 20)
    return scheduler
