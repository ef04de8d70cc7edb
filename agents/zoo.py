"""Hyperparameters for RL Baselines3 Zoo (``rl_zoo3``), in the zoo's Python format.

The zoo's train script reads a module with a ``hyperparams`` dict, one entry per env id::

    python -m rl_zoo3.train --algo ppo_mask --env QBM-v0 --gym-packages qbm_env \\
        --conf-file agents.zoo --env-kwargs width:32 height:32 --n-timesteps 20000

(``rl_zoo3`` is not a dependency of the package: ``pip install rl_zoo3``.) The entry is
MaskablePPO (the zoo's ``ppo_mask``) with :class:`agents.networks.SlotPolicy` and its
rollout buffer on the env's default ``interface`` observation, with the settings of
``qbm train`` (:func:`agents.train.make_model`), so that a zoo run and ``qbm train`` train the
same learner; the env options come from ``--env-kwargs`` (any keyword of ``QBM-v0``).
"""

from __future__ import annotations

from typing import Any

from agents.networks import SlotPolicy, SlotRolloutBuffer

#: ``qbm train``'s defaults, in the zoo's keys (``n_envs``, ``n_timesteps`` are the zoo's own).
hyperparams: dict[str, dict[str, Any]] = {
    "QBM-v0": dict(
        policy=SlotPolicy,
        rollout_buffer_class=SlotRolloutBuffer,
        n_envs=4,
        n_timesteps=100_000,
        n_steps=64,
        batch_size=64,
        n_epochs=5,
        learning_rate=6e-4,
        gamma=0.99,
        ent_coef=0.0,
        normalize=False,
    )
}
