"""Networks for the env's observation kinds.

- :class:`LatticeCNN`: a small convolutional feature extractor for the ``image`` kind at
  any lattice size. SB3's default NatureCNN needs images of at least 36 x 36 pixels; this
  one keeps the resolution with 3 x 3 convolutions (the lattice's neighbourhood) and pools
  globally, so it works from 4 x 4 lattices up.
- :class:`SlotPolicy`: a MaskablePPO policy for the ``interface`` kind that scores every
  occupied slot with one shared network, so that a bond's score depends on its features, not
  on its place in the list (which shifts as the interface grows). Only the valid slots (a few
  hundred of the thousands the fixed-capacity observation holds) go through the network.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from functools import partial
from typing import Any, NamedTuple

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib.common.maskable.buffers import (
    MaskableDictRolloutBuffer,
    MaskableDictRolloutBufferSamples,
)
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

#: Logit of an invalid slot: the value sb3-contrib's masking gives it, finite so that
#: ``0 * logit`` stays 0 in the entropy.
INVALID_LOGIT = -1.0e8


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
def slot_keys(observation_space: spaces.Dict) -> tuple[str, ...]:
    """The per-slot inputs of :class:`SlotPolicy`: the observation's float keys, sorted.

    ``mask`` picks the slots and ``bond_id`` (an integer label) is not an input; the
    ``zero_energy`` flag is 0 on every valid slot.
    """
    return tuple(
        sorted(
            key
            for key, space in observation_space.spaces.items()
            if isinstance(space, spaces.Box)
            and np.issubdtype(space.dtype, np.floating)
            and key != "bond_id"  # a label, float32 only so that flattening stays float32
        )
    )


class PackedSlots(NamedTuple):
    """The valid slots of a batch of ``interface`` observations, packed into rows.

    Attributes
    ----------
    batch, slot : Tensor of int64, shape (N,)
        Observation and slot of each row (the nonzero entries of the mask, row-major).
    inputs : Tensor of float32, shape (N, F)
        The slot's inputs, in :func:`slot_keys` order.
    shape : tuple of int
        ``(B, C)``: batch size and number of slots.
    """

    batch: torch.Tensor
    slot: torch.Tensor
    inputs: torch.Tensor
    shape: tuple[int, int]


class SlotInputs(BaseFeaturesExtractor):
    """Gathers the valid slots of the ``interface`` observation (:class:`PackedSlots`)."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        keys = slot_keys(observation_space)
        super().__init__(observation_space, len(keys))
        self.keys = keys

    def forward(self, observations: PyTorchObs) -> PackedSlots:  # type: ignore[override]
        assert isinstance(observations, dict)
        mask = observations["mask"]
        n_obs, n_slots = mask.shape
        batch, slot = (mask > 0).nonzero(as_tuple=True)
        flat = batch * n_slots + slot  # one 1-d gather per key: faster than [batch, slot]
        inputs = torch.stack(
            [observations[k].reshape(-1).index_select(0, flat).float() for k in self.keys], dim=1
        )
        return PackedSlots(batch, slot, inputs, (n_obs, n_slots))


