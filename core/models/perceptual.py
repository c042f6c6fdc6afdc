"""Gesture perceptual loss (Ye et al. 2022, eq. 10): a convolutional encoder-decoder trained to
reconstruct motion windows; the 4th encoder layer's feature map compares real and generated motion.

    python -m core train-perceptual --data ../shared/data --out checkpoints/flow/perceptual.safetensors

There is no pre-trained "VGG for gestures", so, as in the paper, we train our own on the training
split. It works on the same normalised active pose channels as the flow (the PoseEncoding is saved
with it and the flow checks that they agree).
"""
from torch import nn
from torch.nn import functional as F

from ..checkpoint import load_checkpoint, save_checkpoint
from ..errors import CheckpointError
from ..paths import CHECKPOINT_DIR

DEFAULT_PATH = CHECKPOINT_DIR / "flow" / "perceptual.safetensors"


class GesturePerceptualNet(nn.Module):
    """Conv1D encoder (4 layers, time downsampled by 4) and a mirrored decoder.

    features(x) is the 4th encoder layer: (B, channels[-1], T/4) for x (B, T, C).
    """

    def __init__(self, pose_dim: int, channels=(64, 64, 96, 96)):
        super().__init__()
        self.pose_dim = pose_dim
        self.channels = tuple(channels)
        c1, c2, c3, c4 = self.channels
        self.encoder = nn.ModuleList([
            nn.Conv1d(pose_dim, c1, 5, padding=2),
            nn.Conv1d(c1, c2, 4, stride=2, padding=1),
            nn.Conv1d(c2, c3, 3, padding=1),
            nn.Conv1d(c3, c4, 4, stride=2, padding=1),
        ])
        self.decoder = nn.Sequential(
            nn.ConvTranspose1d(c4, c3, 4, stride=2, padding=1), nn.LeakyReLU(0.2),
            nn.Conv1d(c3, c2, 3, padding=1), nn.LeakyReLU(0.2),
            nn.ConvTranspose1d(c2, c1, 4, stride=2, padding=1), nn.LeakyReLU(0.2),
            nn.Conv1d(c1, pose_dim, 5, padding=2),
        )

    def encode(self, x):
        h = x.transpose(1, 2)
        for layer in self.encoder:
            h = F.leaky_relu(layer(h), 0.2)
        return h

    def features(self, x):
        """The 4th encoder layer's feature map (what eq. 10 compares)."""
        return self.encode(x)

    def forward(self, x):
        """Reconstruction of x (B, T, C); T must be a multiple of 4."""
        return self.decoder(self.encode(x)).transpose(1, 2)

    def config(self) -> dict:
        return {"pose_dim": self.pose_dim, "channels": list(self.channels)}


def perceptual_loss(net: GesturePerceptualNet, generated, real):
    """L_gp = |omega(x_hat) - omega(x)|_1 / (C H W)."""
    return (net.features(generated) - net.features(real)).abs().mean()


def save_perceptual(path, net: GesturePerceptualNet, extra: dict) -> None:
    save_checkpoint(path, net.state_dict(), {"kind": "gesture-perceptual", "net": net.config(), **extra})


def load_perceptual(path=DEFAULT_PATH):
    """(frozen net in eval mode, config)."""
    tensors, config = load_checkpoint(path)
    if config.get("kind") != "gesture-perceptual":
        raise CheckpointError(f"{path} is not a gesture perceptual-loss checkpoint; train one with "
                              "`python -m core train-perceptual`")
    net = GesturePerceptualNet(config["net"]["pose_dim"], config["net"]["channels"])
    net.load_state_dict(tensors)
    net.eval()
    for param in net.parameters():
        param.requires_grad_(False)
    return net, config
