"""DiffMotion-v2 (Zhang et al.): speech-conditioned DDPM with an adaLN causal transformer.

The whole model is in this file, one small class per term of the paper:

    ConditionEncoder   speech features -> per-frame condition C_{1:T}: a global StyleToken (Conv1D
                       over the whole sequence, mean-pooled) broadcast-added to the speech
                       embedding, Conv1D Downsampling from audio sub-frames to motion frames, plus
                       the diffusion StepEmbedding (the features optionally low-passed first:
                       cfg.speech_blur).
    GestureEncoder     Conv1D, kernel 3, pose channels -> hidden.
    AdaLNCausalBlock   multi-head causal self-attention (cfg.attention "full": over the whole
                       window) + MLP, each with adaptive layer norm
                       (shift/scale/gate regressed from C_t, gates zero-initialised as in DiT's
                       adaLN-Zero, so a fresh block is the identity).
    FinalLayer         adaLN + the gesture decoder (1x1 Conv1D) predicting the noise.
    DiffMotionV2       eps_theta(x^n, speech, n) and training_loss() = Algorithm 1, on the DDPM
                       NoiseSchedule of core.models.samplers: N = 500, linear beta from 1e-4 to 0.05 (the
                       paper's "1e-4 ... 5e-5, linear" is garbled; 0.05 is DiffWave's linear end
                       value and leaves alpha_bar_N ~ 4e-6, i.e. pure noise).

Samplers (core.models.samplers, one scheduler each): `ddpm` (Algorithm 2, ancestral, sigma^2 =
beta-tilde), `ddim` (eta = 0) and `dpmpp` (DPM-Solver++(2M), Lu et al. 2022, data-prediction
multistep) with any number of steps; `sample()` runs one of them over the windowed denoiser.
Any audio length is sampled as overlapping windows of the training length in one batch; at
every denoising step the windows' noise predictions are blended into one sequence with smooth
weights (MultiDiffusion-style), so neighbouring windows agree and there is no seam.

`DiffusionGenerator` implements core.models.generator's protocol on top of a checkpoint.
"""
from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import Cancelled, GestureError
from ..speech.audio import n_frames
from .base import CheckpointGenerator
from .samplers import NoiseSchedule, make_scheduler


