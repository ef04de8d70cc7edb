"""Networks for the env's observation kinds.

- :class:`LatticeCNN`: a small convolutional feature extractor for the ``image`` kind at
  any lattice size. SB3's default NatureCNN needs images of at least 36 x 36 pixels; this
  one keeps the resolution with 3 x 3 convolutions (the lattice's neighbourhood) and pools
  globally, so it works from 4 x 4 lattices up.
- :class:`SlotPolicy`: a MaskablePPO policy for the ``interface`` kind that scores every
  slot with one shared network, so that a bond's score depends on its features, not on
  its place in the list (which shifts as the interface grows).
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from qbm_env.envs.observations import InterfaceObservation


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


# --------------------------------------------------------------------------- interface slots
#: Per-slot inputs of :class:`SlotPolicy`, from the ``interface`` observation; ``mask`` last.
SLOT_KEYS = (*InterfaceObservation.FLOAT_KEYS, "zero_energy", "mask")


class SlotFeatures(BaseFeaturesExtractor):
    """The ``interface`` observation's keys stacked per slot, flattened: ``(B, C * F)``."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        n_slots = int(observation_space["mask"].shape[0])  # type: ignore[index]
        super().__init__(observation_space, n_slots * len(SLOT_KEYS))
        self.n_slots = n_slots

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.stack([observations[k].float() for k in SLOT_KEYS], dim=-1).flatten(1)


class SlotHeads(nn.Module):
    """One small network applied to every slot alike: a score per slot, and a value.

    The scores are the action logits (slot ``i`` is action ``i``), so the policy treats
    every interface bond by its own features wherever it sits in the list; the value pools
    the slots' embeddings (mean and max over the valid ones). Follows SB3's
    ``MlpExtractor`` interface (``latent_dim_pi``, ``latent_dim_vf``, ``forward_actor``,
    ``forward_critic``).
    """

    def __init__(self, n_slots: int, n_features: int, hidden: int = 32) -> None:
        super().__init__()
        self.n_slots, self.n_features = n_slots, n_features
        self.embed = nn.Sequential(
            nn.Linear(n_features, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh()
        )
        self.score = nn.Linear(hidden, 1)
        self.value = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.Tanh())
        self.latent_dim_pi = n_slots
        self.latent_dim_vf = hidden

    def _embed(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        slots = features.view(-1, self.n_slots, self.n_features)
        return slots, self.embed(slots)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        _, h = self._embed(features)
        return self.score(h).squeeze(-1)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        slots, h = self._embed(features)
        valid = slots[..., -1:]  # the mask key
        mean = (h * valid).sum(1) / valid.sum(1).clamp(min=1.0)
        top = (h - 2.0 * (1.0 - valid)).amax(1)  # embeddings lie in (-1, 1)
        return self.value(torch.cat([mean, top], dim=-1))

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)


class SlotPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO policy for the ``interface`` observation: :class:`SlotHeads` scores.

    ``hidden`` (a policy keyword) is the width of the per-slot network. ``net_arch`` is not
    used.
    """

    def __init__(self, *args: Any, hidden: int = 32, **kwargs: Any) -> None:
        self.hidden = hidden
        kwargs.setdefault("features_extractor_class", SlotFeatures)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        extractor = self.features_extractor
        assert isinstance(extractor, SlotFeatures)
        heads = SlotHeads(extractor.n_slots, len(SLOT_KEYS), self.hidden)
        self.mlp_extractor = heads  # type: ignore[assignment]  # same interface

    def _build(self, lr_schedule: Schedule) -> None:
        # The slot scores are the logits already: SB3's _build must not add its
        # Linear(latent_dim_pi, n_actions) on top, an n_slots^2 layer (150 million weights,
        # 2.5 GB and 50 s of initialisation at 64x64 when it was built and then dropped).
        self.action_dist.proba_distribution_net = _slot_logits  # type: ignore[method-assign]
        super()._build(lr_schedule)


def _slot_logits(latent_dim: int) -> nn.Module:
    """The action head of :class:`SlotPolicy`: the slot scores as they are."""
    return nn.Identity()
