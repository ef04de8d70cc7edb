"""``qbm bench train``: steps per second of the env alone, of rollouts and of ``learn()``.

``qbm bench train --sizes 16 32 64 --steps 2048`` measures, per lattice size, three figures
over the same number of env steps, each from a fresh start (realization seeds ``seed,
seed + 1, ...``, episode resets included):

- **env**: ``QBMEnv.step`` alone, ``n_envs`` envs taking turns, with uniformly random valid
  actions (what an untrained policy does), and with the extremal action (what a trained one
  converges to: shorter episodes, smaller interfaces, a cheaper elastic update per break);
- **rollout**: MaskablePPO's ``collect_rollouts`` with a fresh :class:`agents.networks.SlotPolicy`
  on the ``interface`` observation: policy inference, ``n_envs`` envs in a ``DummyVecEnv``,
  the rollout buffer and its advantages;
- **learn**: ``MaskablePPO.learn`` with the same settings: rollouts and the PPO updates
  (``n_epochs`` passes in minibatches of ``batch_size``).

The training settings default to those of :func:`agents.train.train`. ``--clock cpu`` (the
default) times with the process's CPU clock, which on a shared machine does not count the
time other processes hold the cores; ``--clock wall`` uses wall time. Needs the ``agents``
extra (torch, stable-baselines3, sb3-contrib); without it the command prints a one-line
message and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np

from qbm_env.config import QBMConfig

CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
#: Training keywords of :func:`agents.train.make_model` the benchmark passes on.
SETTINGS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "hidden")


def time_env(
    config: QBMConfig, steps: int, seed: int, n_envs: int, policy: str, clock: Callable[[], float]
) -> float:
    """Env steps per second of ``policy`` (``random`` or ``extremal``), ``steps`` in all.

    ``n_envs`` envs, started from realizations ``seed, seed + 1, ...``, take turns, as in
    the vectorised rollouts (each env gets ``steps / n_envs``: early in an episode a step is
    cheaper, the crack and its elastic update being smaller).
    """
    from qbm_env.envs.qbm import QBMEnv

    envs = [QBMEnv.from_config(config, observation="interface", metrics=()) for _ in range(n_envs)]
    rng = np.random.default_rng(seed)
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    t0 = clock()
    for n in range(steps):
        i = n % n_envs
        env = envs[i]
        if policy == "random":
            action = int(rng.choice(np.flatnonzero(obs[i]["mask"])))
        else:
            action = env.extremal_action()
        obs[i], _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs[i], _ = env.reset()
    return steps / (clock() - t0)


def _build_env(config: QBMConfig) -> Any:
    from qbm_env.envs.qbm import QBMEnv

    return QBMEnv.from_config(config, observation="interface", metrics=())


def _model(config: QBMConfig, seed: int, n_envs: int, vec: str, settings: dict[str, Any]) -> Any:
    from stable_baselines3.common.logger import Logger

    from agents.train import make_model
    from agents.vec import make_venv

    venv = make_venv([partial(_build_env, config)] * n_envs, vec, observed_masks=True)
    venv.seed(seed)
    model, _, _ = make_model(venv, "interface", seed=seed, **settings)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3 would make a temp folder
    return model


def time_rollouts(
    config: QBMConfig,
    steps: int,
    seed: int,
    n_envs: int,
    vec: str,
    settings: dict[str, Any],
    clock: Callable[[], float],
) -> float:
    """Env steps per second of ``collect_rollouts`` alone, about ``steps`` steps."""
    model = _model(config, seed, n_envs, vec, settings)
    _, callback = model._setup_learn(steps, None)
    callback.on_training_start(locals(), globals())
    t0 = clock()
    while model.num_timesteps < steps:
        model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    elapsed = clock() - t0
    model.env.close()
    return model.num_timesteps / elapsed


def time_learn(
    config: QBMConfig,
    steps: int,
    seed: int,
    n_envs: int,
    vec: str,
    settings: dict[str, Any],
    clock: Callable[[], float],
    torch_threads: int = 1,
) -> float:
    """Env steps per second of ``learn()`` for about ``steps`` steps (rollouts and updates).

    ``torch_threads``: torch's threads in the updates (one in the rollouts), as in training.
    """
    from agents.vec import UpdateThreads

    model = _model(config, seed, n_envs, vec, settings)
    t0 = clock()
    model.learn(total_timesteps=steps, callback=UpdateThreads(torch_threads))
    elapsed = clock() - t0
    model.env.close()
    return model.num_timesteps / elapsed


def bench(
    sizes: Sequence[int],
    steps: int = 2048,
    seed: int = 0,
    n_envs: int = 4,
    clock: str = "cpu",
    torch_threads: int = 1,
    vec: str = "dummy",
    **settings: Any,
) -> list[dict[str, Any]]:
    """One row per size: env (random, extremal), rollout and ``learn()`` steps per second.

    ``settings``: ``n_steps``, ``batch_size``, ``n_epochs``, ``learning_rate``, ``hidden`` of
    :func:`agents.train.make_model` (its defaults where not given). ``vec="subproc"`` runs
    each training env in a process of its own, whose time only the wall clock sees.
    """
    if clock not in CLOCKS:
        raise ValueError(f"clock={clock!r}: must be one of {sorted(CLOCKS)}")
    if vec == "subproc" and clock == "cpu":
        raise ValueError(
            "vec='subproc' steps the envs in other processes, which the cpu clock does not "
            "count: use clock='wall'"
        )
    unknown = set(settings) - set(SETTINGS)
    if unknown:
        raise ValueError(f"unknown settings {sorted(unknown)}: expected some of {SETTINGS}")
    import torch

    torch.set_num_threads(1)
    tick = CLOCKS[clock]
    rows = []
    for size in sizes:
        config = QBMConfig(width=size, height=size)
        rows.append(
            {
                "size": f"{size}x{size}",
                "steps": steps,
                "env_random": time_env(config, steps, seed, n_envs, "random", tick),
                "env_extremal": time_env(config, steps, seed, n_envs, "extremal", tick),
                "rollout": time_rollouts(config, steps, seed, n_envs, vec, settings, tick),
                "learn": time_learn(
                    config, steps, seed, n_envs, vec, settings, tick, torch_threads
                ),
            }
        )
    return rows


def machine(load_before: float | None = None) -> str:
    """One line on the machine: architecture, cores, memory, Python, torch, load average.

    ``load_before``: the 1-minute load average when the benchmark started, shown with the
    one now.
    """
    import torch

    memory = ""
    try:
        with open("/proc/meminfo") as fh:
            kb = int(fh.readline().split()[1])
        memory = f", {kb / 2**20:.0f} GB"
    except (OSError, ValueError, IndexError):
        pass
    load = ""
    if hasattr(os, "getloadavg"):
        now = f"{os.getloadavg()[0]:.2f}"
        load = (
            f", load average {now}"
            if load_before is None
            else (f", load average {load_before:.2f} at the start, {now} at the end")
        )
    return (
        f"{platform.machine()}, {os.cpu_count()} cores{memory}, Python "
        f"{platform.python_version()}, torch {torch.__version__} "
        f"({torch.get_num_threads()} thread(s)){load}"
    )


def table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| lattice | steps | env, random actions | env, extremal actions | rollout | learn() |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['size']} | {r['steps']} | {r['env_random']:.0f} | {r['env_extremal']:.0f} "
            f"| {r['rollout']:.0f} | {r['learn']:.0f} |"
        )
    return "\n".join(lines)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Options of ``qbm bench train``."""
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=[16, 32, 64], help="L of L x L [16 32 64]"
    )
    parser.add_argument("--steps", type=int, default=2048, help="env steps per figure [2048]")
    parser.add_argument("--seed", type=int, default=0, help="first realization and torch seed [0]")
    parser.add_argument("--n-envs", type=int, default=4, help="training envs [4]")
    parser.add_argument("--vec", default="dummy", help="dummy | subproc [dummy]")
    parser.add_argument("--n-steps", type=int, default=None, help="rollout steps per env")
    parser.add_argument("--batch-size", type=int, default=None, help="PPO minibatch")
    parser.add_argument("--n-epochs", type=int, default=None, help="PPO passes per rollout")
    parser.add_argument("--learning-rate", type=float, default=None, help="Adam step size")
    parser.add_argument("--hidden", type=int, default=None, help="SlotPolicy width")
    parser.add_argument(
        "--torch-threads", type=int, default=1, help="torch threads in the updates [1]"
    )
    parser.add_argument("--clock", default="cpu", help="cpu | wall [cpu]")


def run_from_args(args: argparse.Namespace) -> int:
    """Run the benchmark and print the machine and the table; 2 without the agents extra."""
    settings = {k: getattr(args, k) for k in SETTINGS if getattr(args, k) is not None}
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    try:
        rows = bench(
            args.sizes,
            steps=args.steps,
            seed=args.seed,
            n_envs=args.n_envs,
            clock=args.clock,
            torch_threads=args.torch_threads,
            vec=args.vec,
            **settings,
        )
        info = machine(load_before)
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] not in (
            "torch",
            "stable_baselines3",
            "sb3_contrib",
            "agents",
        ):
            raise
        print(
            f"qbm bench train: {exc.name} is not installed; the training benchmark needs the "
            "agents extra: pip install 'qbm_env[agents]'",
            file=sys.stderr,
        )
        return 2
    except ValueError as exc:
        print(f"qbm bench train: error: {exc}", file=sys.stderr)
        return 2
    print(f"env steps/s ({args.clock} clock); {info}")
    print(table(rows))
    return 0
