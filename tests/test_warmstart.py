"""The imitation warm start (agents.warmstart) and the objective table (agents.objective)."""

import json
import math

import numpy as np
import pytest

from agents.objective import discounted, markdown, objective_rows
from agents.policies import make_policy
from agents.train import train
from qbm_env import QBMConfig
from qbm_env.envs.qbm import QBMEnv

TINY = QBMConfig(width=8, height=8)


class Deterministic:
    """The most likely action of a MaskablePPO model in memory (as ``sb3:PATH`` plays it)."""

    def __init__(self, model):
        self.model = model

    def act(self, obs, env):
        action, _ = self.model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        return int(action)


def bonds_broken(policy, config, seed):
    env = QBMEnv.from_config(config, metrics=())
    obs, _ = env.reset(seed=seed)
    policy = make_policy(policy) if isinstance(policy, str) else policy
    while True:
        obs, _, terminated, truncated, _ = env.step(policy.act(obs, env))
        if terminated or truncated:
            return list(env.sim.order)


@pytest.mark.parametrize("baseline", ["smallest_threshold", "extremal"])
def test_warm_started_slot_policy_breaks_the_baselines_bonds(baseline):
    """The closed form on a SlotPolicy: the deterministic warm-started model is the baseline,
    bond for bond, on realizations it was never shown."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.train import env_options_for, make_model
    from agents.warmstart import warm_start_model

    options = env_options_for("maskable_ppo", None, "strength", None, 8)
    venv = DummyVecEnv([lambda: QBMEnv.from_config(TINY, **options)])
    model, _, _ = make_model(venv, "interface", seed=0, n_steps=16, batch_size=16)
    warm = warm_start_model(model, baseline, TINY, options, 0, 1, 1.0)
    assert warm["policy"] == baseline and warm["method"] == "closed form, value fitted"
    assert warm["agreement"] == 1.0 and warm["states"] > 0 and math.isfinite(warm["value_mse"])
    for seed in (3, 11, 12345):
        assert bonds_broken(Deterministic(model), TINY, seed) == bonds_broken(baseline, TINY, seed)


def test_train_records_the_warm_start(tmp_path):
    train(
        TINY,
        tmp_path / "run",
        timesteps=16,
        n_steps=16,
        batch_size=16,
        n_envs=1,
        reward="strength",
        warm_start="smallest_threshold",
        warm_start_episodes=1,
    )
    warm = json.loads((tmp_path / "run" / "training.json").read_text())["warm_start"]
    assert warm["policy"] == "smallest_threshold" and warm["seeds"] == [500_000]
    assert warm["agreement"] == 1.0


def test_a_closed_form_at_another_scale_is_as_sharp_as_asked(tmp_path):
    """``warm_start_scale`` sets the closed form's logits (``-scale`` times the rule's
    input), recorded in training.json; the deterministic choice stays the baseline's."""
    import torch
    from sb3_contrib import MaskablePPO

    kwargs = {"timesteps": 16, "n_steps": 16, "batch_size": 16, "n_envs": 1, "reward": "regret"}
    path = train(TINY, tmp_path / "run", warm_start="extremal", warm_start_scale=300, **kwargs)
    warm = json.loads((tmp_path / "run" / "training.json").read_text())["warm_start"]
    assert warm["scale"] == 300.0 and warm["method"] == "closed form, value fitted"
    default = train(
        TINY, tmp_path / "default", warm_start="extremal", learning_rate=1e-12, **kwargs
    )
    assert (
        json.loads((tmp_path / "default" / "training.json").read_text())["warm_start"]["scale"]
        == 30.0
    )
    policy = MaskablePPO.load(default).policy
    keys = policy.features_extractor.keys
    weight = policy.skip.weight.detach()[0]
    # a learning rate of 1e-12 leaves the closed form as written
    assert torch.allclose(weight[keys.index("log_y")], torch.tensor(-30.0), atol=1e-6)
    assert MaskablePPO.load(path).policy.skip.weight.detach()[0, keys.index("log_y")] < -299


