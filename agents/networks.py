"""A small convolutional feature extractor for the ``image`` observation at any lattice size.

SB3's default NatureCNN needs images of at least 36 x 36 pixels; this one keeps the
resolution with 3 x 3 convolutions (the lattice's neighbourhood) and pools globally, so it
works from 4 x 4 lattices up.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class LatticeCNN(BaseFeaturesExtractor):
    """Three 3x3 convolutions, then the mean and max over the lattice, then a linear layer.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Box
        Channel-first image space ``(C, H, W)``.
    features_dim : int
        Output size.
    channels : int
        Width of the convolutions.
    """

    def __init__(
        self, observation_space: spaces.Box, features_dim: int = 64, channels: int = 32
    ) -> None:
        super().__init__(observation_space, features_dim)
        c_in = observation_space.shape[0]
        self.conv = nn.Sequential(
            nn.Conv2d(c_in, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
        )
        self.head = nn.Sequential(nn.Linear(2 * channels, features_dim), nn.ReLU())

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        h = self.conv(observations)
        pooled = torch.cat([h.mean(dim=(2, 3)), h.amax(dim=(2, 3))], dim=1)
        return self.head(pooled)