PREDICTIONS = ("noise", "sample")
ATTENTIONS = ("causal", "full")   # a frame attends to the frames before it (the paper) or to all
PRECISIONS = ("auto", "float32", "bfloat16")   # of the network's products while sampling


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AVX-512 BF16 or AMX): there the network runs
    about 1.7 times as fast in bfloat16; elsewhere torch emulates it, slower than float32."""
    return any(getattr(torch.cpu, name, lambda: False)() for name in ("_is_avx512_bf16_supported",
                                                                      "_is_amx_tile_supported"))


@dataclass
class DiffusionConfig:
    pose_dim: int                 # C: channels of the pose vector (PoseEncoding)
    speech_dim: int               # D: speech feature channels
    subframes: int = 1            # k: speech feature rows per motion frame
    hidden: int = 256
    blocks: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    context_frames: int = 5       # downsampling kernel, in motion frames (centred)
    window: int = 120             # training / sampling window, motion frames
    diffusion_steps: int = 500    # N
    beta_start: float = 1e-4
    beta_end: float = 0.05
    dropout: float = 0.0
    speech_dropout: float = 0.0   # training windows whose speech is replaced by a learned null
                                  # condition: enables classifier-free guidance ("speech adherence")
    velocity_weight: float = 0.0  # training only: weight of the velocity loss on the predicted clean poses
    acceleration_weight: float = 0.0   # training only, "sample" prediction: the same on their acceleration
    spectrum_weight: float = 0.0  # training only, "sample" prediction: L1 between the magnitude spectra of
                                  # the predicted and the real velocity over the window (phase left free)
    prediction: str = "noise"     # what the network predicts: "noise" (eps, DDPM) or "sample" (x0, as MDM)
    attention: str = "causal"
    speech_blur: float = 0.0      # sigma (motion frames) of a fixed Gaussian low-pass over the speech
                                  # features: the network cannot follow the syllable rate (0 = off)

    def __post_init__(self):
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"unknown prediction {self.prediction!r}: use one of {', '.join(PREDICTIONS)}")
        if self.attention not in ATTENTIONS:
            raise ValueError(f"unknown attention {self.attention!r}: use one of {', '.join(ATTENTIONS)}")

    @classmethod
    def from_dict(cls, values: dict) -> "DiffusionConfig":
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in values.items() if k in known})


# ----------------------------------------------------------------------------- model blocks

def modulate(x, shift, scale):
    return torch.addcmul(shift, x, 1 + scale)


class StepEmbedding(nn.Module):
    """Sinusoidal embedding of the diffusion step n followed by an MLP (as in DiT)."""

    def __init__(self, hidden: int, frequencies: int = 256):
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(nn.Linear(frequencies, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, n):
        half = self.frequencies // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=n.device) / half)
        angles = n.float()[:, None] * freqs[None]
        return self.mlp(torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1))


class StyleToken(nn.Module):
    """Z_s: a Conv1D over the whole speech sequence, mean-pooled to one token per sequence."""

    def __init__(self, hidden: int):
        super().__init__()
        self.conv = nn.Conv1d(hidden, hidden, kernel_size=9, stride=4, padding=4)

    def forward(self, speech_embedding):            # (B, D, S) -> (B, D, 1)
        return F.silu(self.conv(speech_embedding)).mean(dim=-1, keepdim=True)


class Downsampling(nn.Module):
    """Conv1D from audio sub-frames to motion frames: stride k, a centred kernel of several frames."""

    def __init__(self, hidden: int, subframes: int, context_frames: int):
        super().__init__()
        if context_frames % 2 != 1:
            raise ValueError("context_frames must be odd so the kernel is centred on its frame")
        self.conv = nn.Conv1d(hidden, hidden, kernel_size=context_frames * subframes, stride=subframes,
                              padding=(context_frames // 2) * subframes)

    def forward(self, x):                            # (B, D, T*k) -> (B, D, T)
        return self.conv(x)


class ConditionEncoder(nn.Module):
    """Speech features (+ step n) -> C_{1:T}, one condition vector per motion frame."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.subframes = cfg.subframes
        self.speech_embedding = nn.Conv1d(cfg.speech_dim, cfg.hidden, kernel_size=1)
        self.style_token = StyleToken(cfg.hidden)
        self.downsampling = Downsampling(cfg.hidden, cfg.subframes, cfg.context_frames)
        self.step_embedding = StepEmbedding(cfg.hidden)
        # speech feature statistics of the training data (saved with the weights)
        self.register_buffer("speech_mean", torch.zeros(cfg.speech_dim))
        self.register_buffer("speech_std", torch.ones(cfg.speech_dim))
        kernel = None
        if cfg.speech_blur > 0:   # fixed, not learned: rebuilt from the config, not saved
            sigma = cfg.speech_blur * cfg.subframes
            t = torch.arange(-math.ceil(3 * sigma), math.ceil(3 * sigma) + 1, dtype=torch.float32)
            kernel = torch.exp(-0.5 * (t / sigma) ** 2)
            kernel = (kernel / kernel.sum()).view(1, 1, -1)
        self.register_buffer("blur", kernel, persistent=False)

    def speech(self, speech):
        """The step-independent part, computed once per sampling run: (B, T*k, D) -> (B, T, H)."""
        speech = (speech - self.speech_mean) / self.speech_std
        if self.blur is not None:   # each channel low-passed over time, the window's edges held
            b, rows, channels = speech.shape
            x = speech.transpose(1, 2).reshape(b * channels, 1, rows)
            x = F.conv1d(F.pad(x, (self.blur.shape[-1] // 2,) * 2, mode="replicate"), self.blur)
            speech = x.view(b, channels, rows).transpose(1, 2)
        z_a = self.speech_embedding(speech.transpose(1, 2))
        z_a = z_a + self.style_token(z_a)
        return self.downsampling(F.silu(z_a)).transpose(1, 2)

    def forward(self, speech_condition, n):          # (B, T, H), (B,) -> (B, T, H)
        return speech_condition + self.step_embedding(n)[:, None, :]


class GestureEncoder(nn.Module):
    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.conv = nn.Conv1d(cfg.pose_dim, cfg.hidden, kernel_size=3, padding=1)

    def forward(self, x):                            # (B, T, C) -> (B, T, H)
        return self.conv(x.transpose(1, 2)).transpose(1, 2)


class CausalSelfAttention(nn.Module):
    """causal False: every frame attends to the whole window (a denoiser that sees both
    neighbours of a frame can keep them consistent)."""

    def __init__(self, hidden: int, heads: int, causal: bool = True):
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden {hidden} is not divisible by heads {heads}")
        self.heads, self.causal = heads, causal
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.proj = nn.Linear(hidden, hidden)

    def forward(self, x):
        b, t, h = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.heads, h // self.heads).permute(2, 0, 3, 1, 4)
        with torch.autocast(x.device.type, enabled=False):
            if q.dtype == torch.bfloat16:
                # the two products in bfloat16 like the linear layers, the softmax in float32:
                # faster on CPU than scaled_dot_product_attention in either precision
                scores = torch.matmul(q * (h // self.heads) ** -0.5, k.transpose(-1, -2)).float()
                if self.causal:
                    scores += _causal_mask(t)
                y = torch.matmul(torch.softmax(scores, -1).to(v.dtype), v)
            else:
                y = F.scaled_dot_product_attention(q, k, v, is_causal=self.causal)
        return self.proj(y.transpose(1, 2).reshape(b, t, h))


@functools.lru_cache(maxsize=8)
def _causal_mask(frames: int) -> torch.Tensor:
    """(frames, frames): 0 where a frame may attend, -inf after it."""
    return torch.full((frames, frames), float("-inf")).triu(1)


class AdaLNCausalBlock(nn.Module):
    """DiT block with per-frame conditioning: adaLN-Zero around causal attention and the MLP."""

    def __init__(self, hidden: int, heads: int, mlp_ratio: float, dropout: float = 0.0, causal: bool = True):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.attention = CausalSelfAttention(hidden, heads, causal)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        inner = int(hidden * mlp_ratio)
        # the exact GELU, not DiT's tanh form: 5x faster in bfloat16 on CPU; on a checkpoint trained
        # with the tanh form it moves a take by 0.06 % of the poses' spread (rms, float32)
        self.mlp = nn.Sequential(nn.Linear(hidden, inner), nn.GELU(),
                                 nn.Dropout(dropout), nn.Linear(inner, hidden))
        self.adaln = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 6 * hidden))
        nn.init.zeros_(self.adaln[-1].weight)
        nn.init.zeros_(self.adaln[-1].bias)

    def forward(self, x, c):
        shift1, scale1, gate1, shift2, scale2, gate2 = self.adaln(c).chunk(6, dim=-1)
        x = x + gate1 * self.attention(modulate(self.norm1(x), shift1, scale1))
        return x + gate2 * self.mlp(modulate(self.norm2(x), shift2, scale2))


class FinalLayer(nn.Module):
    """adaLN, then the gesture decoder: a 1x1 Conv1D to the pose channels (zero-initialised)."""

    def __init__(self, hidden: int, pose_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.adaln = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 2 * hidden))
        self.decoder = nn.Conv1d(hidden, pose_dim, kernel_size=1)
        for layer in (self.adaln[-1], self.decoder):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x, c):
        shift, scale = self.adaln(c).chunk(2, dim=-1)
        x = modulate(self.norm(x), shift, scale)
        # the 1x1 convolution as the product it is: the same numbers, a third of the time on CPU
        return F.linear(x, self.decoder.weight[:, :, 0], self.decoder.bias)


class DiffMotionV2(nn.Module):
    """eps_theta(x^n_{1:T}, a_{1:T}, n), or x0_theta where cfg.prediction is "sample"."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.cfg = cfg
        self.schedule = NoiseSchedule(cfg.diffusion_steps, cfg.beta_start, cfg.beta_end)
        self.condition_encoder = ConditionEncoder(cfg)
        self.gesture_encoder = GestureEncoder(cfg)
        self.blocks = nn.ModuleList(AdaLNCausalBlock(cfg.hidden, cfg.heads, cfg.mlp_ratio, cfg.dropout,
                                                     causal=cfg.attention == "causal")
                                    for _ in range(cfg.blocks))
        self.final_layer = FinalLayer(cfg.hidden, cfg.pose_dim)
        if cfg.speech_dropout > 0:  # only then: checkpoints trained without it keep their weights
            self.null_condition = nn.Parameter(torch.zeros(cfg.hidden))

    @property
    def guidable(self) -> bool:
        return hasattr(self, "null_condition")

    def forward(self, x, speech, n, speech_condition=None):
        """x: (B, T, C) noisy poses, speech: (B, T*k, D), n: (B,) step index 0..N-1."""
        if speech_condition is None:
            speech_condition = self.condition_encoder.speech(speech)
        c = self.condition_encoder(speech_condition, n)
        h = self.gesture_encoder(x)
        for block in self.blocks:
            h = block(h, c)
        return self.final_layer(h, c)

    def noise_prediction(self, x, n, speech_condition):
        """eps at step n whatever the network predicts (the samplers work on eps)."""
        out = self(x, None, n, speech_condition=speech_condition)
        if self.cfg.prediction == "noise":
            return out
        a_bar = self.schedule.alpha_bars.to(x.device)[n].to(x.dtype).view(-1, 1, 1)
        return (x - a_bar.sqrt() * out) / (1 - a_bar).sqrt()

    def training_loss(self, batch):
        """Algorithm 1: n ~ U{1..N}, eps ~ N(0, I), MSE between eps and eps_theta."""
        x0, speech = batch["pose"], batch["speech"]
        n = torch.randint(0, self.cfg.diffusion_steps, (x0.shape[0],), device=x0.device)
        noise = torch.randn_like(x0)
        condition = self.condition_encoder.speech(speech)
        if self.guidable and self.training:
            dropped = torch.rand(x0.shape[0], 1, 1, device=x0.device) < self.cfg.speech_dropout
            condition = torch.where(dropped, self.null_condition.expand_as(condition), condition)
        predicted = self(self.schedule.q_sample(x0, n, noise), None, n, speech_condition=condition)
        if self.cfg.prediction == "sample":
            # MDM's losses: the clean poses and their frame-to-frame change, every step alike; the
            # change of that change weighs frame-to-frame jitter most
            mse = F.mse_loss(predicted, x0)
            loss, parts = mse, {"mse": mse.detach()}
            for order, weight in ((1, self.cfg.velocity_weight), (2, self.cfg.acceleration_weight)):
                if weight:
                    term = F.mse_loss(torch.diff(predicted, n=order, dim=1), torch.diff(x0, n=order, dim=1))
                    loss = loss + weight * term
                    parts["velocity" if order == 1 else "acceleration"] = term.detach()
            if self.cfg.spectrum_weight:
                # how much motion there is at each rate, not when: an uncertain stroke costs the MSE
                # wherever it is put, its spectrum only where the rate is wrong
                term = F.l1_loss(_speed_spectrum(predicted), _speed_spectrum(x0))
                loss = loss + self.cfg.spectrum_weight * term
                parts["spectrum"] = term.detach()
            return loss, parts
        mse = F.mse_loss(predicted, noise)
        if not self.cfg.velocity_weight:
            return mse, {"mse": mse.detach()}
        # the velocity loss of motion diffusion models on the clean poses implied by the prediction:
        # x0_hat - x0 = -sqrt((1 - a_bar) / a_bar) (eps_hat - eps), weighted by a_bar so that it stays
        # bounded at high noise: (1 - a_bar) times the squared frame-to-frame change of the error
        a_bar = self.schedule.alpha_bars.to(x0.device)[n].to(x0.dtype).view(-1, 1, 1)
        error = predicted - noise
        velocity = ((1.0 - a_bar) * (error[:, 1:] - error[:, :-1]) ** 2).mean()
        loss = mse + self.cfg.velocity_weight * velocity
        return loss, {"mse": mse.detach(), "velocity": velocity.detach()}


def _speed_spectrum(x):
    """(B, T, C) -> magnitude of the velocity's spectrum over the window (B, T // 2, C)."""
    z = torch.fft.rfft(torch.diff(x, dim=1), dim=1, norm="ortho")
    return torch.sqrt(z.real ** 2 + z.imag ** 2 + 1e-8)


# ----------------------------------------------------------------------------- windows

def window_starts(total: int, window: int, overlap: int) -> list[int]:
    """Evenly spaced starts covering [0, total) with at least `overlap` frames shared."""
    if total <= window:
        return [0]
    count = math.ceil((total - overlap) / (window - overlap))
    return [round(i * (total - window) / (count - 1)) for i in range(count)]


def blend_weights(starts: list[int], window: int, total: int) -> torch.Tensor:
    """(W, window) weights, smooth (C1) ramps where windows overlap, normalised per frame."""
    weights = torch.ones(len(starts), window, dtype=torch.float64)
    for i, start in enumerate(starts):
        if i > 0:   # ramp up over the overlap with the previous window
            ramp = starts[i - 1] + window - start
            u = (torch.arange(ramp, dtype=torch.float64) + 0.5) / ramp
            weights[i, :ramp] = u * u * (3 - 2 * u)            # smoothstep: zero slope at the ends
        if i < len(starts) - 1:
            ramp = start + window - starts[i + 1]
            u = (torch.arange(ramp, dtype=torch.float64) + 0.5) / ramp
            weights[i, window - ramp:] = torch.minimum(weights[i, window - ramp:], (1 - u) * (1 - u) * (1 + 2 * u))
    total_weight = torch.zeros(total, dtype=torch.float64)
    for i, start in enumerate(starts):
        total_weight[start:start + window] += weights[i]
    for i, start in enumerate(starts):
        weights[i] /= total_weight[start:start + window]
    return weights


class WindowedDenoiser:
    """eps for a whole sequence: windows evaluated in batches, predictions blended with smooth
    weights.

    Memory and reproducibility: the network sees at most `batch_windows` windows at a time, so its
    activations do not grow with the speech (docs/reports/BENCHMARK.md, "Memory on long input"),
    and each take is evaluated on its own, so take k of a batch equals a single run with its seed."""

    batch_windows = 32

    def __init__(self, model: DiffMotionV2, speech: torch.Tensor, takes: int, overlap: int | None = None,
                 guidance: float = 1.0, bfloat16: bool = False, network: DiffMotionV2 | None = None):
        cfg = model.cfg
        if guidance != 1.0 and not model.guidable:
            raise GestureError("this diffusion checkpoint was trained without speech dropout, so speech "
                               "adherence (classifier-free guidance) must stay 1")
        self.guidance = float(guidance)
        self.bfloat16 = bool(bfloat16)
        self.model, self.k = model, cfg.subframes
        self.total = speech.shape[0] // cfg.subframes
        self.window = min(cfg.window, self.total)
        # a fifth of the window shared: 6 windows over 20 s, not 7 as with a third, and the same
        # figures on the unseen voices (docs/reports/SPEED.md)
        self.overlap = overlap if overlap is not None else self.window // 5
        self.starts = window_starts(self.total, self.window, self.overlap)
        self.takes = takes
        weights = blend_weights(self.starts, self.window, self.total)
        self.weights = weights.to(torch.float32)[:, :, None]            # (W, L, 1)
        self.condition = None   # the step-independent condition, once per run: (W, L, H)
        with torch.no_grad():
            for batch in self.batches():
                windows = torch.stack([speech[s * self.k:(s + self.window) * self.k] for s in self.starts[batch]])
                condition = model.condition_encoder.speech(windows)
                if self.condition is None:   # filled batch by batch: no second copy
                    self.condition = condition.new_empty((len(self.starts),) + condition.shape[1:])
                self.condition[batch] = condition
        self.network = model if not self.bfloat16 else network or bfloat16_copy(model)
        self.evaluations = 0

    def batches(self):
        return [slice(b, b + self.batch_windows) for b in range(0, len(self.starts), self.batch_windows)]

    def __call__(self, x, index: int):                                   # x: (takes, T, C)
        merged = x.new_zeros(self.takes, self.total, x.shape[-1])
        for take in range(self.takes):
            for batch in self.batches():
                starts = self.starts[batch]
                windows = torch.stack([x[take, s:s + self.window] for s in starts])
                condition = self.condition[batch]
                if self.guidance != 1.0:  # conditional and unconditional halves in one batch
                    windows = torch.cat([windows, windows])
                    condition = torch.cat([condition, self.model.null_condition.detach().expand_as(condition)])
                n = torch.full((windows.shape[0],), index, dtype=torch.long)
                with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=self.bfloat16):
                    eps = self.network.noise_prediction(windows, n, speech_condition=condition).float()
                if self.guidance != 1.0:  # classifier-free guidance: u + s (c - u)
                    conditional, unconditional = eps.chunk(2)
                    eps = unconditional + self.guidance * (conditional - unconditional)
                self.merge(eps[None], batch, out=merged[take:take + 1])
        self.evaluations += 1
        return merged

    def merge(self, per_window, batch=slice(None), out=None):
        """(takes, W', L, C) predictions of the windows in `batch` -> (takes, T, C): weighted sum
        (the weights of all windows are a partition of unity), added into `out` when given."""
        merged = per_window.new_zeros(per_window.shape[0], self.total, per_window.shape[-1]) if out is None else out
        for w, s in enumerate(self.starts[batch]):
            merged[:, s:s + self.window] += per_window[:, w] * self.weights[batch][w]
        return merged