class SlotDistribution:
    """The categorical distribution over the valid slots, kept packed (one entry per row).

    Holds only the rows' logits, so that its cost follows the interface and not the number
    of slots: per observation a log-sum-exp over its rows, the log-probability of an action
    by a binary search in the sorted row keys, the entropy by a sum over rows. An
    observation without valid slots has entropy 0 and gives action 0 (with log-probability
    :data:`INVALID_LOGIT`), as a fully masked row would in sb3-contrib. Implements what
    MaskablePPO uses of SB3's ``Distribution``.

    Parameters
    ----------
    score : Tensor, shape (N,)
        Logit of each row.
    batch, slot : Tensor of int64, shape (N,)
        Observation and slot of each row, sorted by ``(batch, slot)``.
    shape : tuple of int
        ``(B, C)``.
    """

    def __init__(
        self, score: torch.Tensor, batch: torch.Tensor, slot: torch.Tensor, shape: tuple[int, int]
    ) -> None:
        self.batch, self.slot, self.shape = batch, slot, shape
        n_obs = shape[0]
        top = score.new_full((n_obs,), INVALID_LOGIT).scatter_reduce(
            0, batch, score.detach(), "amax"
        )
        shifted = score - top[batch]
        total = score.new_zeros(n_obs).index_add(0, batch, shifted.exp())
        #: log-probability of each row
        self.log_p = shifted - torch.log(total)[batch]
        self._key = batch * shape[1] + slot  # increasing

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """Log-probability of one action per observation, shape (B,)."""
        key = torch.arange(self.shape[0]) * self.shape[1] + actions.reshape(-1).long()
        row = torch.searchsorted(self._key, key)  # in [0, N]; row N: the padding below
        found = torch.cat([self._key, self._key.new_full((1,), -1)])[row] == key
        padded = torch.cat([self.log_p, self.log_p.new_full((1,), INVALID_LOGIT)])
        return padded[torch.where(found, row, len(self.log_p))]

    def entropy(self) -> torch.Tensor:
        """Entropy per observation, shape (B,)."""
        p_log_p = self.log_p.exp() * self.log_p
        return -p_log_p.new_zeros(self.shape[0]).index_add(0, self.batch, p_log_p)

    def _argmax(self, value: torch.Tensor) -> torch.Tensor:
        """Per observation, the slot of its row with the largest ``value`` (ties: first)."""
        n_obs, n_rows = self.shape[0], len(value)
        best = value.new_full((n_obs,), -math.inf).scatter_reduce(0, self.batch, value, "amax")
        at_best = value == best[self.batch]
        rows = torch.arange(n_rows)[at_best]
        first = torch.full((n_obs,), n_rows).scatter_reduce(0, self.batch[at_best], rows, "amin")
        return torch.cat([self.slot, self.slot.new_zeros(1)])[first]

    def mode(self) -> torch.Tensor:
        """The most likely slot of each observation (ties: the lowest slot)."""
        return self._argmax(self.log_p.detach())

    def sample(self) -> torch.Tensor:
        """One slot per observation, drawn with torch's generator (Gumbel-max)."""
        u = torch.rand_like(self.log_p).clamp_(min=torch.finfo(self.log_p.dtype).tiny)
        return self._argmax(self.log_p.detach() - torch.log(-torch.log(u)))

    def get_actions(self, deterministic: bool = False) -> torch.Tensor:
        """:meth:`mode` or :meth:`sample`."""
        return self.mode() if deterministic else self.sample()

    def logits(self) -> torch.Tensor:
        """Dense log-probabilities ``(B, C)``, :data:`INVALID_LOGIT` on invalid slots."""
        dense = self.log_p.new_full(self.shape, INVALID_LOGIT)
        return dense.index_put((self.batch, self.slot), self.log_p)


class SlotPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO policy for the ``interface`` observation: one network scores every bond.

    The valid slots of a batch are packed into rows (:class:`SlotInputs`) and go through one
    shared embedding ``F -> hidden -> hidden`` (tanh); a linear layer turns each embedding into
    the slot's logit, and the action distribution stays packed (:class:`SlotDistribution`).
    The value reads the mean and the maximum of the embeddings over the valid slots and the
    log of their number. The cost follows the interface, not the capacity: at 32 x 32 a few
    hundred rows per observation instead of 2944.

    ``hidden`` (a policy keyword) is the width of the per-slot network; ``net_arch`` and
    ``features_extractor_class`` are not used.
    """

    def __init__(self, *args: Any, hidden: int = 32, **kwargs: Any) -> None:
        self.hidden = hidden
        kwargs["features_extractor_class"] = SlotInputs
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        n_inputs, hidden = self.features_extractor.features_dim, self.hidden
        self.embed = nn.Sequential(
            nn.Linear(n_inputs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh()
        )
        self.action_net = nn.Linear(hidden, 1)
        # A linear path from the inputs to the logit, starting at zero: the extremal rule is
        # linear in the inputs (log y = log x - (eta/2) log V, both in log form), so it is
        # learnt in few gradient steps, and the embedding learns what is not linear.
        self.skip = nn.Linear(n_inputs, 1, bias=False)
        self.value_head = nn.Sequential(nn.Linear(2 * hidden + 1, hidden), nn.Tanh())
        self.value_net = nn.Linear(hidden, 1)
        if self.ortho_init:
            # Orthogonal, gain sqrt(2) but 1 for the value's output. The logits keep sqrt(2)
            # rather than SB3's 0.01: near-zero score weights pass almost no policy gradient
            # to the shared embedding (with 0.01, and no max pooling in the value, 20 000
            # steps at 16 x 16 stayed far from the extremal rule).
            for module, gain in (
                (self.embed, math.sqrt(2)),
                (self.action_net, math.sqrt(2)),
                (self.value_head, math.sqrt(2)),
                (self.value_net, 1.0),
            ):
                module.apply(partial(self.init_weights, gain=gain))
            nn.init.zeros_(self.skip.weight)
        self.optimizer = self.optimizer_class(
            self.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["hidden"] = self.hidden
        data.pop("features_extractor_class", None)
        return data

    # ------------------------------------------------------------------ the two heads
    def _latent(self, obs: PyTorchObs) -> tuple[PackedSlots, torch.Tensor]:
        packed = self.features_extractor(obs)
        return packed, self.embed(packed.inputs)

    def _values(self, packed: PackedSlots, h: torch.Tensor) -> torch.Tensor:
        n_obs = packed.shape[0]
        count = torch.bincount(packed.batch, minlength=n_obs)
        mean = h.new_zeros(n_obs, self.hidden).index_add(0, packed.batch, h)
        mean = mean / count.clamp(min=1)[:, None]
        top = self._row_max(packed.batch, count, h)
        size = torch.log1p(count.to(h.dtype))[:, None] / math.log1p(packed.shape[1])
        return self.value_net(self.value_head(torch.cat([mean, top, size], dim=1)))

    @staticmethod
    def _row_max(batch: torch.Tensor, count: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """Per observation, the maximum of its rows' embeddings, shape (B, hidden).

        The row holding each maximum is found without gradient, in a padded
        ``(B, longest, hidden)`` block (filled by one row copy, reduced by ``max``, which is
        twice as fast as ``argmax`` there), and the maxima are gathered from ``h``: the
        backward pass then scatters ``B x hidden`` values, where that of torch's
        ``scatter_reduce("amax")`` or of the block's ``amax`` costs several passes over every
        row. tanh embeddings lie in (-1, 1): -1 pads, and is the maximum of an observation with
        no valid slot.
        """
        n_obs, hidden = len(count), h.shape[1]
        if len(h) == 0:
            return h.new_full((n_obs, hidden), -1.0)
        start = torch.cumsum(count, 0) - count
        with torch.no_grad():
            longest = int(count.max())
            rank = torch.arange(len(h)) - start[batch]
            block = h.new_full((n_obs * longest, hidden), -1.0)
            block.index_copy_(0, batch * longest + rank, h.detach())
            row = block.view(n_obs, longest, hidden).max(dim=1).indices + start[:, None]
        present = (count > 0)[:, None]
        top = h.gather(0, torch.where(present, row, 0).clamp_(max=len(h) - 1))
        return torch.where(present, top, -1.0)

    def _distribution(
        self, packed: PackedSlots, h: torch.Tensor, action_masks: Any
    ) -> SlotDistribution:
        score = (self.action_net(h) + self.skip(packed.inputs)).squeeze(-1)
        if action_masks is not None:
            allowed = torch.as_tensor(action_masks, dtype=torch.bool).reshape(packed.shape)
            keep = allowed[packed.batch, packed.slot]
            packed = packed._replace(batch=packed.batch[keep], slot=packed.slot[keep])
            score = score[keep]
        return SlotDistribution(score, packed.batch, packed.slot, packed.shape)

    # ------------------------------------------------------------------ SB3's interface
    def forward(
        self, obs: PyTorchObs, deterministic: bool = False, action_masks: np.ndarray | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        packed, h = self._latent(obs)
        distribution = self._distribution(packed, h, action_masks)
        actions = distribution.get_actions(deterministic=deterministic)
        return actions, self._values(packed, h), distribution.log_prob(actions)

    def evaluate_actions(
        self, obs: PyTorchObs, actions: torch.Tensor, action_masks: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        packed, h = self._latent(obs)
        distribution = self._distribution(packed, h, action_masks)
        return self._values(packed, h), distribution.log_prob(actions), distribution.entropy()

    def get_distribution(  # type: ignore[override]  # SB3's interface, not its class
        self, obs: PyTorchObs, action_masks: np.ndarray | None = None
    ) -> SlotDistribution:
        return self._distribution(*self._latent(obs), action_masks)

    def predict_values(self, obs: PyTorchObs) -> torch.Tensor:
        return self._values(*self._latent(obs))


class SlotRolloutBuffer(MaskableDictRolloutBuffer):
    """MaskablePPO's rollout buffer, with the slots no state of the rollout used cut off.

    Before the first minibatch of an update, every per-slot array (observation keys and
    action masks) is cut after the last slot that was valid in some state of the rollout, so
    that the minibatches copy a few hundred columns instead of the observation's capacity
    (12 032 at 64 x 64). The cut slots hold no valid bond, so :class:`SlotPolicy` sees the
    same rows and the same distribution.
    """

    def get(  # type: ignore[override]
        self, batch_size: int | None = None
    ) -> Generator[MaskableDictRolloutBufferSamples, None, None]:
        if not self.generator_ready:
            used = self.action_masks.any(axis=(0, 1)) | self.observations["mask"].any(axis=(0, 1))
            width = int(np.flatnonzero(used)[-1]) + 1 if used.any() else 1
            for key, obs in self.observations.items():
                if obs.shape[-1] == self.mask_dims:
                    self.observations[key] = obs[..., :width]
            self.action_masks = self.action_masks[..., :width]
            self.mask_dims = width
        yield from super().get(batch_size)
