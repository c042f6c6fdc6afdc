"""Flow-based co-speech gesture generator with a global encoder (Ye et al., "Audio-Driven
Stylized Gesture Generation with Flow-Based Model", built on MoGlow).

The whole model is in this file, top to bottom:

    StudentT          the fixed latent distribution (multivariate Student's t per frame)
    ActNorm           per-channel affine with data-dependent initialisation (Glow)
    InvConv1x1LU      invertible 1x1 convolution, LU-parametrised (Glow)
    AffineCoupling    GRU coupling network, zero-initialised so it starts as the identity
    FlowStep          ActNorm -> InvConv1x1LU -> AffineCoupling
    TCNBlock          residual Conv1D + BatchNorm + ReLU, Kaiming-initialised
    TCNEncoder        stack of TCNBlocks over a fixed window ("valid" convolutions)
    GlobalEncoder     pose-history TCN + audio TCN -> concatenation -> fully connected layers
    GestureFlow       conditioning (tau past poses, audio window with lookahead, global feature),
                      the flow, the loss NLL + l1*L1 + l2*perceptual, autoregressive sampling and
                      latent-code inference for style transfer
    FlowGenerator     the core.models.generator protocol on top of a shipped checkpoint

Shapes: a pose sequence is (B, T, C) with C the active (non-constant) pose channels, normalised
by the PoseEncoding statistics. Frame t is generated from frames t-tau..t-1 and from the audio of
frames t-tau..t+lookahead. Time 0 of the output is preceded by tau frames of a neutral pose and the
audio is padded with tau frames of silence before and lookahead frames after, so every output frame
has a full window and the output is exactly as long as the audio.
"""
import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ..errors import Cancelled, GestureError
from ..speech.audio import SAMPLE_RATE, n_frames
from .base import CheckpointGenerator
from .perceptual import perceptual_loss


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------
@dataclass
class FlowConfig:
    pose_dim: int = 0               # active pose channels C (set from the data)
    audio_dim: int = 0              # speech features per motion frame (subframes * feature dim)
    history: int = 5                # tau: previous poses fed to every coupling
    lookahead: int = 20             # future audio frames (the paper: 20 at 20 fps)
    steps: int = 8                  # K flow steps
    hidden: int = 160               # GRU hidden size in each coupling
    audio_proj: int = 8             # per-frame audio projection fed to the couplings
    tcn_channels: int = 48
    pose_tcn_blocks: int = 2
    audio_tcn_dilations: tuple = (1, 2, 4)
    global_dim: int = 64            # size of the global feature f_t
    student_df: float = 20.0        # Student's t degrees of freedom (robust training, MoGlow)
    lambda_recon: float = 1.0       # lambda_1 in the paper
    lambda_perceptual: float = 0.1  # lambda_2 in the paper
    recon_temperature: float = 1.0  # latent temperature of the backward pass in training

    @property
    def audio_window(self) -> int:
        return self.history + 1 + self.lookahead

    def to_dict(self) -> dict:
        data = asdict(self)
        data["audio_tcn_dilations"] = list(self.audio_tcn_dilations)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "FlowConfig":
        names = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in names}
        if "audio_tcn_dilations" in values:
            values["audio_tcn_dilations"] = tuple(values["audio_tcn_dilations"])
        return cls(**values)


# --------------------------------------------------------------------------------------------
# latent distribution
# --------------------------------------------------------------------------------------------
class StudentT(nn.Module):
    """Multivariate Student's t with identity scale over the C channels of one frame.

    Heavier tails than a Gaussian keep the NLL gradients of outlier frames bounded, which is why
    the paper (after Alexanderson & Henter's studentising flows) prefers it.
    """

    def __init__(self, dim: int, df: float):
        super().__init__()
        self.dim = dim
        self.df = float(df)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """log density of each frame: z (..., C) -> (...)."""
        d, nu = self.dim, self.df
        const = (math.lgamma((nu + d) / 2) - math.lgamma(nu / 2) - d / 2 * math.log(nu * math.pi))
        return const - (nu + d) / 2 * torch.log1p((z * z).sum(-1) / nu)

    def sample(self, shape, temperature: float, generator: torch.Generator | None = None):
        """shape (..., C). A t sample is a Gaussian divided by sqrt(chi2_nu / nu)."""
        shape = tuple(shape)
        gauss = torch.randn(shape, generator=generator)
        chi2 = _chi2(shape[:-1] + (1,), self.df, generator)
        return temperature * gauss / torch.sqrt(chi2 / self.df)


