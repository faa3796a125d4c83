"""FiLM: feature-wise linear modulation of a feature map by a context vector (Perez et al. 2018)."""

import torch
from torch import Tensor, nn


class FiLM(nn.Module):
    """``(1 + gamma(c)) * x + beta(c)``, applied per channel.

    Both projections are zero-initialised (weights and biases), so the layer is the identity at
    initialisation and a pretrained backbone starts out unchanged ("identity-initialized FiLM",
    RT-1 p.5; ``film_conditioning_layer.py`` of the official code).

    Args:
        context_dim: size of the conditioning vector (512 for the Universal Sentence Encoder).
        num_channels: C, the channels of the feature map to modulate.
    """

    def __init__(self, context_dim: int, num_channels: int):
        super().__init__()
        self.add = nn.Linear(context_dim, num_channels)
        self.mult = nn.Linear(context_dim, num_channels)
        for layer in (self.add, self.mult):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        """x: (B, C, H, W) feature map; context: (B, context_dim) -> (B, C, H, W)."""
        gamma = self.mult(context)[:, :, None, None]
        beta = self.add(context)[:, :, None, None]
        return torch.addcmul(x + beta, x, gamma)
