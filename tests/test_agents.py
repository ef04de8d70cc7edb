"""Baseline policies, the comparison table, training and the env benchmark (agents/)."""

import csv
import json
import re

import numpy as np
import pytest

from agents.compare import compare, main, mean_se, parse_seeds, summarise
from agents.policies import (
    ExtremalPolicy,
    LargestFieldPolicy,
    RandomPolicy,
    SmallestThresholdPolicy,
    ThermalPolicy,
    make_policy,
)
from agents.train import evaluate, train
from qbm_env import QBMConfig, Simulation
from qbm_env.envs.qbm import QBMEnv

SMALL = QBMConfig(width=16, height=16)


def episode(policy, seed, config=SMALL, **options):
    env = QBMEnv.from_config(config, **options)
    obs, _ = env.reset(seed=seed)
    while True:
        action = policy.act(obs, env)
        assert env.action_masks()[action], "a baseline chose an invalid action"
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return env, info


@pytest.mark.parametrize("kind", ["interface", "candidates", "image"])
def test_extremal_policy_reproduces_qbm_run(kind):
    env, _ = episode(ExtremalPolicy(), 4, observation=kind)
    assert env.sim.order == Simulation(SMALL, seed=4).run().order


def test_smallest_threshold_is_invasion_percolation():
    config = SMALL.replace(eta=0.0)
    env, _ = episode(SmallestThresholdPolicy(), 2, config)
    assert env.sim.order == Simulation(config, seed=2).run().order


def test_thermal_policy_tends_to_extremal_and_samples_exp_minus_log_y():
    env, _ = episode(ThermalPolicy(1e-9), 5)
    assert env.sim.order == Simulation(SMALL, seed=5).run().order
    env = QBMEnv.from_config(SMALL)
    env.reset(seed=5)
    policy = ThermalPolicy(0.7, rng=np.random.default_rng(0))
    actions, p = policy.probabilities(env)
    logy = env.action_candidates().log_y
    np.testing.assert_allclose(p, np.exp(-logy / 0.7) / np.exp(-logy / 0.7).sum(), rtol=1e-12)
    draws = np.array([policy.act(None, env) for _ in range(4000)])
    freq = np.array([(draws == a).mean() for a in actions])
    assert np.abs(freq - p).max() < 0.05
    with pytest.raises(ValueError, match="temperature"):
        ThermalPolicy(0.0)


def test_largest_field_breaks_the_most_loaded_bond():
    env = QBMEnv.from_config(SMALL)
    env.reset(seed=0)
    action = LargestFieldPolicy().act(None, env)
    bonds = env.sim.interface
    V = env.sim.bond_energy(bonds)
    _, _, _, _, info = env.step(action)
    assert info["bond"] == bonds[np.argmax(V)]


@pytest.mark.parametrize("spec", ["random", "largest_field", "smallest_threshold", "thermal:0.3"])
def test_baselines_reach_breakdown_reproducibly(spec):
    a, info = episode(make_policy(spec), 1)
    b, _ = episode(make_policy(spec), 1)
    assert a.sim.order == b.sim.order
    assert info["stop_reason"] == "disconnected"


def test_random_policy_uses_the_generator_passed_in():
    a, _ = episode(RandomPolicy(np.random.default_rng(1)), 0)
    b, _ = episode(RandomPolicy(np.random.default_rng(2)), 0)
    assert a.sim.order != b.sim.order


def test_make_policy_rejects_unknown_names():
    with pytest.raises(ValueError, match="smallest_threshold"):
        make_policy("greedy")
    with pytest.raises(ValueError, match="thermal"):
        make_policy("thermal:hot")


def test_seeds_and_statistics():
    assert parse_seeds("0-3,7") == [0, 1, 2, 3, 7]
    m, se, n = mean_se([1.0, 2.0, 3.0, None, float("nan")])
    assert (m, n) == (2.0, 3) and se == pytest.approx(1.0 / np.sqrt(3))


