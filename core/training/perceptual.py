"""Training of the gesture perceptual-loss autoencoder (core.models.perceptual) on pose windows."""
import torch

from ..errors import GestureError
from ..models.perceptual import GesturePerceptualNet


def train_perceptual_net(train_poses: torch.Tensor, val_poses: torch.Tensor | None, steps: int = 2000,
                         batch_size: int = 64, lr: float = 1e-3, seed: int = 0, log=print,
                         channels=(64, 64, 96, 96)):
    """Fit the autoencoder with an L1 reconstruction loss on windows (N, T, C). Returns
    (net in eval mode, list of (step, train_l1, val_l1))."""
    if train_poses.ndim != 3 or train_poses.shape[1] % 4:
        raise GestureError("perceptual training windows must be (N, T, C) with T a multiple of 4")
    torch.manual_seed(seed)
    net = GesturePerceptualNet(train_poses.shape[-1], channels)
    optimiser = torch.optim.Adam(net.parameters(), lr=lr)
    history = []
    running = []
    for step in range(1, steps + 1):
        rows = torch.randint(0, train_poses.shape[0], (batch_size,))
        batch = train_poses[rows]
        loss = (net(batch) - batch).abs().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        running.append(float(loss.detach()))
        if step % 100 == 0 or step == steps:
            val = None
            if val_poses is not None and len(val_poses):
                with torch.no_grad():
                    val = float((net(val_poses) - val_poses).abs().mean())
            history.append((step, sum(running) / len(running), val))
            log(f"step {step}/{steps} train L1 {history[-1][1]:.4f}" + (f" val L1 {val:.4f}" if val is not None else ""))
            running = []
    net.eval()
    for param in net.parameters():
        param.requires_grad_(False)
    return net, history