def _chi2(shape, df: float, generator: torch.Generator | None) -> torch.Tensor:
    # torch's gamma sampler takes no Generator; a chi-square with df degrees of freedom is the squared
    # norm of df Gaussians for integer df, and the Wilson-Hilferty cube for the fractional rest.
    whole = int(df)
    total = torch.zeros(shape)
    if whole:
        total = (torch.randn(shape + (whole,), generator=generator) ** 2).sum(-1)
    rest = df - whole
    if rest > 1e-6:
        g = torch.randn(shape, generator=generator)
        cube = 1 - 2 / (9 * rest) + g * math.sqrt(2 / (9 * rest))
        total = total + rest * cube.clamp_min(1e-3) ** 3
    return total


# --------------------------------------------------------------------------------------------
# flow layers: forward x -> z returns (z, logdet per sequence); reverse z -> x
# --------------------------------------------------------------------------------------------
class ActNorm(nn.Module):
    """y = (x + bias) * exp(logs) per channel; initialised so the first batch is zero-mean,
    unit-variance (Glow)."""

    def __init__(self, dim: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(dim))
        self.logs = nn.Parameter(torch.zeros(dim))
        self.register_buffer("initialized", torch.tensor(0, dtype=torch.uint8))

    @torch.no_grad()
    def _initialize(self, x: torch.Tensor) -> None:
        flat = x.reshape(-1, x.shape[-1])
        self.bias.copy_(-flat.mean(0))
        self.logs.copy_(-torch.log(flat.std(0) + 1e-6))
        self.initialized.fill_(1)

    def forward(self, x, cond=None):
        if not self.initialized and self.training:
            self._initialize(x)
        frames = x.shape[1]
        return (x + self.bias) * torch.exp(self.logs), self.logs.sum() * frames * x.new_ones(x.shape[0])

    def reverse(self, y, cond=None, state=None):
        return y * torch.exp(-self.logs) - self.bias, state


class InvConv1x1LU(nn.Module):
    """Invertible channel mixing W = P L (U + diag(sign * exp(log_s))) (Glow's LU form): the
    log-determinant is sum(log_s) and no matrix determinant is ever computed."""

    def __init__(self, dim: int, seed: int = 0):
        super().__init__()
        rng = np.random.default_rng(seed)
        q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
        import scipy.linalg

        p, lower, upper = scipy.linalg.lu(q)
        s = np.diag(upper)
        self.register_buffer("permutation", torch.tensor(p, dtype=torch.float32))
        self.register_buffer("sign_s", torch.tensor(np.sign(s), dtype=torch.float32))
        self.register_buffer("lower_mask", torch.tril(torch.ones(dim, dim), -1))
        self.register_buffer("eye", torch.eye(dim))
        self.lower = nn.Parameter(torch.tensor(lower, dtype=torch.float32))
        self.upper = nn.Parameter(torch.tensor(np.triu(upper, 1), dtype=torch.float32))
        self.log_s = nn.Parameter(torch.tensor(np.log(np.abs(s)), dtype=torch.float32))

    def weight(self) -> torch.Tensor:
        lower = self.lower * self.lower_mask + self.eye
        upper = self.upper * self.lower_mask.T + torch.diag(self.sign_s * torch.exp(self.log_s))
        return self.permutation @ lower @ upper

    def forward(self, x, cond=None):
        return x @ self.weight().T, self.log_s.sum() * x.shape[1] * x.new_ones(x.shape[0])

    def reverse(self, y, cond=None, state=None, weight_inverse=None):
        inverse = torch.linalg.inv(self.weight()) if weight_inverse is None else weight_inverse
        return y @ inverse.T, state


class AffineCoupling(nn.Module):
    """[O', O''] = [I', (I'' + b) * s], [b, s] = NN(I', x_{t-tau:t-1}, a_{t-tau:t+L}, f_t).

    NN is a GRU running along time (the paper's replacement for MoGlow's LSTM) followed by a
    zero-initialised linear layer, so b = 0 and s = 1 at the start: the coupling is the identity.
    s = 2 * sigmoid(h) is bounded in (0, 2), which keeps the reverse pass from exploding.
    """

    def __init__(self, dim: int, cond_dim: int, hidden: int):
        super().__init__()
        self.keep = dim // 2
        self.change = dim - self.keep
        self.gru = nn.GRU(self.keep + cond_dim, hidden, batch_first=True)
        self.out = nn.Linear(hidden, 2 * self.change)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def _shift_scale(self, kept, cond, state):
        hidden, state = self.gru(torch.cat([kept, cond], -1), state)
        shift, raw = self.out(hidden).chunk(2, -1)
        return shift, 2 * torch.sigmoid(raw), state

    def forward(self, x, cond):
        kept, changed = x[..., :self.keep], x[..., self.keep:]
        shift, scale, _ = self._shift_scale(kept, cond, None)
        logdet = torch.log(scale).sum((1, 2))
        return torch.cat([kept, (changed + shift) * scale], -1), logdet

    def reverse(self, y, cond, state=None):
        kept, changed = y[..., :self.keep], y[..., self.keep:]
        shift, scale, state = self._shift_scale(kept, cond, state)
        return torch.cat([kept, changed / scale - shift], -1), state