def test_compare_command_writes_tables_and_figure(tmp_path, capsys):
    out = tmp_path / "cmp"
    code = main(
        ["--policies", "extremal", "thermal:0.5", "--seeds", "0-1", "--width", "16",
         "--height", "16", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "| extremal | 2 |" in printed and "bonds to breakdown" in printed
    for name in ("compare.md", "compare.csv", "episodes.csv", "cracks.png"):
        assert (out / name).stat().st_size > 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert sorted((json.loads(x)["policy"], json.loads(x)["seed"]) for x in lines) == [
        ("extremal", 0), ("extremal", 1), ("thermal:0.5", 0), ("thermal:0.5", 1)
    ]  # fmt: skip
    with open(out / "compare.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["policy"] for r in rows] == ["extremal", "thermal:0.5"]
    ref = [Simulation(SMALL, seed=s).run().n_broken for s in (0, 1)]
    assert float(rows[0]["n_broken"]) == pytest.approx(np.mean(ref))
    assert float(rows[0]["return"]) == 0.0
    assert 1.0 < float(rows[0]["D_f"]) < 2.0
    bad = ["--policies", "nobody", "--width", "16", "--height", "16", "--out", str(tmp_path / "x")]
    assert main(bad) == 2


def test_compare_in_worker_processes_gives_the_same_records():
    one = compare(["extremal", "random"], SMALL, [3], jobs=1)
    two = compare(["extremal", "random"], SMALL, [3], jobs=2)
    assert [r["broken"] for r in one] == [r["broken"] for r in two]
    rows = summarise(one)
    assert [r["policy"] for r in rows] == ["extremal", "random"]


@pytest.mark.slow
def test_train_maskable_ppo_then_evaluate(tmp_path):
    run = tmp_path / "mppo"
    path = train(SMALL, run, algo="maskable_ppo", timesteps=256, n_steps=64, batch_size=64)
    assert path.exists()
    assert sorted(p.name for p in (run / "checkpoints").iterdir())
    assert (run / "progress.csv").stat().st_size > 0
    assert list((run / "monitor").glob("*.monitor.csv"))
    meta = json.loads((run / "env_options.json").read_text())
    assert meta["algo"] == "maskable_ppo" and meta["env_options"]["observation"] == "interface"
    assert meta["policy"] == "slots"
    rows = evaluate(path, SMALL, [1000], baselines=("extremal",), figure=False)
    names = [r["policy"] for r in rows]
    assert names == ["extremal", "maskable_ppo:interface:slots"]
    assert rows[1]["n_broken"] >= 1 and rows[1]["return"] <= 0.0
    assert "maskable_ppo:interface:slots" in (run / "eval" / "compare.md").read_text()
    # the saved policy only ever takes valid actions
    policy = make_policy(f"sb3:{path}")
    episode(policy, 1001, **policy.env_options)


@pytest.mark.slow
def test_train_plain_ppo_on_the_compact_kind(tmp_path):
    run = tmp_path / "ppo"
    path = train(SMALL, run, algo="ppo", timesteps=128, n_steps=32, batch_size=32, k=4)
    meta = json.loads((run / "env_options.json").read_text())
    assert meta["env_options"] == {
        "observation": "candidates",
        "reward": "regret",
        "metrics": [],
        "k": 4,
    }
    rows = evaluate(path, SMALL, [1000], baselines=(), figure=False)
    assert rows[0]["policy"] == "ppo:candidates"


@pytest.mark.slow
def test_train_maskable_ppo_on_the_image_kind(tmp_path):
    config = QBMConfig(width=12, height=12)
    path = train(config, tmp_path, observation="image", timesteps=64, n_steps=16, batch_size=16)
    policy = make_policy(f"sb3:{path}")
    assert policy.env_options == {"observation": "image"}
    episode(policy, 0, config, **policy.env_options)


@pytest.mark.slow
def test_train_maskable_ppo_with_the_flat_mlp_policy(tmp_path):
    path = train(SMALL, tmp_path, policy="mlp", timesteps=64, n_steps=16, batch_size=16)
    policy = make_policy(f"sb3:{path}")
    assert policy.name == "maskable_ppo:interface:mlp"
    episode(policy, 0, **policy.env_options)


def test_slot_policy_scores_a_bond_by_its_features_not_its_slot():
    """Permuting the slots of an observation permutes the action logits the same way."""
    import torch
    from sb3_contrib import MaskablePPO

    from agents.networks import SlotPolicy
    from qbm_env.envs.qbm import QBMEnv

    env = QBMEnv.from_config(SMALL)
    model = MaskablePPO(SlotPolicy, env, n_steps=32, batch_size=16, seed=0, device="cpu")
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(env.extremal_action())
    perm = np.random.default_rng(0).permutation(env.observation_kind.n_actions)

    def logits(o):
        tensor, _ = model.policy.obs_to_tensor(o)
        with torch.no_grad():
            return model.policy.get_distribution(tensor).logits()[0].numpy()

    shuffled = {k: v[perm] for k, v in obs.items()}
    np.testing.assert_allclose(logits(shuffled), logits(obs)[perm], rtol=1e-5, atol=1e-6)
    assert np.ptp(logits(obs)[obs["mask"].astype(bool)]) > 0  # it does tell bonds apart


def test_train_rejects_unknown_algorithms_and_small_images(tmp_path):
    with pytest.raises(ValueError, match="maskable_ppo"):
        train(SMALL, tmp_path, algo="dqn")
    with pytest.raises(ValueError, match="slots"):
        train(SMALL, tmp_path, algo="ppo", policy="slots")
    with pytest.raises(ValueError, match="12"):
        train(QBMConfig(width=8, height=8), tmp_path, observation="image")


# --------------------------------------------------------------------------- fast SlotPolicy
def _slot_model(config=SMALL):
    from sb3_contrib import MaskablePPO

    from agents.networks import SlotPolicy

    env = QBMEnv.from_config(config)
    return env, MaskablePPO(SlotPolicy, env, n_steps=32, batch_size=16, seed=0, device="cpu")


def test_slot_distribution_is_the_masked_categorical_of_its_rows():
    """Log-probabilities, entropy, mode and samples of the packed distribution equal those
    of a dense categorical whose invalid slots are masked out."""
    import torch
    from torch.distributions import Categorical

    from agents.networks import SlotDistribution

    gen = torch.Generator().manual_seed(0)
    valid = torch.rand(4, 9, generator=gen) < 0.5
    valid[:, 4] = True
    batch, slot = valid.nonzero(as_tuple=True)
    score = torch.randn(len(batch), generator=gen, requires_grad=True)
    dist = SlotDistribution(score, batch, slot, (4, 9))
    dense = Categorical(logits=torch.full((4, 9), -1e8).index_put((batch, slot), score))
    actions = torch.tensor([4, int(slot[batch == 1][0]), 4, int(slot[batch == 3][-1])])
    torch.testing.assert_close(dist.log_prob(actions), dense.log_prob(actions))
    torch.testing.assert_close(dist.entropy(), dense.entropy())
    torch.testing.assert_close(dist.mode(), dense.probs.argmax(1))
    torch.testing.assert_close(dist.logits().exp(), dense.probs)
    assert dist.log_prob(torch.tensor([4, 4, 4, 4])).isfinite().all()
    invalid = int((~valid[0]).nonzero()[0])
    assert dist.log_prob(torch.tensor([invalid, 4, 4, 4]))[0] < -1e7
    torch.manual_seed(1)
    draws = torch.stack([dist.sample() for _ in range(4000)])
    assert valid[torch.arange(4), draws].all()  # samples only valid slots
    freq = torch.stack([(draws == a).float().mean(0) for a in range(9)], dim=1)
    assert (freq - dense.probs).abs().max() < 0.05
    dist.log_prob(actions).sum().backward()
    assert score.grad is not None and score.grad.abs().sum() > 0


def test_slot_policy_runs_its_network_on_the_valid_slots_only():
    """Only the valid slots are scored: what the other slots hold changes nothing."""
    import torch

    env, model = _slot_model()
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(env.extremal_action())
    seen = []
    hook = model.policy.embed.register_forward_hook(lambda m, x, y: seen.append(len(x[0])))
    noisy = {k: v.copy() for k, v in obs.items()}
    invalid = ~obs["mask"].astype(bool)
    for key in ("log_energy", "log_y", "x"):
        noisy[key][invalid] = np.random.default_rng(0).normal(size=invalid.sum())
    out = []
    for o in (obs, noisy):
        tensor, _ = model.policy.obs_to_tensor(o)
        with torch.no_grad():
            out.append(
                (
                    model.policy.get_distribution(tensor).logits(),
                    model.policy.predict_values(tensor),
                )
            )
    hook.remove()
    assert seen == [int(obs["mask"].sum())] * 4
    torch.testing.assert_close(out[0], out[1])
    action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
    assert env.action_masks()[int(action)]


def test_saved_model_loads_from_a_folder_outside_the_repository(tmp_path):
    """``agents`` is installed with the package: a saved SlotPolicy loads wherever it runs."""
    import subprocess
    import sys

    env, model = _slot_model()
    model.save(tmp_path / "model.zip")
    obs, _ = env.reset(seed=0)
    expected, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
    script = (
        "import importlib.metadata as md, sys\n"
        "assert md.packages_distributions()['agents'] == ['qbm_env'], 'agents not installed'\n"
        "from sb3_contrib import MaskablePPO\n"
        "from qbm_env import QBMConfig\n"
        "from qbm_env.envs.qbm import QBMEnv\n"
        "model = MaskablePPO.load('model.zip', device='cpu')\n"
        "env = QBMEnv.from_config(QBMConfig(width=16, height=16))\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(int(model.predict(obs, action_masks=env.action_masks(), deterministic=True)[0]))\n"
    )
    clean = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, env=clean, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.strip()) == int(expected)


@pytest.mark.slow
def test_train_and_evaluate_console_commands(tmp_path, capsys):
    import sys

    from qbm_env.cli import main as qbm

    run = tmp_path / "run"
    argv = ["train", "--width", "8", "--height", "8", "--timesteps", "64", "--n-steps", "16"]
    assert qbm([*argv, "--batch-size", "32", "--run-dir", str(run), "--no-eval"]) == 0
    assert (run / "model.zip").is_file()
    out = tmp_path / "eval"
    argv = ["evaluate", str(run / "model.zip"), "--seeds", "3", "--baselines", "extremal"]
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(sys.modules, "matplotlib", None)  # the figure is skipped, with a note
        assert qbm([*argv, "--out", str(out)]) == 0
    printed, note = capsys.readouterr()
    assert "| extremal | 1 |" in printed and "| maskable_ppo:interface:slots | 1 |" in printed
    assert (out / "compare.csv").is_file() and not (out / "cracks.png").exists()
    assert "no cracks.png" in note and "qbm_env[plot]" in note
    assert qbm(["evaluate", str(tmp_path / "nothing.zip")]) == 2
    assert "no model file" in capsys.readouterr().err


def test_missing_torch_is_a_one_line_message_naming_the_extra(tmp_path, monkeypatch, capsys):
    import sys

    from agents.train import main as train_main
    from qbm_env.cli import main as qbm

    monkeypatch.setitem(sys.modules, "torch", None)  # import torch now fails
    assert train_main(["--width", "8", "--height", "8", "--run-dir", str(tmp_path)]) == 2
    assert qbm(["train", "--width", "8", "--height", "8", "--run-dir", str(tmp_path)]) == 2
    assert qbm(["bench", "train", "--sizes", "8", "--steps", "16"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and all("torch" in x and "qbm_env[agents]" in x for x in lines)


def test_bench_train_prints_one_row_per_size(capsys):
    from qbm_env.cli import main as qbm

    argv = ["bench", "train", "--sizes", "6", "8", "--steps", "128", "--n-steps", "16"]
    assert qbm([*argv, "--n-envs", "2", "--batch-size", "32", "--n-epochs", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "cores" in lines[0] and "cpu clock" in lines[0]
    assert lines[1].startswith("| lattice | steps | env, random actions")
    rows = [line.split("|")[1:-1] for line in lines[3:-1]]
    assert [r[0].strip() for r in rows] == ["6x6", "8x8"]
    assert lines[-1].startswith("load average (1 min): ") and ", peak " in lines[-1]
    assert all(float(x) > 0 for r in rows for x in r[2:])


def test_row_max_is_scatter_max_with_its_gradient():
    import torch

    from agents.networks import SlotPolicy

    count = torch.tensor([3, 0, 5, 1])
    batch = torch.repeat_interleave(torch.arange(4), count)
    h = torch.tanh(torch.randn(len(batch), 6, generator=torch.Generator().manual_seed(0)))
    h.requires_grad_()
    top = SlotPolicy._row_max(batch, count, h)
    ref = torch.full((4, 6), -1.0).scatter_reduce(0, batch[:, None].expand(-1, 6), h, "amax")
    torch.testing.assert_close(top, ref)
    weight = torch.randn(4, 6, generator=torch.Generator().manual_seed(1))
    (grad,) = torch.autograd.grad((top * weight).sum(), h)
    (expected,) = torch.autograd.grad((ref * weight).sum(), h)
    torch.testing.assert_close(grad, expected)


def test_slot_rollout_buffer_keeps_only_the_slots_the_rollout_used():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.networks import SlotRolloutBuffer
    from agents.train import make_model

    venv = DummyVecEnv([lambda: QBMEnv.from_config(QBMConfig(width=8, height=8))] * 2)
    model, policy, _ = make_model(venv, "interface", n_steps=16, batch_size=16, n_epochs=1)
    assert policy == "slots" and isinstance(model.rollout_buffer, SlotRolloutBuffer)
    model.learn(32)
    buffer = model.rollout_buffer
    used = int(buffer.observations["mask"].any(axis=0).nonzero()[0].max()) + 1
    assert buffer.mask_dims == used < venv.action_space.n
    assert all(v.shape == (32, used) for v in buffer.observations.values())
    assert buffer.action_masks.shape == (32, used)


def test_observed_masks_are_the_envs_action_masks_across_episode_ends():
    """ObservedMasks answers action_masks from the observations, identical to asking the envs."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.vec import ObservedMasks

    config = QBMConfig(width=6, height=6)
    inner = DummyVecEnv([lambda: QBMEnv.from_config(config, metrics=())] * 2)
    venv = ObservedMasks(inner)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(300):
        masks = np.stack(venv.env_method("action_masks"))
        np.testing.assert_array_equal(masks, np.stack(inner.env_method("action_masks")))
        assert masks.any(axis=1).all()
        np.testing.assert_array_equal(venv.env_method("action_masks", indices=[1])[0], masks[1])
        _, _, dones, _ = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
        episodes += int(dones.sum())
    assert episodes >= 2
    assert venv.env_method("extremal_action") == inner.env_method("extremal_action")


def test_update_threads_uses_one_thread_in_rollouts_and_n_in_updates():
    import torch

    from agents.vec import UpdateThreads

    before = torch.get_num_threads()
    try:
        callback = UpdateThreads(2)
        callback.on_rollout_start()
        assert torch.get_num_threads() == 1
        callback.on_rollout_end()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_slot_policy_skip_path_alone_gives_the_extremal_rule():
    """With the embedding's logit at zero, a weight -1 on log_y makes the mode the extremal bond."""
    import torch
    from sb3_contrib import MaskablePPO

    from agents.networks import SlotPolicy

    env = QBMEnv.from_config(SMALL)
    model = MaskablePPO(SlotPolicy, env, n_steps=32, batch_size=16, seed=0, device="cpu")
    policy = model.policy
    assert not policy.skip.weight.any()  # the linear path starts at zero
    keys = policy.features_extractor.keys
    with torch.no_grad():
        policy.action_net.weight.zero_()
        policy.action_net.bias.zero_()
        policy.skip.weight[0, keys.index("log_y")] = -1.0
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        assert int(action) == env.extremal_action()
        obs, *_ = env.step(int(action))


def test_bench_train_subprocess_envs_need_the_wall_clock(capsys):
    from qbm_env.cli import main as qbm

    assert qbm(["bench", "train", "--sizes", "6", "--vec", "subproc"]) == 2
    assert "clock='wall'" in capsys.readouterr().err


def test_zoo_hyperparameters_are_qbm_trains_and_build_a_learner():
    """agents.zoo (rl_zoo3's Python format) holds qbm train --algo ppo's settings and builds PPO.

    Built the way the zoo's train script does (it pops its own keys and makes the vector env
    with ``env_kwargs``); the zoo itself is not a dependency.
    """
    import inspect

    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    import qbm_env  # noqa: F401  (registers QBM-v0, as --gym-packages qbm_env does)
    from agents.train import env_options_for, make_model
    from agents.train import train as train_fn
    from agents.zoo import hyperparams

    entry = dict(hyperparams["QBM-v0"])
    defaults = inspect.signature(make_model).parameters
    keys = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda")
    keys += ("clip_range", "ent_coef")
    for key in keys:
        assert entry[key] == defaults[key].default, key
    assert entry.pop("n_envs") == inspect.signature(train_fn).parameters["n_envs"].default
    env_kwargs = entry.pop("env_kwargs")
    assert {k: v for k, v in env_kwargs.items() if k not in ("width", "height")} == (
        env_options_for("ppo", None, "regret", None, 8)
    )
    entry.pop("n_timesteps"), entry.pop("normalize")
    venv = make_vec_env("QBM-v0", n_envs=2, env_kwargs={**env_kwargs, "width": 6, "height": 6})
    entry.update(n_steps=16, batch_size=16)
    model = PPO(env=venv, seed=0, device="cpu", **entry)
    model.learn(32)
    assert model.num_timesteps >= 32


TINY = QBMConfig(width=8, height=8)


def test_train_optimises_the_reported_discount_and_records_the_objective(tmp_path):
    """gamma defaults to 1 (the tasks' reported discount); gamma, gae_lambda and the reward
    weights reach the model and training.json."""
    from sb3_contrib import MaskablePPO

    path = train(TINY, tmp_path / "a", timesteps=64, n_steps=16, batch_size=16, n_envs=2)
    record = json.loads((tmp_path / "a" / "training.json").read_text())
    assert record["objective"] == {
        "env_id": "QBM-v0",
        "reward": "regret",
        "reward_weights": {"regret": 1.0, "invalid": 1.0},
        "shaping": [],
        "gamma": 1.0,
        "gae_lambda": 0.95,
        "reported_gamma": 1.0,
    }
    assert record["timesteps"] == 64 and record["cpu_time"] > 0
    model = MaskablePPO.load(path, device="cpu")
    assert (model.gamma, model.gae_lambda) == (1.0, 0.95)
    path = train(
        TINY,
        tmp_path / "b",
        timesteps=64,
        n_steps=16,
        batch_size=16,
        n_envs=2,
        gamma=0.9,
        gae_lambda=0.5,
        reward="strength",
        shaping=True,
    )
    objective = json.loads((tmp_path / "b" / "training.json").read_text())["objective"]
    assert (objective["gamma"], objective["gae_lambda"]) == (0.9, 0.5)
    assert objective["reward_weights"] == {"strength": 1.0, "strength_shaping": 1.0, "invalid": 1.0}
    assert objective["shaping"] == ["strength_shaping"]
    model = MaskablePPO.load(path, device="cpu")
    assert (model.gamma, model.gae_lambda) == (0.9, 0.5)
    # the evaluation reports the unshaped strength return
    rows = evaluate(path, TINY, [5], baselines=("extremal",), figure=False, out=tmp_path / "e")
    _, info = episode(ExtremalPolicy(), 5, TINY, reward="strength", metrics=())
    first = QBMEnv.from_config(TINY).reset(seed=5)[1]["log_y_min"]
    assert rows[0]["return"] == pytest.approx(info["crack"]["log_strength"] - first)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"gamma": 0.0}, "gamma=0.0: must be a finite number > 0 and <= 1"),
        ({"gamma": 1.5}, "gamma=1.5"),
        ({"gae_lambda": -0.1}, "gae_lambda=-0.1: must be a finite number >= 0 and <= 1"),
        ({"shaping": True}, "reward='regret' has no strength term"),
        ({"env_id": "QBM-Nope-v0"}, "env_id='QBM-Nope-v0': must be one of"),
        ({"env_id": "QBM-Steps-32x32-v0", "reward": "strength"}, "fixes reward='steps'"),
    ],
)
def test_train_rejects_bad_objectives_before_building_anything(tmp_path, options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        train(TINY, tmp_path / "run", timesteps=64, **options)
    assert not (tmp_path / "run").exists()


def test_named_task_fixes_the_lattice_and_the_reward():
    from agents.train import resolve_task, task_config

    config, reward, gamma = resolve_task("QBM-Strength-64x64-v0", QBMConfig(eta=2.0), None)
    assert (config.width, config.height, config.eta, reward, gamma) == (
        64,
        64,
        2.0,
        "strength",
        1.0,
    )
    assert task_config("QBM-Steps-32x32-v0", QBMConfig(), None, 32).width == 32
    with pytest.raises(ValueError, match="fixes width=32"):
        task_config("QBM-Steps-32x32-v0", QBMConfig(), 16, None)


def test_train_command_takes_a_task_gamma_and_gae_lambda(tmp_path, capsys):
    from qbm_env.cli import main as qbm

    run = tmp_path / "t"
    argv = [
        "train",
        "--env",
        "QBM-Regret-32x32-v0",
        "--gamma",
        "0.99",
        "--gae-lambda",
        "0.9",
        "--timesteps",
        "16",
        "--n-steps",
        "8",
        "--batch-size",
        "8",
        "--n-envs",
        "2",
        "--n-epochs",
        "1",
        "--no-eval",
        "--run-dir",
        str(run),
    ]
    assert qbm(argv) == 0
    record = json.loads((run / "training.json").read_text())
    assert record["objective"]["env_id"] == "QBM-Regret-32x32-v0"
    assert (record["objective"]["gamma"], record["objective"]["gae_lambda"]) == (0.99, 0.9)
    meta = json.loads((run / "env_options.json").read_text())
    assert (meta["config"]["width"], meta["config"]["height"]) == (32, 32)
    assert (
        qbm(["train", "--env", "QBM-Regret-32x32-v0", "--width", "8", "--run-dir", str(run)]) == 2
    )
    assert "fixes width=32" in capsys.readouterr().err
    help_text = argparse_help("train")
    for option in ("--gamma", "--gae-lambda", "--env", "--shaping"):
        assert option in help_text


def argparse_help(command):
    import argparse

    from qbm_env.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command].format_help()