def test_cross_entropy_clone_moves_the_policy_towards_the_baseline(tmp_path):
    """A baseline without a closed form is cloned by cross-entropy: the fit agrees with it on
    more demonstrated states than the untrained policy does."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.train import env_options_for, make_model
    from agents.warmstart import _agreement, clone, demonstrations

    options = env_options_for("maskable_ppo", None, "strength", None, 8)
    venv = DummyVecEnv([lambda: QBMEnv.from_config(TINY, **options)])
    torch.manual_seed(0)
    model, _, _ = make_model(venv, "interface", seed=0, n_steps=16, batch_size=16)
    demos = demonstrations("largest_field", TINY, options, [7, 8], gamma=1.0, stride=1)
    before = _agreement(model, demos)
    fit = clone(model, demos, epochs=60, seed=0)
    assert fit["agreement"] > max(before, 0.5)
    assert fit["cross_entropy"] < math.log(demos.masks.sum(axis=1).mean())


def test_demonstrations_of_a_fixed_sequence_cover_every_step_across_episodes():
    """``stride`` episodes of ``steps_optimum`` (the same bonds on every realization) show
    every bond of its sequence: episode ``i`` keeps the steps ``t % stride == i % stride``."""
    from agents.planning import steps_optimum
    from agents.train import env_options_for
    from agents.warmstart import demonstrations

    options = env_options_for("maskable_ppo", None, "steps", None, 8)
    demos = demonstrations("steps_optimum", TINY, options, [4, 5, 6], gamma=1.0, stride=3)
    shown = {int(demos.observations["bond_id"][i, a]) for i, a in enumerate(demos.actions)}
    order = steps_optimum(TINY).order
    # the seed bond is broken by reset, every later bond by one action
    assert shown == set(order[1:]) and len(demos) == len(order) - 1


def test_demonstrations_keep_every_stride_th_state_with_its_return_to_go():
    from agents.train import env_options_for
    from agents.warmstart import demonstrations

    options = env_options_for("maskable_ppo", None, "steps", None, 8)
    full = demonstrations("extremal", TINY, options, [4], gamma=0.9, stride=1)
    kept = demonstrations("extremal", TINY, options, [4], gamma=0.9, stride=3)
    assert full.steps == kept.steps == len(full) and full.episodes == 1
    np.testing.assert_array_equal(kept.actions, full.actions[::3])
    np.testing.assert_allclose(kept.returns, full.returns[::3])
    # the steps reward is -1 a step: the return to go is -(1 - 0.9^n) / (1 - 0.9)
    n = full.steps - np.arange(full.steps)
    np.testing.assert_allclose(full.returns, -(1 - 0.9**n) / 0.1, rtol=1e-5)
    assert all(full.masks[i, a] for i, a in enumerate(full.actions))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"warm_start": "nope"}, "policy 'nope': must be one of"),
        ({"warm_start": "extremal", "warm_start_episodes": 0}, "warm_start_episodes=0"),
        ({"warm_start": "extremal", "warm_start_episodes": True}, "warm_start_episodes=True"),
        ({"warm_start": "extremal", "warm_start_scale": 0}, "warm_start_scale=0: must be"),
        ({"warm_start": "extremal", "warm_start_scale": True}, "warm_start_scale=True"),
        ({"warm_start": "steps_optimum", "warm_start_scale": 300}, "closed-form warm start"),
        ({"warm_start_scale": 300}, "not warm_start=None"),
    ],
)
def test_train_rejects_a_bad_warm_start_before_building_anything(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        train(TINY, tmp_path / "run", timesteps=64, **options)
    assert not (tmp_path / "run").exists()


def test_train_command_warm_starts(tmp_path, capsys):
    from qbm_env.cli import main as qbm

    run = tmp_path / "w"
    common = ["train", "--width", "8", "--height", "8", "--run-dir", str(run), "--no-eval"]
    small = ["--timesteps", "8", "--n-steps", "8", "--batch-size", "8", "--n-envs", "1"]
    argv = [*common, *small, "--warm-start", "smallest_threshold", "--warm-start-episodes", "1"]
    assert qbm(argv) == 0
    warm = json.loads((run / "training.json").read_text())["warm_start"]
    assert warm["policy"] == "smallest_threshold" and warm["seeds"] == [500_000]
    assert warm["scale"] == 30.0
    assert qbm([*argv, "--warm-start-scale", "100"]) == 0
    assert json.loads((run / "training.json").read_text())["warm_start"]["scale"] == 100.0
    assert qbm([*common, *small, "--warm-start", "bogus"]) == 2
    assert "policy 'bogus'" in capsys.readouterr().err
    assert qbm([*common, *small, "--warm-start-scale", "100"]) == 2
    assert "warm_start_scale=100.0: applies to a closed-form" in capsys.readouterr().err
    assert qbm([*common, *small]) == 0
    assert json.loads((run / "training.json").read_text())["warm_start"] is None


def test_discounted_return():
    r = np.array([1.0, 0.0, 2.0])
    assert discounted(r, 1.0) == 3.0
    assert discounted(r, 0.5) == pytest.approx(1.5)


def test_objective_rows_read_every_reward_from_one_episode():
    """The table's undiscounted returns are those of episodes played under each reward."""
    rows = objective_rows(
        ["extremal", "smallest_threshold"], TINY, [2, 3], ("steps", "strength"), (0.9, 1.0)
    )
    assert len(rows) == 2 * 2 * 2 * 2
    for row in rows:
        if row["gamma"] != 1.0:
            continue
        env = QBMEnv.from_config(TINY, reward=row["reward"], metrics=())
        obs, _ = env.reset(seed=row["seed"])
        policy, total = make_policy(row["policy"]), 0.0
        while True:
            obs, r, terminated, truncated, _ = env.step(policy.act(obs, env))
            total += r
            if terminated or truncated:
                break
        assert row["return"] == pytest.approx(total, abs=1e-9)
        if row["reward"] == "steps":
            assert row["return"] == -row["n_steps"]
        assert 0 < row["last_record"] <= row["n_steps"]
    text = markdown(rows)
    assert "reward `strength`" in text and "gamma = 0.9" in text and "(1)" in text
    with pytest.raises(ValueError, match="gamma=0"):
        objective_rows(["extremal"], TINY, [2], ("steps",), (0,))