class FlowStep(nn.Module):
    def __init__(self, dim: int, cond_dim: int, hidden: int, seed: int):
        super().__init__()
        self.actnorm = ActNorm(dim)
        self.invconv = InvConv1x1LU(dim, seed)
        self.coupling = AffineCoupling(dim, cond_dim, hidden)

    def forward(self, x, cond):
        x, logdet_a = self.actnorm(x)
        x, logdet_w = self.invconv(x)
        x, logdet_c = self.coupling(x, cond)
        return x, logdet_a + logdet_w + logdet_c

    def reverse(self, z, cond, state=None, weight_inverse=None):
        x, state = self.coupling.reverse(z, cond, state)
        x, _ = self.invconv.reverse(x, weight_inverse=weight_inverse)
        x, _ = self.actnorm.reverse(x)
        return x, state


# --------------------------------------------------------------------------------------------
# global encoder
# --------------------------------------------------------------------------------------------
class TCNBlock(nn.Module):
    """relu(BN(conv(x)) + x) with a "valid" dilated convolution: the residual is cropped to the
    output, so each output sample sees exactly its receptive field and nothing outside it."""

    def __init__(self, channels: int, dilation: int = 1, kernel: int = 3):
        super().__init__()
        self.trim = dilation * (kernel - 1) // 2
        self.conv = nn.Conv1d(channels, channels, kernel, dilation=dilation)
        self.norm = nn.BatchNorm1d(channels)
        nn.init.kaiming_normal_(self.conv.weight, nonlinearity="relu")
        nn.init.zeros_(self.conv.bias)

    def forward(self, x):
        return F.relu(self.norm(self.conv(x)) + x[..., self.trim:x.shape[-1] - self.trim])


class TCNEncoder(nn.Module):
    """Residual TCN over a window of `window` frames -> one vector per window position.

    Applied to a whole sequence (B, in, T) it returns (B, out, T - window + 1): output j encodes
    frames j .. j + window - 1, which equals running it on every window separately.
    """

    def __init__(self, in_dim: int, channels: int, out_dim: int, window: int, dilations):
        super().__init__()
        self.window = window
        self.inp = nn.Conv1d(in_dim, channels, 1)
        self.blocks = nn.Sequential(*[TCNBlock(channels, d) for d in dilations])
        span = 1 + 2 * sum(dilations)
        if span > window:
            raise ValueError(f"TCN receptive field {span} exceeds the window {window}")
        # the last layer covers what the blocks leave of the window: a learned temporal summary
        self.head = nn.Conv1d(channels, out_dim, window - span + 1)
        nn.init.kaiming_normal_(self.inp.weight, nonlinearity="relu")
        nn.init.kaiming_normal_(self.head.weight, nonlinearity="relu")

    def forward(self, x):
        return self.head(self.blocks(F.relu(self.inp(x))))

    def window_layers(self, after=None):
        """The encoder on one window of (window, in) frames, flattened, as dense affine maps
        [(M, b)] with a ReLU between each and the next: its convolutions, batch norms (eval) and
        residuals folded. after: a linear map applied to the output (folded into the last)."""
        def first(v):
            return self.inp(v.view(len(v), self.window, -1).transpose(1, 2))

        def last(h):
            out = self.head(h).flatten(1)
            return out if after is None else after(out)

        stages = [first] + [(lambda h, b=b: b.norm(b.conv(h)) + h[..., b.trim:h.shape[-1] - b.trim])
                            for b in self.blocks] + [last]
        shape, layers = (self.window * self.inp.in_channels,), []
        for stage in stages:
            probe = torch.cat([torch.zeros(1, *shape), torch.eye(math.prod(shape)).view(-1, *shape)])
            out = stage(probe)
            shape, out = out.shape[1:], out.flatten(1)
            layers.append((out[1:] - out[:1], out[0]))
        return layers