def bfloat16_copy(model: DiffMotionV2) -> DiffMotionV2:
    """The network with its weights in bfloat16, as autocast would cast them on every call (bit for
    bit): once instead of on every step."""
    return copy.deepcopy(model).to(torch.bfloat16)


# ----------------------------------------------------------------------------- sampling

def sample(model: DiffMotionV2, speech: torch.Tensor, *, takes: int = 1, seed: int = 0,
           sampler: str = "dpmpp", steps: int | None = None, temperature: float = 1.0,
           progress: Callable[[float, str], None] | None = None,
           should_cancel: Callable[[], bool] | None = None, stats: dict | None = None,
           speech_adherence: float = 1.0, bfloat16: bool = False,
           network: DiffMotionV2 | None = None) -> torch.Tensor:
    """Normalised pose sequences (takes, T, C) for one speech feature sequence (T*k, D).

    Take i uses its own generator seeded with seed + i, so a take depends only on its seed.
    speech_adherence: classifier-free guidance scale
    (1 = the conditional model alone; > 1 follows the speech more strongly; needs a checkpoint
    trained with speech dropout). bfloat16: the network's products in bfloat16 (torch.autocast),
    the sampler's arithmetic in float64 as always; `network`: bfloat16_copy(model), made once by a
    caller that samples many times (else for this call).
    """
    scheduler = make_scheduler(sampler, model.schedule, steps)
    denoise = WindowedDenoiser(model, speech, takes, guidance=speech_adherence, bfloat16=bfloat16, network=network)
    total, pose_dim = denoise.total, model.cfg.pose_dim
    generators = [torch.Generator().manual_seed(seed + i) for i in range(takes)]

    def noise():
        return temperature * torch.stack([torch.randn(total, pose_dim, generator=g) for g in generators])

    def check(fraction, text):
        if should_cancel is not None and should_cancel():
            raise Cancelled("generation cancelled")
        if progress is not None:
            progress(fraction, text)

    x = noise().double()
    order = scheduler.timesteps
    for i, index in enumerate(order):
        check(i / len(order), f"denoising {i + 1}/{len(order)}")
        eps = denoise(x.float(), index).double()
        x = scheduler.step(eps, i, x, noise)
    check(1.0, "denoised")
    if stats is not None:
        stats.update(evaluations=denoise.evaluations, windows=len(denoise.starts), window=denoise.window)
    return x.float()


