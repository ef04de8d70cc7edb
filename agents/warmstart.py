"""Imitation warm start: behaviour cloning of a baseline policy before PPO trains.

:func:`demonstrations` plays a baseline (``smallest_threshold``, say) on its own realizations
and keeps every ``stride``-th state with the action the baseline took there, its action mask
and the return that followed (discounted at the training ``gamma``, under the training
reward, shaping included); episode ``i`` keeps the steps ``t`` with ``t % stride == i %
stride``, so that ``stride`` episodes of a fixed sequence such as ``steps_optimum`` show
every step of it, not one in ``stride``. :func:`clone` then fits the model's policy to
those actions (cross-entropy, i.e. maximum likelihood of the demonstrated action) and its
value to those returns (squared error), with the model's own optimizer, before ``learn()``
starts; PPO then has to keep or improve the cloned policy. :func:`agreement` measures how
often the model's deterministic choice is the baseline's along the baseline's own episodes.

:class:`agents.networks.SlotPolicy` represents ``smallest_threshold`` exactly: its linear
path with weight ``-s`` on ``log_threshold`` (``s > 0``) and the network's score layer at zero
scores the weakest-threshold bond highest, so its most likely action is the baseline's choice
(``extremal``: the same on ``log_y``). For those pairs :func:`set_linear_rule` writes that
closed form (:data:`LINEAR_RULES`), and :func:`clone` fits the value only; any other baseline
or policy is cloned by cross-entropy.
``s`` (``scale``) sets how sharp the cloned policy samples: :data:`SCALE` by default. PPO
keeps a sharper closed form more closely: at 300 the regret-32 warm start, 2e4 PPO steps
with a small step, still breaks the extremal rule's bonds where at 30 it drifts (measured,
docs/agents.md).

The demonstrations are played on realizations :data:`DEMO_SEED` ``+ 100 * seed + i``,
apart from the training envs' first realizations (``seed, seed + 1, ...``) and from the
evaluation seeds of the docs and the study.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agents import checks
from agents.policies import make_policy
from qbm_env.config import QBMConfig
from qbm_env.envs.qbm import QBMEnv

#: First realization of the demonstrations (see the module docstring).
DEMO_SEED = 500_000
#: Baselines that :class:`agents.networks.SlotPolicy` represents in its linear path: the
#: input whose smallest value the baseline breaks.
LINEAR_RULES = {"smallest_threshold": "log_threshold", "extremal": "log_y"}
#: Passes over the demonstrations: the value alone after a closed form; policy and value in a
#: cross-entropy clone (30 passes over 126 states left the clone of ``steps_optimum`` on
#: QBM-Steps-32x32-v0 at 1.5 nats and 67-93 bonds; 100 passes over 504 states, 32 episodes,
#: reach 0.7 nats and break 64, the optimum, docs/agents.md).
VALUE_EPOCHS = 10
CLONE_EPOCHS = 100
#: Default sharpness of a closed form (:func:`set_linear_rule`).
SCALE = 30.0


def check_scale(spec: str | None, scale: Any) -> float:
    """``scale`` as a float > 0 for a closed-form warm start; ``ValueError`` otherwise."""
    value = checks.number("warm_start_scale", scale, 0.0, low_open=True)
    if spec not in LINEAR_RULES:
        raise ValueError(
            f"warm_start_scale={scale!r}: applies to a closed-form warm start "
            f"({sorted(LINEAR_RULES)}), not warm_start={spec!r}"
        )
    return value


def check_warm_start(spec: str | None, episodes: Any = None, scale: Any = None) -> None:
    """Refuse a warm start :func:`warm_start_model` could not play, before anything is built:
    an unknown baseline, ``episodes`` below 1 (checked even without ``spec``, as
    :func:`agents.train.train` takes it), a ``scale`` that is not a number > 0 or names no
    closed form (``None``: not given)."""
    if episodes is not None:
        checks.integer("warm_start_episodes", episodes, 1)
    if spec is not None:
        make_policy(spec)
    if scale is not None:
        check_scale(spec, scale)


def set_linear_rule(model: Any, spec: str, scale: float = SCALE) -> bool:
    """Write baseline ``spec`` into a SlotPolicy as its closed form; False if it has none.

    The linear path gets weight ``-scale`` on the baseline's input (:data:`LINEAR_RULES`),
    0 elsewhere, and the network's score layer is zeroed, so the logit of a slot is
    ``-scale`` times that input: the most likely action is the baseline's.
    """
    import torch

    from agents.networks import SlotPolicy

    policy = model.policy
    key = LINEAR_RULES.get(spec)
    if not isinstance(policy, SlotPolicy):
        return False
    keys: tuple[str, ...] = getattr(policy.features_extractor, "keys", ())
    if key not in keys:
        return False
    with torch.no_grad():
        policy.skip.weight.zero_()
        policy.skip.weight[0, keys.index(key)] = -scale
        score: Any = policy.action_net
        score.weight.zero_()
        score.bias.zero_()
    return True


def warm_start_model(
    model: Any,
    spec: str,
    config: QBMConfig,
    env_options: dict[str, Any],
    seed: int,
    episodes: int,
    gamma: float,
    scale: float | None = None,
) -> dict[str, Any]:
    """Warm start ``model`` from baseline ``spec`` (what :func:`agents.train.train` does).

    Plays ``episodes`` demonstrations on realizations ``DEMO_SEED + 100 * seed + i``, writes
    the closed form where there is one (:func:`set_linear_rule`; the value is then fitted
    alone, :data:`VALUE_EPOCHS` passes) and clones by cross-entropy otherwise
    (:data:`CLONE_EPOCHS` passes). Returns the record
    of ``training.json``: the baseline, seeds, states, method and the fit of :func:`clone`.
    """
    sharp = SCALE if scale is None else check_scale(spec, scale)
    seeds = [DEMO_SEED + 100 * seed + i for i in range(episodes)]
    demos = demonstrations(spec, config, env_options, seeds, gamma)
    closed = set_linear_rule(model, spec, sharp)
    if scale is not None and not closed:
        raise ValueError(
            f"warm_start_scale={scale!r}: the policy has no closed form of {spec!r} "
            "(a SlotPolicy has)"
        )
    record: dict[str, Any] = {"policy": spec, "seeds": seeds, "states": len(demos)}
    record["method"] = "closed form, value fitted" if closed else "cross-entropy"
    if closed:
        record["scale"] = sharp
    record.update(
        clone(
            model,
            demos,
            seed=seed,
            policy_loss=not closed,
            epochs=VALUE_EPOCHS if closed else CLONE_EPOCHS,
        )
    )
    return record


@dataclass
class Demonstrations:
    """States, actions, masks and returns of a baseline's episodes.

    Attributes
    ----------
    observations : dict of ndarray or ndarray
        Stacked observations (leading axis: the states).
    actions, masks, returns : ndarray
        The baseline's action in each state, the state's action mask, and the return that
        followed it.
    episodes : int
        Episodes played; ``steps`` their total length.
    """

    observations: Any
    actions: np.ndarray
    masks: np.ndarray
    returns: np.ndarray
    episodes: int
    steps: int

    def __len__(self) -> int:
        return len(self.actions)


def _stack(observations: list[Any]) -> Any:
    if isinstance(observations[0], dict):
        return {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    return np.stack(observations)


def demonstrations(
    spec: str,
    config: QBMConfig,
    env_options: dict[str, Any],
    seeds: list[int],
    gamma: float,
    stride: int = 4,
) -> Demonstrations:
    """The baseline ``spec`` played on ``seeds`` in envs of ``env_options``; every
    ``stride``-th state kept, from step ``i % stride`` of the ``i``-th episode on."""
    policy = make_policy(spec)
    kept_obs: list[Any] = []
    actions: list[int] = []
    masks: list[np.ndarray] = []
    returns: list[float] = []
    steps = 0
    for episode, seed in enumerate(seeds):
        phase = episode % stride
        env = QBMEnv.from_config(config, **{**env_options, "metrics": ()})
        obs, _ = env.reset(seed=seed)
        rewards: list[float] = []
        kept: list[int] = []
        t = 0
        while True:
            action = policy.act(obs, env)
            if t % stride == phase:
                kept_obs.append(obs)
                actions.append(action)
                masks.append(env.action_masks().astype(bool))
                kept.append(t)
            obs, reward, terminated, truncated, _ = env.step(action)
            rewards.append(float(reward))
            t += 1
            if terminated or truncated:
                break
        steps += t
        to_go = np.zeros(t + 1)
        for i in range(t - 1, -1, -1):
            to_go[i] = rewards[i] + gamma * to_go[i + 1]
        returns.extend(to_go[kept])
    return Demonstrations(
        observations=_stack(kept_obs),
        actions=np.array(actions, dtype=np.int64),
        masks=np.stack(masks),
        returns=np.array(returns, dtype=np.float32),
        episodes=len(seeds),
        steps=steps,
    )


def _evaluate(model: Any, obs: Any, actions: Any, masks: Any) -> tuple[Any, Any]:
    """Values and log-probabilities of ``actions`` under the model's policy."""
    from sb3_contrib import MaskablePPO

    if isinstance(model, MaskablePPO):
        values, log_prob, _ = model.policy.evaluate_actions(obs, actions, action_masks=masks)
    else:
        values, log_prob, _ = model.policy.evaluate_actions(obs, actions)
    return values.flatten(), log_prob