class GlobalEncoder(nn.Module):
    """Pose-history TCN and audio TCN, concatenated, then fully connected layers -> f_t.
    One instance is shared by every flow step."""

    def __init__(self, config: FlowConfig):
        super().__init__()
        c = config
        self.pose = TCNEncoder(c.pose_dim, c.tcn_channels, c.global_dim, c.history, (1,) * c.pose_tcn_blocks
                               if 1 + 2 * c.pose_tcn_blocks <= c.history else (1,))
        self.audio = TCNEncoder(c.audio_dim, c.tcn_channels, c.global_dim, c.audio_window,
                                c.audio_tcn_dilations)
        self.fc = nn.Sequential(nn.Linear(2 * c.global_dim, c.global_dim), nn.ReLU(),
                                nn.Linear(c.global_dim, c.global_dim))

    def encode_audio(self, audio):
        """audio (B, T, A) -> (B, T - window + 1, G): audio code of every window position."""
        return self.audio(audio.transpose(1, 2)).transpose(1, 2)

    def encode_pose(self, poses):
        """poses (B, T, C) -> (B, T - history + 1, G)."""
        return self.pose(poses.transpose(1, 2)).transpose(1, 2)

    def combine(self, pose_code, audio_code):
        return self.fc(torch.cat([pose_code, audio_code], -1))


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
class GestureFlow(nn.Module):
    def __init__(self, config: FlowConfig, perceptual: nn.Module | None = None):
        super().__init__()
        if config.pose_dim < 2 or config.audio_dim < 1:
            raise ValueError("FlowConfig needs pose_dim >= 2 and audio_dim >= 1 (set from the data)")
        self.config = c = config
        self.audio_proj = nn.Linear(c.audio_dim, c.audio_proj)
        self.global_encoder = GlobalEncoder(c)
        cond_dim = c.history * c.pose_dim + c.audio_window * c.audio_proj + c.global_dim
        self.steps = nn.ModuleList([FlowStep(c.pose_dim, cond_dim, c.hidden, seed=k) for k in range(c.steps)])
        self.latent = StudentT(c.pose_dim, c.student_df)
        # the perceptual feature extractor is frozen and not part of this state dict
        self.perceptual = [perceptual] if perceptual is not None else []

    # ---- flow over a sequence (teacher-forced conditioning) ----------------------------------
    def flow_forward(self, x, cond):
        """x (B, T, C), cond (B, T, D) -> z (B, T, C), log|det dz/dx| (B,)."""
        logdet = x.new_zeros(x.shape[0])
        for step in self.steps:
            x, ld = step(x, cond)
            logdet = logdet + ld
        return x, logdet

    def flow_reverse(self, z, cond, states=None):
        """z (B, T, C) -> x; states: per-step GRU states carried between calls (generation)."""
        states = list(states) if states is not None else [None] * len(self.steps)
        for k in reversed(range(len(self.steps))):
            z, states[k] = self.steps[k].reverse(z, cond, states[k])
        return z, states

    # ---- conditioning ------------------------------------------------------------------------
    def conditioning(self, poses, audio):
        """poses (B, L, C) and audio (B, L + lookahead, A) where pose frame i and audio frame i are
        the same instant. Returns cond (B, L - history, D) for targets i = history .. L - 1."""
        c = self.config
        targets = poses.shape[1] - c.history
        if targets < 1 or audio.shape[1] != poses.shape[1] + c.lookahead:
            raise ValueError("conditioning needs more than `history` poses and lookahead extra audio frames")
        hist = poses[:, :-1].unfold(1, c.history, 1)                        # (B, targets, C, tau)
        audio_small = self.audio_proj(audio).unfold(1, c.audio_window, 1)  # (B, targets, p, W)
        pose_code = self.global_encoder.encode_pose(poses[:, :-1])
        audio_code = self.global_encoder.encode_audio(audio)
        f = self.global_encoder.combine(pose_code, audio_code)
        return torch.cat([hist.transpose(2, 3).flatten(2), audio_small.transpose(2, 3).flatten(2), f], -1)

    # ---- training ----------------------------------------------------------------------------
    def loss(self, poses, audio, generator=None):
        """Training loss for windows: poses (B, L, C) normalised active channels, audio
        (B, L + lookahead, A). Returns (total, dict of floats)."""
        c = self.config
        cond = self.conditioning(poses, audio)
        x = poses[:, c.history:]
        z, logdet = self.flow_forward(x, cond)
        dims = x.shape[1] * x.shape[2]
        nll = -(self.latent.log_prob(z).sum(1) + logdet).mean() / dims   # nats per dimension
        total = nll
        parts = {"nll": float(nll.detach())}
        if c.lambda_recon > 0 or (c.lambda_perceptual > 0 and self.perceptual):
            # backward pass from a random latent, same conditioning (the paper's AutoEncoder view)
            z_random = self.latent.sample(tuple(z.shape), c.recon_temperature, generator).to(z.device)
            x_hat, _ = self.flow_reverse(z_random, cond)
            recon = (x_hat - x).abs().mean()
            total = total + c.lambda_recon * recon
            parts["recon"] = float(recon.detach())
            if c.lambda_perceptual > 0 and self.perceptual:
                perceptual = perceptual_loss(self.perceptual[0], x_hat, x)
                total = total + c.lambda_perceptual * perceptual
                parts["perceptual"] = float(perceptual.detach())
        parts["loss"] = float(total.detach())
        return total, parts

    # ---- generation --------------------------------------------------------------------------
    CHUNK = 256   # frames whose audio part of the couplings' input is computed at once

    @torch.no_grad()
    def sample(self, audio, start_poses, codes, progress=None, should_cancel=None):
        """Autoregressive generation. audio (B, N + history + lookahead, A) already padded,
        start_poses (B, history, C), codes (B, N, C) latent codes (random or from a reference).
        Returns (B, N, C)."""
        c = self.config
        frames = codes.shape[1]
        # per-frame audio projection; its windows are unfolded CHUNK frames at a time (all frames at
        # once would hold audio_window copies of it)
        projected = self.audio_proj(audio)                                   # (B, T, p)
        audio_code = self.global_encoder.encode_audio(audio)                # (B, N, G)
        # FlowStep.reverse with what does not change between frames taken out of the loop (inverse
        # weights, the GRU's weights, the actnorm's scale): the per-frame calls are most of the time.
        # Each coupling's GRU input is [kept, history, audio window, f]; the input weights of all
        # couplings apply to the last three at once, the audio window's part for CHUNK frames at a time
        steps, gate_weights, gate_biases = [], [], []
        for step in reversed(self.steps):
            coupling, actnorm = step.coupling, step.actnorm
            w_ih, w_hh, b_ih, b_hh = coupling.gru._flat_weights
            gate_weights.append(w_ih[:, coupling.keep:])
            gate_biases.append(b_ih)
            keep, change = coupling.keep, coupling.change
            # the coupling's output layer gives -shift (its shift rows negated) and the scale's logit;
            # the inverse 1x1 conv with the actnorm's scale folded in, split at the kept channels
            negate = torch.cat([-torch.ones(change), torch.ones(change)])[:, None]
            unmix = torch.linalg.inv(step.invconv.weight()).T * torch.exp(-actnorm.logs)
            steps.append((keep, w_ih[:, :keep].contiguous(), w_hh, b_hh, coupling.out.weight * negate,
                          coupling.out.bias * negate[:, 0], unmix[:keep].contiguous(), unmix[keep:].contiguous(),
                          -actnorm.bias))
        gate_weights, gate_biases = torch.cat(gate_weights), torch.cat(gate_biases)   # (K * 3H, D), (K * 3H,)
        history_width = c.history * c.pose_dim
        audio_width = c.audio_window * c.audio_proj
        audio_weights = gate_weights[:, history_width:history_width + audio_width]
        pose_weights = torch.cat([gate_weights[:, :history_width], gate_weights[:, history_width + audio_width:]], 1)
        gates_per_step = 3 * c.hidden
        # the pose-history TCN and the global encoder's layers as dense maps, exact up to rounding:
        # five products per frame instead of about twenty module calls. The audio code's part of
        # fc[0] for all frames at once, fc[2] folded into the couplings' weights for f_t
        first_fc, second_fc = self.global_encoder.fc[0], self.global_encoder.fc[2]
        pose_part, audio_part = first_fc.weight.split([c.global_dim, c.global_dim], 1)
        pose_layers = self.global_encoder.pose.window_layers(after=lambda code: F.linear(code, pose_part))
        audio_terms = F.linear(audio_code, audio_part, first_fc.bias + pose_layers[-1][1])   # (B, N, G)
        f_weights = pose_weights[:, history_width:]
        gate_biases = gate_biases + f_weights @ second_fc.bias
        f_weights = (f_weights @ second_fc.weight).T.contiguous()                           # (G, K * 3H)
        # the history enters the TCN's first layer and the couplings: one product for both
        first_width = len(pose_layers[0][1])
        history_weights = torch.cat([pose_layers[0][0], pose_weights[:, :history_width].T], 1)
        history_bias = torch.cat([pose_layers[0][1], torch.zeros(len(pose_weights))])
        hidden_layers = pose_layers[1:-1]
        encoder_out = pose_layers[-1][0]
        # the start poses, then each frame as it is made: frame i's history is a view of it
        poses = torch.cat([start_poses, start_poses.new_empty(codes.shape)], 1)
        states = [poses.new_zeros(poses.shape[0], c.hidden) for _ in steps]
        report_every = max(1, frames // 50)
        audio_gates = None
        for i in range(frames):
            if should_cancel is not None and should_cancel():
                raise Cancelled("generation cancelled")
            if i % self.CHUNK == 0:
                windows = projected[:, i:i + self.CHUNK + c.audio_window - 1].unfold(1, c.audio_window, 1)
                audio_gates = F.linear(windows.transpose(2, 3).flatten(2), audio_weights, gate_biases)
            # GlobalEncoder.combine(encode_pose(history), audio code) and its part of the gates
            h, history_gates = torch.addmm(history_bias, poses[:, i:i + c.history].flatten(1), history_weights).split(
                [first_width, len(history_bias) - first_width], 1)
            for weight, bias in hidden_layers:
                h = torch.addmm(bias, h.relu_(), weight)
            h = torch.addmm(audio_terms[:, i], h.relu_(), encoder_out).relu_()
            gates = torch.addmm(audio_gates[:, i % self.CHUNK] + history_gates, h, f_weights).split(gates_per_step, 1)
            x = codes[:, i]
            for k, (keep, w_kept, w_hh, b_hh, out_weight, out_bias, unmix_kept, unmix_changed, unbias) in enumerate(steps):
                kept, changed = x.split([keep, x.shape[1] - keep], 1)
                # AffineCoupling.reverse: changed / (2 sigmoid(raw)) - shift; InvConv1x1LU.reverse, ActNorm.reverse
                states[k] = torch.gru_cell(kept, states[k], w_kept, w_hh, gates[k], b_hh)
                negative_shift, raw = F.linear(states[k], out_weight, out_bias).chunk(2, -1)
                changed = torch.addcdiv(negative_shift, changed, torch.sigmoid(raw), value=0.5)
                x = torch.addmm(torch.addmm(unbias, kept, unmix_kept), changed, unmix_changed)
            poses[:, c.history + i] = x
            if progress is not None and i % report_every == 0:
                progress(i / frames, "sampling gestures")
        return poses[:, c.history:]

    @torch.no_grad()
    def infer_codes(self, poses, audio):
        """Latent codes of a given motion through the forward flow: poses (B, history + N, C),
        audio (B, history + N + lookahead, A) -> (B, N, C)."""
        cond = self.conditioning(poses, audio)
        z, _ = self.flow_forward(poses[:, self.config.history:], cond)
        return z


def _take_progress(progress, take: int, takes: int):
    """progress(fraction, text) of one take among `takes` sampled one after the other."""
    if progress is None:
        return None
    return lambda fraction, text: progress((take + fraction) / takes, text)


def _frames_of(features: np.ndarray, subframes: int) -> np.ndarray:
    """(T * k, D) sub-frame features -> (T, k * D): one audio vector per motion frame."""
    frames = features.shape[0] // subframes
    return features[:frames * subframes].reshape(frames, subframes * features.shape[1])


# --------------------------------------------------------------------------------------------
# style transfer helpers
# --------------------------------------------------------------------------------------------
def fit_codes(codes: torch.Tensor, frames: int) -> torch.Tensor:
    """Reference codes (N_ref, C) tiled back and forth (ping-pong, so the code sequence has no
    jump at the seams) or cropped to `frames`."""
    if codes.shape[0] >= frames:
        return codes[:frames]
    cycle = torch.cat([codes, codes.flip(0)[1:-1]], 0) if codes.shape[0] > 2 else codes
    reps = -(-frames // cycle.shape[0])
    return cycle.repeat(reps, 1)[:frames]


def blend_codes(reference: torch.Tensor, random: torch.Tensor, strength: float) -> torch.Tensor:
    """strength 1 = the reference's codes, 0 = random codes. Variance-preserving blend
    s*ref + sqrt(1-s^2)*random, so intermediate strengths stay typical samples of the latent
    instead of shrinking towards zero (which would just look calmer)."""
    s = float(strength)
    return s * reference + math.sqrt(max(0.0, 1.0 - s * s)) * random


# --------------------------------------------------------------------------------------------
# the generator
# --------------------------------------------------------------------------------------------
def correlated_codes(codes: torch.Tensor, sigma: float) -> torch.Tensor:
    """Random codes (takes, T, C) low-passed over time by a Gaussian of `sigma` frames (0:
    unchanged) and rescaled so that each code keeps its spread. Independent codes decode to
    frame-to-frame jitter that the output smoothing then removes together with the torso's own
    motion; a real innovation persists over a few frames (checkpoints/flow/TRAINING.md)."""
    if sigma <= 0 or codes.shape[1] < 2:
        return codes
    from scipy.ndimage import gaussian_filter1d

    radius = int(4.0 * sigma + 0.5)   # gaussian_filter1d's own truncation
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    gain = np.sqrt(np.sum((kernel / kernel.sum()) ** 2))
    # "wrap": every frame sees a whole kernel, so the spread is the same at the take's ends
    smooth = gaussian_filter1d(codes.double().numpy(), sigma, axis=1, mode="wrap") / gain
    return torch.from_numpy(smooth).to(codes.dtype)


class FlowGenerator(CheckpointGenerator):
    """core.models.generator.Generator for a trained GestureFlow checkpoint.

    The reference motion of style transfer has no audio. We condition its forward pass on the
    features of *silence* (a zero signal through the same feature pipeline): that is the only
    audio that is known to be true for it (nobody spoke), it is inside the training distribution
    (ZEGGS takes contain pauses), and it makes the codes describe everything the motion does that
    silence does not explain, which is the style. The alternative, the new speech, would pair the
    reference with words it never accompanied and make part of its movement "explained away".
    docs/reports/STYLE_TRANSFER.md measures both.

    Two safeguards make codes of motion from other captures usable: reference channels whose mean
    is a retargeting offset far outside the training range are re-centred and clamped
    (reference_poses), and the codes lose their constant part and their size is compressed toward
    that of a sample at the sampling temperature (normalised away, every style would be equally
    calm; kept, they jitter).
    """

    kind = "flow"
    model_class, config_class = GestureFlow, FlowConfig
    required_config = ("active", "full_pose_dim", "neutral", "audio_mean", "audio_std")

    def __init__(self, model: GestureFlow, encoding, feature_config, config: dict):
        self.model = model.eval()
        self.encoding = encoding
        self.feature_config = feature_config
        self.fps = float(config["fps"])
        self.skeleton = encoding.skeleton
        self.active = list(config["active"])
        self.full_pose_dim = int(config["full_pose_dim"])
        self.neutral = torch.tensor(config["neutral"], dtype=torch.float32)
        self.audio_mean = torch.tensor(config["audio_mean"], dtype=torch.float32)
        self.audio_std = torch.tensor(config["audio_std"], dtype=torch.float32)
        self.default_temperature = float(config.get("default_temperature", 0.8))
        # truncated sampling: random codes are clipped to +-latent_clip * temperature, as the
        # Student-t tails can drive the autoregressive flow into a burst of jitter; 0 disables it
        self.latent_clip = float(config.get("latent_clip", 2.5))
        # temporally correlated random codes (Gaussian sigma in frames; 0 = independent, as in
        # training): see correlated_codes
        self.latent_correlation = float(config.get("latent_correlation_frames", 0.0))
        # output smoothing (core.pipeline.shaping.smooth); 0 in older checkpoints
        self.smoothing_frames = float(config.get("smoothing_frames", 0.0))
        self.smoothing_joints = config.get("smoothing_joints")
        self.config = config

    # ---- audio -------------------------------------------------------------------------------
    def speech_features(self, audio16k: np.ndarray) -> torch.Tensor:
        """Normalised per-frame audio for N = n_frames(len(audio16k)) output frames, with `history`
        frames of silence before and `lookahead` after: (N + history + lookahead, A). The silence
        is added inside the feature computation: no padded copy of hours of speech."""
        from ..speech.features import compute_features

        c = self.model.config
        audio16k = np.asarray(audio16k, dtype=np.float32).reshape(-1)
        frames = n_frames(len(audio16k), self.fps)
        if frames < 1:
            raise GestureError("the speech is shorter than one motion frame; use a longer clip")
        per_frame = int(round(SAMPLE_RATE / self.fps))
        features = compute_features(audio16k, self.fps, self.feature_config,
                                    pad=(c.history * per_frame, (c.lookahead + 2) * per_frame))
        features = _frames_of(features, self.feature_config.subframes)[:frames + c.history + c.lookahead]
        features = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))
        return features.sub_(self.audio_mean).div_(self.audio_std)   # in place: no copies of hours of it

    def silence(self, frames: int) -> torch.Tensor:
        """Normalised audio features of `frames` frames of silence, shaped like speech_features."""
        c = self.model.config
        audio = self.speech_features(np.zeros(int(round(frames * SAMPLE_RATE / self.fps)), np.float32))
        return audio[:frames + c.history + c.lookahead]

    # ---- poses -------------------------------------------------------------------------------
    def encode_motion(self, motion) -> torch.Tensor:
        """A Motion on any skeleton -> normalised active channels (T, C) on the model skeleton at
        the model rate. Other skeletons go through core.rig.retarget (the add-on's code)."""
        from ..rig.retarget import retarget_motion

        if list(motion.skeleton.names) != list(self.skeleton.names):
            motion = retarget_motion(motion, self.skeleton)
        if abs(motion.fps - self.fps) > 1e-6:
            motion = motion.resample(self.fps)
        full = torch.as_tensor(np.asarray(self.encoding.encode(motion)), dtype=torch.float32)
        return full[:, self.active]

    # a reference channel whose mean sits further than this from the training mean (in training
    # standard deviations) is a rest-pose offset left by retargeting, not style: it is re-centred
    reference_code_exponent = 0.5
    reference_offset_limit = 3.0
    reference_clamp = 4.0

    def reference_poses(self, style) -> torch.Tensor:
        poses = self.encode_motion(style)
        mean = poses.mean(0, keepdim=True)
        poses = torch.where(mean.abs() > self.reference_offset_limit, poses - mean, poses)
        return poses.clamp(-self.reference_clamp, self.reference_clamp)

    def style_codes(self, style) -> torch.Tensor:
        """Latent codes (N_ref, C) of a reference motion through the forward flow, its missing
        audio conditioned as silence (see the class docstring)."""
        c = self.model.config
        poses = self.reference_poses(style)
        if poses.shape[0] < 2:
            raise GestureError("the style reference has fewer than 2 frames at 20 fps; use a longer motion")
        # the reference's first pose stands still for `history` frames before it starts, exactly
        # like the neutral pose does before generated speech
        poses = torch.cat([poses[:1].repeat(c.history, 1), poses], 0)
        audio = self.silence(poses.shape[0] - c.history)
        return self.model.infer_codes(poses[None], audio[None])[0]

    # ---- sampling ----------------------------------------------------------------------------
    def frames(self, features) -> int:
        """Motion frames of a speech_features sequence."""
        return features.shape[0] - self.model.config.history - self.model.config.lookahead

    def sample(self, features, *, seed=0, takes=1, temperature=None, style=None, style_strength=1.0,
               progress=None, should_cancel=None):
        """Normalised active pose channels (takes, T, C) for speech_features(audio16k); take k is
        seeded seed + k. A style reference's latent codes blend into the random ones (the paper's
        style transfer)."""
        if takes < 1:
            raise GestureError(f"takes must be at least 1, got {takes}")
        from ..validation import style_strength as check_strength

        style_strength = check_strength(style_strength)
        temperature = self.default_temperature if temperature is None else float(temperature)
        if temperature < 0:
            raise GestureError(f"temperature must be >= 0, got {temperature}")
        c = self.model.config
        frames = self.frames(features)
        # one random generator per take, seeded seed + k - 1: take k equals a single run with that seed
        codes = torch.cat([self.model.latent.sample((1, frames, c.pose_dim), temperature,
                                                    torch.Generator().manual_seed(int(seed) + k))
                           for k in range(takes)])
        codes = correlated_codes(codes, self.latent_correlation)
        if self.latent_clip > 0:
            codes = codes.clamp(-self.latent_clip * temperature, self.latent_clip * temperature)
        if style is not None:
            reference = self.style_codes(style)
            # an overconfident flow maps unseen motion far into the latent's tails, which decodes to
            # jitter: the whole sequence is scaled toward a sample's typical size at this temperature
            typical = temperature * math.sqrt(c.student_df / (c.student_df - 2)) if c.student_df > 2 else temperature
            reference = reference - reference.mean(0, keepdim=True)
            rms = float(reference.pow(2).mean().sqrt())
            if rms > typical:
                # compress rather than normalise: rms -> typical * (rms / typical) ** exponent keeps
                # the order of energy between references (exponent 0 would make them all equal)
                reference = reference * (typical / rms) ** (1.0 - self.reference_code_exponent)
            reference = fit_codes(reference, frames)
            codes = blend_codes(reference[None].expand_as(codes), codes, style_strength)
        start = self.neutral[self.active].repeat(1, c.history, 1)
        # take by take: a batch rounds differently from a single run and the autoregression carries
        # that on, so take k equals the single run with its seed only this way
        return torch.cat([
            self.model.sample(features[None], start, codes[k:k + 1], progress=_take_progress(progress, k, takes),
                              should_cancel=should_cancel) for k in range(takes)])