# ----------------------------------------------------------------------------- generator

class DiffusionGenerator(CheckpointGenerator):
    """A trained DiffMotion-v2 checkpoint as a core.models.generator.Generator."""

    kind = "diffusion"
    model_class, config_class = DiffMotionV2, DiffusionConfig
    sampling_options = ("temperature", "steps", "sampler", "speech_adherence")

    def __init__(self, model: DiffMotionV2, encoding, feature_config, config: dict):
        self.model = model.eval()
        self.default_speech_adherence = float(config.get("default_speech_adherence", 1.0))
        # not in the paper: a briefly trained model leaves high-frequency jitter, which a Gaussian
        # over time removes (docs/reports/DIFFUSION_STEPS.md)
        self.smoothing_frames = float(config.get("smoothing_frames", 0.0))
        self.smoothing_joints = config.get("smoothing_joints")
        self.encoding = encoding
        self.feature_config = feature_config
        self.fps = float(config["fps"])
        self.skeleton = encoding.skeleton
        self.default_steps = config.get("default_steps", 20)
        self.default_sampler = config.get("default_sampler", "dpmpp")
        self.config = config
        # "auto": bfloat16 where the CPU has it natively; a seed's take then lies about half a
        # millimetre from float32's (docs/reports/SPEED.md)
        self.precision = "auto"

    @property
    def bfloat16(self) -> bool:
        if self.precision not in PRECISIONS:
            raise GestureError(f"unknown precision {self.precision!r}: use one of {', '.join(PRECISIONS)}")
        return self.precision == "bfloat16" or (self.precision == "auto" and native_bfloat16())

    def speech_features(self, audio16k: np.ndarray) -> torch.Tensor:
        from ..speech.features import compute_features

        if n_frames(len(audio16k), self.fps) < 1:
            raise GestureError("the speech is shorter than one motion frame; use a longer clip")
        features = compute_features(np.asarray(audio16k, dtype=np.float32), self.fps, self.feature_config)
        return torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))

    def frames(self, features) -> int:
        """Motion frames of a speech_features sequence."""
        return len(features) // self.feature_config.subframes

    def rhythm_features(self, features):
        return features   # unnormalised, with the VAD and prosody columns where the config has them

    def sample(self, features, *, seed=0, takes=1, steps=None, temperature=None, sampler=None, progress=None,
               should_cancel=None, stats=None, speech_adherence=None):
        """Normalised pose vectors (takes, T, C) for speech_features(audio16k); take k is seeded seed + k."""
        if takes < 1:
            raise GestureError(f"takes must be at least 1, got {takes}")
        return sample(self.model, features, takes=takes, seed=seed, sampler=sampler or self.default_sampler,
                      steps=self.default_steps if steps is None else steps,
                      temperature=1.0 if temperature is None else float(temperature),
                      progress=progress, should_cancel=should_cancel, stats=stats,
                      speech_adherence=self.default_speech_adherence if speech_adherence is None
                      else float(speech_adherence), bfloat16=self.bfloat16,
                      network=self._bfloat16_network if self.bfloat16 else None)

    @functools.cached_property
    def _bfloat16_network(self):
        return bfloat16_copy(self.model)   # the checkpoint's weights do not change once loaded

    @property
    def max_steps(self) -> int:
        """The most sampler steps there are: the model's diffusion steps N."""
        return self.model.cfg.diffusion_steps

    def output_smoothing(self, sampler=None) -> float:
        # tuned for the fast samplers; it over-smooths the 500-step ancestral chain
        return 0.0 if (sampler or self.default_sampler) == "ddpm" else self.smoothing_frames
