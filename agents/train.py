"""Train MaskablePPO (or plain PPO on the compact kind) on ``QBM-v0`` and evaluate it.

``python -m agents.train --algo maskable_ppo --width 16 --height 16 --seed 0 --timesteps
20000 --run-dir runs/mppo16`` writes into the run folder:

- ``progress.csv``: SB3's training log (one row per update); ``monitor/*.monitor.csv``:
  one row per training episode (return, length);
- ``checkpoints/model_<steps>_steps.zip`` during training, ``model.zip`` at the end, and
  ``env_options.json`` (algorithm, env options, config: what ``sb3:PATH`` policies read);
- ``eval/``: the trained policy next to the baselines on the evaluation seeds, the same
  table as ``agents.compare`` (``compare.md``, ``compare.csv``, ``episodes.csv``,
  ``cracks.png``).

MaskablePPO on the ``interface`` observation uses :class:`agents.networks.SlotPolicy` (one
network scores every slot; ``--policy mlp`` for SB3's ``MultiInputPolicy``). Plain PPO has
no action masks; it is meant for ``--observation candidates``, where an invalid action (an
empty candidate slot) falls back to the extremal bond with the ``invalid`` penalty.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.compare import compare, markdown_table, parse_seeds, save_figure, save_tables
from qbm_env.config import QBMConfig

ALGOS = ("maskable_ppo", "ppo")
POLICIES = ("slots", "mlp")
BASELINES = ("extremal", "random", "largest_field", "smallest_threshold", "thermal:0.5")


def _make_env(config: QBMConfig, env_options: dict[str, Any], monitor_dir: Path, rank: int) -> Any:
    def build() -> Any:
        from stable_baselines3.common.monitor import Monitor

        from qbm_env.envs.qbm import QBMEnv

        env = QBMEnv.from_config(config, **env_options)
        return Monitor(env, str(monitor_dir / f"{rank}"))

    return build


def train(
    config: QBMConfig,
    run_dir: str | Path,
    algo: str = "maskable_ppo",
    observation: str | None = None,
    timesteps: int = 20_000,
    seed: int = 0,
    n_envs: int = 1,
    vec: str = "dummy",
    n_steps: int = 256,
    batch_size: int = 64,
    learning_rate: float = 3e-4,
    gamma: float = 0.99,
    ent_coef: float = 0.0,
    net_arch: Sequence[int] = (64, 64),
    policy: str | None = None,
    reward: str = "regret",
    capacity: int | None = None,
    k: int = 8,
    checkpoints: int = 4,
    verbose: int = 0,
    torch_threads: int = 1,
) -> Path:
    """Train a policy and save it; returns the path of ``model.zip``.

    ``observation`` defaults to ``"interface"`` for MaskablePPO and ``"candidates"`` for PPO.
    ``policy`` (MaskablePPO on ``interface`` only): ``"slots"`` (the default,
    :class:`agents.networks.SlotPolicy`: one network scores every slot) or ``"mlp"`` (SB3's
    ``MultiInputPolicy`` on the flattened observation, with ``net_arch``).
    The ``n_envs`` training envs start from realizations ``seed, seed + 1, ...`` and then
    draw the next realizations from their own generators. ``torch_threads`` sets torch's
    intra-op threads: the networks are small, and on a 2-core machine a second thread that
    competes with the simulation slows each layer down by an order of magnitude.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: must be one of {list(ALGOS)}")
    if vec not in ("dummy", "subproc"):
        raise ValueError(f"vec={vec!r}: must be 'dummy' or 'subproc'")
    observation = observation or ("interface" if algo == "maskable_ppo" else "candidates")
    if policy is None:
        policy = "slots" if (algo, observation) == ("maskable_ppo", "interface") else "mlp"
    if policy not in POLICIES or (
        policy == "slots" and (algo, observation) != ("maskable_ppo", "interface")
    ):
        raise ValueError(
            f"policy={policy!r}: must be one of {list(POLICIES)}; 'slots' is for "
            "MaskablePPO on the interface observation"
        )
    import torch
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    torch.set_num_threads(torch_threads)
    if observation == "image" and min(config.width, config.height) < 12:
        # SB3 takes the smallest of the three image dimensions for the channels.
        raise ValueError(
            f"observation='image' needs width and height >= 12 (the 12 channels must be the "
            f"smallest dimension for SB3), got {config.width}x{config.height}"
        )
    run = Path(run_dir)
    (run / "monitor").mkdir(parents=True, exist_ok=True)
    env_options: dict[str, Any] = {"observation": observation, "reward": reward, "metrics": ()}
    if observation == "interface":
        env_options["capacity"] = capacity
    if observation == "candidates":
        env_options["k"] = k
    fns = [_make_env(config, env_options, run / "monitor", i) for i in range(n_envs)]
    venv = SubprocVecEnv(fns) if vec == "subproc" else DummyVecEnv(fns)
    venv.seed(seed)

    policy_kwargs: dict[str, Any] = {"net_arch": list(net_arch)}
    policy_class: Any
    if policy == "slots":
        from agents.networks import SlotPolicy

        policy_class, policy_kwargs = SlotPolicy, {}
    elif observation == "image":
        from agents.networks import LatticeCNN

        policy_kwargs["features_extractor_class"] = LatticeCNN
        policy_class = "CnnPolicy"
    else:
        policy_class = "MultiInputPolicy" if observation == "interface" else "MlpPolicy"
    hyper: dict[str, Any] = dict(
        n_steps=n_steps,
        batch_size=batch_size,
        learning_rate=learning_rate,
        gamma=gamma,
        ent_coef=ent_coef,
        seed=seed,
        verbose=verbose,
        device="cpu",
        policy_kwargs=policy_kwargs,
    )
    if algo == "maskable_ppo":
        from sb3_contrib import MaskablePPO

        model: Any = MaskablePPO(policy_class, venv, **hyper)
    else:
        from stable_baselines3 import PPO

        model = PPO(policy_class, venv, **hyper)
    model.set_logger(configure(str(run), ["csv"] + (["stdout"] if verbose else [])))
    save_freq = max(1, timesteps // (max(1, checkpoints) * n_envs))
    callback = CheckpointCallback(save_freq, str(run / "checkpoints"), name_prefix="model")
    try:
        model.learn(total_timesteps=timesteps, callback=callback)
    finally:
        model.logger.close()
        venv.close()
    path = run / "model.zip"
    model.save(path)
    meta = {
        "algo": algo,
        "label": f"{algo}:{observation}" + (f":{policy}" if observation == "interface" else ""),
        "policy": policy,
        "env_options": env_options,
        "config": config.to_dict(),
        "seed": seed,
        "timesteps": timesteps,
        "n_envs": n_envs,
        "hyperparameters": {k: v for k, v in hyper.items() if k != "policy_kwargs"},
        "net_arch": None if policy == "slots" else list(net_arch),
    }
    (run / "env_options.json").write_text(json.dumps(meta, indent=2))
    return path


def evaluate(
    model_path: str | Path,
    config: QBMConfig,
    seeds: Sequence[int],
    baselines: Sequence[str] = BASELINES,
    jobs: int = 1,
    figure: bool = True,
) -> list[dict[str, Any]]:
    """The trained policy and the baselines on ``seeds``; tables (and figure) in ``eval/``."""
    model_path = Path(model_path)
    meta = json.loads(model_path.with_name("env_options.json").read_text())
    env_options = {"reward": meta["env_options"].get("reward", "regret")}
    specs = list(baselines) + [f"sb3:{model_path}"]
    records = compare(specs, config, seeds, env_options, jobs=jobs)
    out = model_path.parent / "eval"
    header = (
        f"{config.width}x{config.height} {config.boundary}, eta={config.eta:g}; "
        f"evaluation seeds {list(seeds)}; {meta['label']} after {meta['timesteps']} steps"
    )
    rows = save_tables(records, out, header)
    if figure:
        save_figure(records, config, out / "cracks.png")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    from qbm_env.cli import add_model_options, config_from_args

    parser = argparse.ArgumentParser(
        prog="python -m agents.train", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--algo", default="maskable_ppo", help="maskable_ppo | ppo [maskable_ppo]")
    parser.add_argument("--observation", default=None, help="interface | image | candidates")
    parser.add_argument("--timesteps", type=int, default=20_000, help="training budget [20000]")
    parser.add_argument("--seed", type=int, default=0, help="training seed [0]")
    parser.add_argument("--run-dir", default="runs/train", help="run folder [runs/train]")
    parser.add_argument("--n-envs", type=int, default=1, help="parallel training envs [1]")
    parser.add_argument("--vec", default="dummy", help="dummy | subproc [dummy]")
    parser.add_argument("--n-steps", type=int, default=256, help="PPO rollout length [256]")
    parser.add_argument("--batch-size", type=int, default=64, help="PPO minibatch [64]")
    parser.add_argument("--learning-rate", type=float, default=3e-4)
    parser.add_argument("--ent-coef", type=float, default=0.0)
    parser.add_argument(
        "--policy", default=None, help="slots | mlp (MaskablePPO on interface) [slots]"
    )
    parser.add_argument("--reward", default="regret", help="reward preset [regret]")
    parser.add_argument("--capacity", type=int, default=None, help="interface slots")
    parser.add_argument("--k", type=int, default=8, help="candidates of the compact kind [8]")
    parser.add_argument("--eval-seeds", default="1000-1009", help="evaluation seeds [1000-1009]")
    parser.add_argument("--jobs", type=int, default=1, help="evaluation worker processes [1]")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch threads [1]")
    parser.add_argument("--verbose", type=int, default=0)
    add_model_options(parser)
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
        if args.width is None and args.height is None:
            config = config.replace(width=16, height=16)
        path = train(
            config,
            args.run_dir,
            algo=args.algo,
            observation=args.observation,
            timesteps=args.timesteps,
            seed=args.seed,
            n_envs=args.n_envs,
            vec=args.vec,
            n_steps=args.n_steps,
            batch_size=args.batch_size,
            learning_rate=args.learning_rate,
            ent_coef=args.ent_coef,
            policy=args.policy,
            reward=args.reward,
            capacity=args.capacity,
            k=args.k,
            verbose=args.verbose,
            torch_threads=args.torch_threads,
        )
        rows = evaluate(path, config, parse_seeds(args.eval_seeds), jobs=args.jobs)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(rows))
    print(f"saved {path} and {path.parent / 'eval'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