def _batch(demos: Demonstrations, index: np.ndarray) -> tuple[Any, Any, Any, Any]:
    import torch
    from stable_baselines3.common.utils import obs_as_tensor

    obs = demos.observations
    picked = {k: v[index] for k, v in obs.items()} if isinstance(obs, dict) else obs[index]
    return (
        obs_as_tensor(picked, torch.device("cpu")),
        torch.as_tensor(demos.actions[index]),
        torch.as_tensor(demos.masks[index]),
        torch.as_tensor(demos.returns[index]),
    )


def clone(
    model: Any,
    demos: Demonstrations,
    epochs: int = 30,
    batch_size: int = 64,
    learning_rate: float = 3e-3,
    value_coef: float = 0.5,
    seed: int = 0,
    policy_loss: bool = True,
) -> dict[str, float]:
    """Fit ``model``'s policy to the demonstrated actions and its value to their returns.

    ``policy_loss=False`` fits the value only (the policy keeps what it is, e.g. the
    closed form of :func:`set_linear_rule`).

    Adam (the model's optimizer) at ``learning_rate`` for ``epochs`` passes in minibatches of
    ``batch_size``; the model's own step size is restored afterwards. Returns the last
    epoch's mean cross-entropy and value error, and the fraction of demonstrated states
    where the model's most likely action is the demonstrated one.
    """
    import torch

    policy = model.policy
    optimizer = policy.optimizer
    saved = [group["lr"] for group in optimizer.param_groups]
    for group in optimizer.param_groups:
        group["lr"] = learning_rate
    rng = np.random.default_rng(seed)
    policy.set_training_mode(True)
    ce = mse = float("nan")
    try:
        for _ in range(epochs):
            order = rng.permutation(len(demos))
            ce_sum = mse_sum = 0.0
            for start in range(0, len(order), batch_size):
                obs, actions, masks, returns = _batch(demos, order[start : start + batch_size])
                values, log_prob = _evaluate(model, obs, actions, masks)
                ce_loss = -log_prob.mean()
                value_loss = torch.nn.functional.mse_loss(values, returns)
                loss = value_coef * value_loss + (ce_loss if policy_loss else 0.0)
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
                optimizer.step()
                n = len(actions)
                ce_sum += float(ce_loss.detach()) * n
                mse_sum += float(value_loss.detach()) * n
            ce, mse = ce_sum / len(demos), mse_sum / len(demos)
    finally:
        for group, lr in zip(optimizer.param_groups, saved, strict=True):
            group["lr"] = lr
        policy.set_training_mode(False)
    return {"cross_entropy": ce, "value_mse": mse, "agreement": _agreement(model, demos)}


def _agreement(model: Any, demos: Demonstrations) -> float:
    import torch
    from sb3_contrib import MaskablePPO

    masked = isinstance(model, MaskablePPO)
    hits = 0
    with torch.no_grad():
        for start in range(0, len(demos), 256):
            index = np.arange(start, min(start + 256, len(demos)))
            obs, actions, masks, _ = _batch(demos, index)
            if masked:
                dist = model.policy.get_distribution(obs, action_masks=masks.numpy())
            else:
                dist = model.policy.get_distribution(obs)
            chosen = dist.mode()
            hits += int((chosen.reshape(-1) == actions).sum())
    return hits / len(demos)


def agreement(
    model: Any,
    spec: str,
    config: QBMConfig,
    env_options: dict[str, Any],
    seeds: list[int],
    stride: int = 1,
) -> float:
    """Fraction of the states of ``spec``'s episodes on ``seeds`` where ``model``'s most
    likely action is ``spec``'s."""
    demos = demonstrations(spec, config, env_options, seeds, gamma=1.0, stride=stride)
    return _agreement(model, demos)
