"""Hyperparameters for RL Baselines3 Zoo (``rl_zoo3``), in the zoo's Python format.

The zoo's train script reads a module with a ``hyperparams`` dict, one entry per env id::

    python -m rl_zoo3.train --algo ppo --env QBM-v0 --gym-packages qbm_env \\
        --conf-file agents.zoo --n-timesteps 20000

(``rl_zoo3`` is not a dependency of the package: install it with ``pip install -c
constraints.txt -e ".[agents]" rl_zoo3``, so that torch stays the CPU build of the constraints
file.) The entry is the RL study's ``ppo-candidates`` agent: PPO with SB3's MLP on the
``candidates`` observation (8 loaded bonds in bond-id order) of a 32 x 32 lattice, under the
``regret`` reward, with the settings of ``qbm train`` (:func:`agents.train.make_model`,
:func:`agents.train.env_options_for`), so that a zoo run and ``qbm train --algo ppo`` train the
same learner. ``--env-kwargs`` changes any keyword of ``QBM-v0`` (``--env-kwargs width:16
height:16``). The zoo (2.9) has no MaskablePPO, so the ``interface`` agent trains with ``qbm
train`` only.

Every registered task (:mod:`qbm_env.envs.tasks`) has a PPO entry too
(``--env QBM-Steps-32x32-v0``; its lattice and reward are the task's). The hyperparameters
found by :mod:`agents.tune` are :data:`TUNED`, as keywords of :func:`agents.train.train` per
env id and algorithm; :func:`hyperparameters_for` reads them (``qbm train --env ID`` and the
RL study train with them), and the PPO ones are in the zoo's entries as well.
"""

from __future__ import annotations

from typing import Any

from agents.choices import ALGOS

#: Keywords of :func:`agents.train.train` found by :mod:`agents.tune`, per env id and
#: algorithm (docs/agents.md, "Tuned hyperparameters": the trials, the search space and the
#: validation seeds behind each entry). A pair that is not here trains with ``train()``'s
#: defaults.
TUNED: dict[str, dict[str, dict[str, Any]]] = {
    # docs/tuning/strength32_warm_shaped.json: 8 trials of 1e4 env steps, each warm-started
    # from smallest_threshold and trained on the shaped reward (the first searches,
    # strength32.json and strength32_warm.json, showed the warm start is what matters: 2.09
    # against 1.20 without it); trial 1 (a small step and clip) keeps the clone best, 2.122
    # on the validation lattices against 1.977 for the defaults (the teacher: 2.102).
    "QBM-Strength-32x32-v0": {
        "maskable_ppo": {
            "warm_start": "smallest_threshold",
            "shaping": True,
            "learning_rate": 1.8316240381848904e-4,
            "clip_range": 0.05,
            "n_epochs": 10,
            "ent_coef": 1e-4,
            "n_steps": 64,
            "gae_lambda": 1.0,
        }
    },
    # docs/tuning/regret32.json: 8 trials of 1e4 env steps from scratch; trial 6 (a larger
    # step and clip, 3 passes, gae_lambda 0.9) -3.455 on the validation lattices against
    # -9.768 for the defaults (the extremal rule: 0)
    "QBM-Regret-32x32-v0": {
        "maskable_ppo": {
            "learning_rate": 0.001663836705688093,
            "clip_range": 0.3,
            "n_epochs": 3,
            "ent_coef": 1e-4,
            "n_steps": 64,
            "gae_lambda": 0.9,
        }
    },
    # docs/tuning/strength64.json: 3 trials of 1e4 env steps at the study's settings (warm
    # start from smallest_threshold, shaped reward); trial 2 (a large step, small clip,
    # 4x longer rollouts) 1.978 on 3 validation lattices against 1.851 for the defaults
    # (the teacher: 1.881)
    "QBM-Strength-64x64-v0": {
        "maskable_ppo": {
            "warm_start": "smallest_threshold",
            "shaping": True,
            "learning_rate": 0.0017857890669823377,
            "clip_range": 0.05,
            "n_epochs": 5,
            "ent_coef": 1e-3,
            "n_steps": 256,
            "gae_lambda": 0.98,
        }
    },
    # docs/tuning/steps64.json: 3 trials of 1e4 env steps, each warm-started from 32
    # episodes of steps_optimum; trial 1 (a small step and clip, 10 passes, gae_lambda 1)
    # -127.4 on the validation lattices against -138.4 for the defaults (the optimum: -127)
    "QBM-Steps-64x64-v0": {
        "maskable_ppo": {
            "warm_start": "steps_optimum",
            "warm_start_episodes": 32,
            "learning_rate": 1.8316240381848904e-4,
            "clip_range": 0.05,
            "n_epochs": 10,
            "ent_coef": 1e-4,
            "n_steps": 64,
            "gae_lambda": 1.0,
        }
    },
    # docs/tuning/steps32.json: 12 trials of 2e4 env steps; the defaults (trial 0, -70.0 on
    # the validation lattices) beat every searched trial (the next best -71.0), so
    # QBM-Steps-32x32-v0 trains with train()'s defaults and has no entry.
}

#: The keys of a :func:`agents.train.train` entry that the zoo's PPO reads under the same name.
ZOO_KEYS = (
    "n_envs",
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
)


def hyperparameters_for(env_id: str, algo: str) -> dict[str, Any]:
    """The tuned :func:`agents.train.train` keywords for ``env_id`` and ``algo`` (a copy);
    ``{}`` where none were tuned (``train()``'s defaults then apply).

    Raises ``ValueError`` for an algorithm or env id the package does not know.
    """
    from qbm_env.envs import ENV_ID
    from qbm_env.envs.tasks import TASKS_BY_ID

    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: must be one of {list(ALGOS)}")
    if env_id != ENV_ID and env_id not in TASKS_BY_ID:
        raise ValueError(f"env_id={env_id!r}: must be one of {[ENV_ID, *TASKS_BY_ID]}")
    return dict(TUNED.get(env_id, {}).get(algo, {}))


def _entry(env_kwargs: dict[str, Any], tuned: dict[str, Any]) -> dict[str, Any]:
    """A zoo PPO entry: ``qbm train --algo ppo``'s defaults, updated by ``tuned``."""
    entry: dict[str, Any] = dict(
        policy="MlpPolicy",
        n_envs=4,
        n_timesteps=100_000,
        n_steps=64,
        batch_size=64,
        n_epochs=5,
        learning_rate=6e-4,
        gamma=1.0,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        normalize=False,
        env_kwargs=env_kwargs,
    )
    entry.update({k: v for k, v in tuned.items() if k in ZOO_KEYS})
    return entry


def _task_ids() -> tuple[str, ...]:
    from qbm_env.envs.tasks import TASKS

    return tuple(t.id for t in TASKS)


#: ``qbm train --algo ppo``'s defaults (or the tuned values of :data:`TUNED`), in the zoo's
#: keys (``n_envs``, ``n_timesteps``, ``normalize`` and ``env_kwargs`` are the zoo's own).
hyperparams: dict[str, dict[str, Any]] = {
    "QBM-v0": _entry(
        dict(width=32, height=32, observation="candidates", k=8, reward="regret", metrics=()),
        {},
    ),
    **{
        env_id: _entry(
            dict(observation="candidates", k=8, metrics=()),
            TUNED.get(env_id, {}).get("ppo", {}),
        )
        for env_id in _task_ids()
    },
}
