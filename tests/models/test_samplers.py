"""core.models.samplers against reference implementations written here, on Gaussian data whose exact
noise prediction (and probability-flow ODE solution) is known in closed form.

For x0 ~ N(mu, s^2) and x_n = sqrt(a) x0 + sqrt(1 - a) eps (a = alpha_bar_n), the optimal noise
prediction is E[eps | x_n] = sqrt(1 - a) (x_n - sqrt(a) mu) / (a s^2 + 1 - a), and the ODE keeps
z = (x_n - sqrt(a) mu) / sqrt(a s^2 + 1 - a) constant, so a deterministic sampler started at x_N
must end at E[x0 | x_0-step] = mu + sqrt(a_0) s^2 z / sqrt(a_0 s^2 + 1 - a_0).
"""
import math

import pytest
import torch

from core.errors import GestureError
from core.models.samplers import NoiseSchedule, make_scheduler

MU, S = 0.7, 0.5
SCHEDULE = NoiseSchedule(500, 1e-4, 0.05)
A = [float(a) for a in SCHEDULE.alpha_bars]
BETA = [float(b) for b in SCHEDULE.betas]


def analytic_eps(x, index):
    a = A[index]
    return math.sqrt(1 - a) * (x - math.sqrt(a) * MU) / (a * S * S + 1 - a)


def run(scheduler, x, noises=None):
    """Drive a scheduler with the analytic denoiser; noises: one tensor per noise draw."""
    draws = iter(noises or [])
    for i, index in enumerate(scheduler.timesteps):
        x = scheduler.step(analytic_eps(x, index), i, x, lambda: next(draws))
    return x


# ---- reference implementations (other algebra than core.models.samplers: posterior-mean DDPM,
# ---- DDIM's x_t-coefficient form, DPM-Solver++(2M) as diffusers writes it)

def reference_ddpm(x, noises):
    draws = iter(noises)
    for n in range(499, -1, -1):
        a, a_prev = A[n], (A[n - 1] if n > 0 else 1.0)
        x0 = (x - math.sqrt(1 - a) * analytic_eps(x, n)) / math.sqrt(a)
        mean = (math.sqrt(a_prev) * BETA[n] / (1 - a)) * x0 + (math.sqrt(1 - BETA[n]) * (1 - a_prev) / (1 - a)) * x
        x = mean + (math.sqrt((1 - a_prev) / (1 - a) * BETA[n]) * next(draws) if n > 0 else 0)
    return x


def reference_ddim(x, timesteps):
    for t, t_next in zip(timesteps, timesteps[1:]):
        a, b = A[t], A[t_next]
        x = math.sqrt(b / a) * x + (math.sqrt(1 - b) - math.sqrt(b * (1 - a) / a)) * analytic_eps(x, t)
    a = A[timesteps[-1]]
    return (x - math.sqrt(1 - a) * analytic_eps(x, timesteps[-1])) / math.sqrt(a)


def reference_dpmpp_2m(x, timesteps):
    def lam(t):
        return math.log(math.sqrt(A[t])) - math.log(math.sqrt(1 - A[t]))

    previous = None
    for k, t in enumerate(timesteps):
        m0 = (x - math.sqrt(1 - A[t]) * analytic_eps(x, t)) / math.sqrt(A[t])
        if k + 1 == len(timesteps):
            return m0
        t_next = timesteps[k + 1]
        alpha_next, sigma_next, sigma_now = math.sqrt(A[t_next]), math.sqrt(1 - A[t_next]), math.sqrt(1 - A[t])
        h = lam(t_next) - lam(t)
        if previous is None:       # first order (DPM-Solver++ 1 = DDIM in data prediction)
            x = (sigma_next / sigma_now) * x - alpha_next * (math.exp(-h) - 1.0) * m0
        else:
            m1, h_0 = previous
            r0 = h_0 / h
            d0, d1 = m0, (1.0 / r0) * (m0 - m1)
            x = (sigma_next / sigma_now) * x - alpha_next * (math.exp(-h) - 1.0) * d0 \
                - 0.5 * alpha_next * (math.exp(-h) - 1.0) * d1
        previous = (m0, h)
    return x


def start(n=64, seed=0):
    return torch.randn(n, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))


def exact_ode_end(x_start):
    a_n, a_0 = A[499], A[0]
    z = (x_start - math.sqrt(a_n) * MU) / math.sqrt(a_n * S * S + 1 - a_n)
    return MU + math.sqrt(a_0) * S * S * z / math.sqrt(a_0 * S * S + 1 - a_0)


def test_ddpm_matches_the_posterior_mean_reference():
    x = start()
    noises = [start(seed=1 + k) for k in range(499)]
    scheduler = make_scheduler("ddpm", SCHEDULE, None)
    assert scheduler.timesteps == list(range(499, -1, -1))
    assert torch.allclose(run(scheduler, x, noises), reference_ddpm(x, noises), rtol=0, atol=1e-9)


@pytest.mark.parametrize("steps", [1, 2, 7, 20, 50])
def test_ddim_matches_the_reference(steps):
    scheduler = make_scheduler("ddim", SCHEDULE, steps)
    x = start()
    assert torch.allclose(run(scheduler, x), reference_ddim(x, scheduler.timesteps), rtol=0, atol=1e-9)


@pytest.mark.parametrize("steps", [1, 2, 7, 20, 50])
def test_dpmpp_2m_matches_the_diffusers_form(steps):
    scheduler = make_scheduler("dpmpp", SCHEDULE, steps)
    x = start()
    assert torch.allclose(run(scheduler, x), reference_dpmpp_2m(x, scheduler.timesteps), rtol=0, atol=1e-9)


def test_dpmpp_state_is_reset_by_set_timesteps():
    scheduler = make_scheduler("dpmpp", SCHEDULE, 10)
    x = start()
    first = run(scheduler, x)
    scheduler.set_timesteps(10)
    assert torch.equal(run(scheduler, x), first)


def test_deterministic_samplers_converge_to_the_ode_solution_at_their_order():
    """Mean error against the exact ODE end point at 100 and 250 steps: DDIM is first order (error
    falls ~2.5x for 2.5x the steps), DPM-Solver++(2M) second order (~2.5^2 = 6x)."""
    x = start(4096)
    exact = exact_ode_end(x)

    def error(name, steps):
        return float((run(make_scheduler(name, SCHEDULE, steps), x) - exact).abs().mean())

    ddim, dpmpp = (error("ddim", 100), error("ddim", 250)), (error("dpmpp", 100), error("dpmpp", 250))
    assert ddim[1] < 0.02 * S and dpmpp[1] < 0.005 * S
    assert 2.0 < ddim[0] / ddim[1] < 3.5
    assert dpmpp[0] / dpmpp[1] > 5.0


def test_ddpm_samples_the_data_distribution():
    x = start(20000)
    noises = [start(20000, seed=1 + k) for k in range(499)]
    out = run(make_scheduler("ddpm", SCHEDULE, None), x, noises)
    assert abs(float(out.mean()) - MU) < 0.02 and abs(float(out.std()) - S) < 0.02


def test_unknown_sampler_and_zero_steps_are_clear_errors():
    with pytest.raises(GestureError, match="unknown sampler"):
        make_scheduler("euler", SCHEDULE, 10)
    with pytest.raises(GestureError, match="at least 1"):
        make_scheduler("ddim", SCHEDULE, -1)
