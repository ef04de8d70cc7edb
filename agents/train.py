"""Train MaskablePPO (or plain PPO on the compact kind) on ``QBM-v0`` and evaluate it.

``qbm train --width 16 --height 16 --seed 0 --timesteps 20000 --run-dir runs/mppo16`` (or
``python -m agents.train ...``) writes into the run folder:

- ``progress.csv``: SB3's training log (one row per update); ``monitor/*.monitor.csv``:
  one row per training episode (return, length);
- ``checkpoints/model_<steps>_steps.zip`` during training, ``model.zip`` at the end, and
  ``env_options.json`` (algorithm, env options, config: what ``sb3:PATH`` policies read);
- ``training.json``: the objective optimised (discount ``gamma``, ``gae_lambda``, the reward
  weights, shaping, the task and its reported discount) and the cost (wall and CPU time);
- ``eval/``: the trained policy next to the baselines on the evaluation seeds, the same
  table as ``agents.compare`` (``compare.md``, ``compare.csv``, ``episodes.csv``,
  ``cracks.png``); ``qbm evaluate runs/mppo16/model.zip`` redoes it on other seeds.

MaskablePPO on the ``interface`` observation uses :class:`agents.networks.SlotPolicy` (one
network scores every valid slot; ``--policy mlp`` for SB3's ``MultiInputPolicy``). Plain PPO
has no action masks; it is meant for ``--observation candidates``, where an invalid action (an
empty candidate slot) falls back to the extremal bond with the ``invalid`` penalty.

The training defaults: rollouts of 4 envs x 64 steps, 5 passes in minibatches of 64 at a step
size of 6e-4, one torch thread; see the throughput table of ``qbm bench train``. The discount
defaults to ``gamma = 1``, the discount every task's return is reported at
(:mod:`qbm_env.envs.tasks`), so that PPO maximises the reported objective (docs/agents.md);
``gae_lambda`` (0.95, SB3's) only trades bias for variance in the advantage estimate.
``--env QBM-Strength-32x32-v0`` trains on a named task: the task fixes the lattice and the
reward. ``--shaping`` adds the potential-based ``strength_shaping`` component
(:mod:`qbm_env.envs.rewards`), which leaves every terminated episode's return unchanged.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import checks
from agents.choices import ALGOS, POLICIES, VEC_KINDS
from agents.compare import (
    compare,
    figure_possible,
    markdown_table,
    parse_seeds,
    save_figure,
    save_tables,
)
from qbm_env.config import QBMConfig
from qbm_env.envs.rewards import REWARD_PRESETS, SHAPING_COMPONENTS, reward_weights
from qbm_env.files import atomic_write, output_folder, own_subfolder

BASELINES = ("extremal", "random", "largest_field", "smallest_threshold", "thermal:0.5")
#: The modules training needs, all from the ``agents`` extra.
TRAINING_MODULES = ("torch", "stable_baselines3", "sb3_contrib")
EXTRA_HINT = "pip install 'qbm_env[agents]'"


def missing_extra(
    exc: ModuleNotFoundError, modules: Sequence[str] = TRAINING_MODULES, what: str = "training"
) -> str:
    """The one-line message for a missing dependency of ``what``; re-raises any other error."""
    name = (exc.name or "").partition(".")[0]
    if name not in modules:
        raise exc
    return f"{name} is not installed; {what} needs the agents extra: {EXTRA_HINT}"


def _make_env(config: QBMConfig, env_options: dict[str, Any], monitor_dir: Path, rank: int) -> Any:
    def build() -> Any:
        from stable_baselines3.common.monitor import Monitor

        from qbm_env.envs.qbm import QBMEnv

        env = QBMEnv.from_config(config, **env_options)
        return Monitor(env, str(monitor_dir / f"{rank}"))

    return build


#: Discount and GAE parameter of every training unless given: the reported discount of the
#: tasks (:data:`qbm_env.envs.tasks.TASKS`) and SB3's ``gae_lambda``.
GAMMA = 1.0
GAE_LAMBDA = 0.95
#: PPO's clip range (SB3's default).
CLIP_RANGE = 0.2


def resolve_task(
    env_id: str | None, config: QBMConfig, reward: str | None
) -> tuple[QBMConfig, str, float]:
    """The config, reward preset and reported discount of a training.

    ``env_id`` names a task of :mod:`qbm_env.envs.tasks` (its lattice and reward replace the
    config's size and ``reward``; a different ``reward`` given with it is an error) or
    ``"QBM-v0"`` / ``None`` (the config as given, ``reward`` default ``"regret"``).
    """
    from qbm_env.envs import ENV_ID
    from qbm_env.envs.tasks import TASKS_BY_ID

    if env_id is None or env_id == ENV_ID:
        reward = reward or "regret"
        if reward not in REWARD_PRESETS:
            raise ValueError(f"reward={reward!r}: must be one of {sorted(REWARD_PRESETS)}")
        return config, reward, 1.0
    if env_id not in TASKS_BY_ID:
        raise ValueError(f"env_id={env_id!r}: must be one of {[ENV_ID, *TASKS_BY_ID]}")
    task = TASKS_BY_ID[env_id]
    fixed = task.options
    if reward is not None and reward != fixed["reward"]:
        raise ValueError(f"reward={reward!r}: the task {env_id} fixes reward={fixed['reward']!r}")
    config = config.replace(width=fixed["width"], height=fixed["height"])
    return config, fixed["reward"], task.gamma


def uses_observed_masks(algo: str, observation: str) -> bool:
    """Whether the action masks come from the observations (:class:`agents.vec.ObservedMasks`)."""
    return algo == "maskable_ppo" and observation == "interface"


def env_options_for(
    algo: str, observation: str | None, reward: str, capacity: int | None, k: int
) -> dict[str, Any]:
    """The env options a training run uses (observation defaulted by the algorithm)."""
    observation = observation or ("interface" if algo == "maskable_ppo" else "candidates")
    options: dict[str, Any] = {"observation": observation, "reward": reward, "metrics": ()}
    if observation == "interface":
        options["capacity"] = capacity
    if observation == "candidates":
        options["k"] = k
    return options


def resolve_policy(algo: str, observation: str, policy: str | None) -> str:
    """The policy name (``None``: ``"slots"`` for MaskablePPO on ``interface``, else ``"mlp"``).

    Raises ``ValueError`` for an unknown algorithm or policy, or ``"slots"`` elsewhere.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: must be one of {list(ALGOS)}")
    if policy is None:
        policy = "slots" if (algo, observation) == ("maskable_ppo", "interface") else "mlp"
    if policy not in POLICIES or (
        policy == "slots" and (algo, observation) != ("maskable_ppo", "interface")
    ):
        raise ValueError(
            f"policy={policy!r}: must be one of {list(POLICIES)}; 'slots' is for "
            "MaskablePPO on the interface observation"
        )
    return policy


def check_training(
    config: QBMConfig,
    env_options: dict[str, Any],
    algo: str,
    timesteps: int,
    seed: int,
    n_envs: int,
    vec: str,
    n_steps: int,
    batch_size: int,
    n_epochs: int,
    learning_rate: float,
    ent_coef: float,
    net_arch: Sequence[int],
    capacity: int | None,
    k: int,
    checkpoints: int,
    verbose: int,
    torch_threads: int,
    hidden: int,
) -> None:
    """Check the options of :func:`train` before anything is made (``gamma``, ``gae_lambda``,
    the task and the reward are checked by :func:`agents.checks.number` and :func:`resolve_task`).

    Raises ``ValueError`` naming the first bad option (see :mod:`agents.checks`); the env
    options are checked by building the env once (no episode is run).
    """
    checks.choice("algo", algo, ALGOS)
    checks.choice("vec", vec, VEC_KINDS)
    checks.seed("seed", seed)
    checks.ppo_sizes(n_steps, n_envs, batch_size, n_epochs)
    checks.integer("timesteps", timesteps, 1)
    if timesteps < n_steps * n_envs:
        raise ValueError(
            f"timesteps={timesteps}: less than one rollout (n_steps * n_envs = "
            f"{n_steps * n_envs}), which SB3 would collect and train on anyway"
        )
    checks.number("learning_rate", learning_rate, 0.0, low_open=True)
    checks.number("ent_coef", ent_coef, 0.0)
    checks.integer("hidden", hidden, 1)
    checks.integer("k", k, 1)
    if capacity is not None:
        checks.integer("capacity", capacity, 1)
    checks.integer("checkpoints", checkpoints, 0)
    checks.integer("torch_threads", torch_threads, 1)
    checks.choice("verbose", verbose, checks.VERBOSE_LEVELS)
    if isinstance(net_arch, (str, bytes)) or not list(net_arch):
        raise ValueError(f"net_arch={net_arch!r}: must be a list of layer widths >= 1")
    for width in net_arch:
        checks.integer("net_arch", width, 1)
    if env_options["observation"] == "image" and min(config.width, config.height) < 12:
        # SB3 takes the smallest of the three image dimensions for the channels.
        raise ValueError(
            f"observation='image' needs width and height >= 12 (the 12 channels must be the "
            f"smallest dimension for SB3), got {config.width}x{config.height}"
        )
    from qbm_env.envs.qbm import QBMEnv

    QBMEnv.from_config(config, **env_options).close()  # an unknown kind, reward or option


def make_model(
    venv: Any,
    observation: str,
    algo: str = "maskable_ppo",
    policy: str | None = None,
    seed: int = 0,
    n_steps: int = 64,
    batch_size: int = 64,
    n_epochs: int = 5,
    learning_rate: float = 6e-4,
    gamma: float = GAMMA,
    ent_coef: float = 0.0,
    net_arch: Sequence[int] = (64, 64),
    hidden: int = 32,
    verbose: int = 0,
    gae_lambda: float = GAE_LAMBDA,
    clip_range: float = CLIP_RANGE,
) -> tuple[Any, str, dict[str, Any]]:
    """The SB3 model for ``venv`` (envs of kind ``observation``): the model, the policy name
    and the hyperparameters.

    ``policy`` (see :func:`resolve_policy`): ``"slots"`` is
    :class:`agents.networks.SlotPolicy` of width ``hidden``, ``"mlp"`` SB3's
    ``MultiInputPolicy`` (``MlpPolicy`` on ``candidates``, ``CnnPolicy`` with
    :class:`agents.networks.LatticeCNN` on ``image``) with ``net_arch``. ``gamma`` (in
    ``(0, 1]``) and ``gae_lambda`` (in ``[0, 1]``) are PPO's discount and GAE parameter;
    ``clip_range`` (> 0) bounds the policy ratio of an update.
    """
    gamma = checks.number("gamma", gamma, 0.0, 1.0, low_open=True)
    gae_lambda = checks.number("gae_lambda", gae_lambda, 0.0, 1.0)
    clip_range = checks.number("clip_range", clip_range, 0.0, low_open=True)
    policy = resolve_policy(algo, observation, policy)
    policy_kwargs: dict[str, Any] = {"net_arch": list(net_arch)}
    policy_class: Any
    if policy == "slots":
        from agents.networks import SlotPolicy, SlotRolloutBuffer

        policy_class, policy_kwargs = SlotPolicy, {"hidden": hidden}
    elif observation == "image":
        from agents.networks import LatticeCNN

        policy_kwargs["features_extractor_class"] = LatticeCNN
        policy_class = "CnnPolicy"
    else:
        policy_class = "MultiInputPolicy" if observation == "interface" else "MlpPolicy"
    hyper: dict[str, Any] = dict(
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        learning_rate=learning_rate,
        gamma=gamma,
        gae_lambda=gae_lambda,
        clip_range=clip_range,
        ent_coef=ent_coef,
        seed=seed,
        verbose=verbose,
        device="cpu",
        policy_kwargs=policy_kwargs,
    )
    if algo == "maskable_ppo":
        from sb3_contrib import MaskablePPO

        buffer: dict[str, Any] = {}
        if policy == "slots":
            buffer["rollout_buffer_class"] = SlotRolloutBuffer
        return MaskablePPO(policy_class, venv, **hyper, **buffer), policy, hyper
    from stable_baselines3 import PPO

    return PPO(policy_class, venv, **hyper), policy, hyper


def train(
    config: QBMConfig,
    run_dir: str | Path,
    algo: str = "maskable_ppo",
    observation: str | None = None,
    timesteps: int = 20_000,
    seed: int = 0,
    n_envs: int = 4,
    vec: str = "dummy",
    n_steps: int = 64,
    batch_size: int = 64,
    learning_rate: float = 6e-4,
    gamma: float = GAMMA,
    ent_coef: float = 0.0,
    net_arch: Sequence[int] = (64, 64),
    policy: str | None = None,
    reward: str | None = None,
    capacity: int | None = None,
    k: int = 8,
    checkpoints: int = 4,
    verbose: int = 0,
    torch_threads: int = 1,
    n_epochs: int = 5,
    hidden: int = 32,
    env_kwargs: dict[str, Any] | None = None,
    gae_lambda: float = GAE_LAMBDA,
    env_id: str | None = None,
    shaping: bool = False,
    warm_start: str | None = None,
    warm_start_episodes: int = 2,
    warm_start_scale: float | None = None,
    clip_range: float = CLIP_RANGE,
    callbacks: Sequence[Any] = (),
    hyperparameters_source: str = "arguments",
) -> Path:
    """Train a policy and save it; returns the path of ``model.zip``.

    ``observation`` defaults to ``"interface"`` for MaskablePPO and ``"candidates"`` for PPO;
    ``policy``, ``hidden`` and ``net_arch`` are those of :func:`make_model`. ``n_steps`` is per
    env: a rollout holds ``n_steps * n_envs`` steps, split into minibatches of
    ``batch_size`` for ``n_epochs`` passes. The ``n_envs`` training envs start from
    realizations ``seed, seed + 1, ...`` and then draw the next realizations from their own
    generators. ``torch_threads`` sets torch's intra-op threads in the PPO updates (the
    rollouts use one: their forward passes are small, between env steps); 1 suits trainings
    that share the machine, 2 a single training on a 2-core machine. ``vec="subproc"`` steps
    each env in a process of its own (measured slower than ``"dummy"`` at 32 x 32, where the
    updates, not the envs, bound ``learn()``). ``env_kwargs`` are further env options (for
    example ``features``), saved with the model.

    The objective: ``reward`` (a preset name, default ``"regret"``) discounted at ``gamma``
    (default 1, the discount the tasks are reported at; ``gae_lambda`` is GAE's). ``env_id``
    names a task (``"QBM-Strength-32x32-v0"``, :mod:`qbm_env.envs.tasks`), which fixes the
    lattice size and the reward. ``shaping=True`` adds the potential-based
    ``strength_shaping`` component with weight 1 (for rewards with a ``strength`` term): the
    learner sees a dense reward, and every terminated episode keeps its return. The objective
    and the cost of the training are written to ``training.json``.

    ``warm_start`` names a baseline policy (``"smallest_threshold"``): before PPO trains, the
    policy is cloned from ``warm_start_episodes`` of its episodes and the value fitted to
    their returns (:mod:`agents.warmstart`; ``smallest_threshold`` and ``extremal`` on a
    SlotPolicy are written in closed form, with logits ``-warm_start_scale`` times the rule's
    input: 30 by default, larger samples closer to the rule); the fit is recorded in
    ``training.json``.

    ``checkpoints`` models are saved on the way (0: none); ``callbacks`` are further SB3
    callbacks of ``learn()`` (:mod:`agents.tune` reports to Optuna through one).
    ``hyperparameters_source`` says in ``training.json`` where the hyperparameters came from
    (``qbm train``: the tuned entry of :mod:`agents.zoo`, the defaults, the command line).
    """
    gamma = checks.number("gamma", gamma, 0.0, 1.0, low_open=True)
    gae_lambda = checks.number("gae_lambda", gae_lambda, 0.0, 1.0)
    clip_range = checks.number("clip_range", clip_range, 0.0, low_open=True)
    config, reward, reported_gamma = resolve_task(env_id, config, reward)
    weights = {k: w for k, w in reward_weights(reward).items() if w != 0}
    if shaping:
        if not weights.get("strength"):
            raise ValueError(
                f"shaping=True shapes the strength reward; reward={reward!r} has no strength term"
            )
        weights["strength_shaping"] = 1.0
    from agents.warmstart import check_warm_start

    check_warm_start(warm_start, warm_start_episodes, warm_start_scale)
    env_options = env_options_for(algo, observation, reward, capacity, k)
    if shaping:
        env_options["reward"] = weights
    env_options.update(env_kwargs or {})
    check_training(
        config,
        env_options,
        algo=algo,
        timesteps=timesteps,
        seed=seed,
        n_envs=n_envs,
        vec=vec,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        learning_rate=learning_rate,
        ent_coef=ent_coef,
        net_arch=net_arch,
        capacity=capacity,
        k=k,
        checkpoints=checkpoints,
        verbose=verbose,
        torch_threads=torch_threads,
        hidden=hidden,
    )
    observation = env_options["observation"]
    policy = resolve_policy(algo, observation, policy)
    run = output_folder(run_dir, "run folder")
    for name in ("monitor", "checkpoints"):
        own_subfolder(run, name)
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure

    from agents.outputs import StagedOutputs
    from agents.vec import UpdateThreads, make_venv

    torch.set_num_threads(torch_threads)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    # SB3 opens its files itself: they go to a private folder that did not exist before
    # (no link can wait there) and are placed at their public names with os.replace.
    staging = Path(tempfile.mkdtemp(prefix=".training-", dir=run))
    publish = StagedOutputs(staging, run)
    try:
        (staging / "monitor").mkdir()
        fns = [_make_env(config, env_options, staging / "monitor", i) for i in range(n_envs)]
        venv = make_venv(fns, vec, observed_masks=uses_observed_masks(algo, observation))
        venv.seed(seed)
        try:
            model, policy, hyper = make_model(
                venv,
                observation,
                algo=algo,
                policy=policy,
                seed=seed,
                n_steps=n_steps,
                batch_size=batch_size,
                n_epochs=n_epochs,
                learning_rate=learning_rate,
                gamma=gamma,
                gae_lambda=gae_lambda,
                clip_range=clip_range,
                ent_coef=ent_coef,
                net_arch=net_arch,
                hidden=hidden,
                verbose=verbose,
            )
            warm = None
            if warm_start is not None:
                from agents.warmstart import warm_start_model

                warm = warm_start_model(
                    model,
                    warm_start,
                    config,
                    env_options,
                    seed,
                    warm_start_episodes,
                    gamma,
                    scale=warm_start_scale,
                )
            model.set_logger(configure(str(staging), ["csv"] + (["stdout"] if verbose else [])))
            save_freq = max(1, timesteps // (max(1, checkpoints) * n_envs))
            steps: list[Any] = [publish.callback(save_freq), UpdateThreads(torch_threads)]
            if checkpoints > 0:
                folder = str(staging / "checkpoints")
                steps.insert(0, CheckpointCallback(save_freq, folder, name_prefix="model"))
            callback = CallbackList([*steps, *callbacks])
            try:
                model.learn(total_timesteps=timesteps, callback=callback)
            finally:
                model.logger.close()
        finally:
            venv.close()
        model.save(staging / "model.zip")
    finally:
        publish.publish(final=True)
    path = run / "model.zip"
    objective = {
        "env_id": env_id or "QBM-v0",
        "reward": reward,
        "reward_weights": weights,
        "shaping": [c for c in SHAPING_COMPONENTS if c in weights],
        "gamma": gamma,
        "gae_lambda": gae_lambda,
        "reported_gamma": reported_gamma,
    }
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
        "hidden": hidden if policy == "slots" else None,
        "objective": objective,
    }
    with atomic_write(run / "env_options.json") as fh:
        fh.write(json.dumps(meta, indent=2))
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    record = {
        "objective": objective,
        "run_dir": str(run),
        "timesteps": timesteps,
        "wall_time": wall,
        "cpu_time": cpu,
        "steps_per_s": timesteps / wall if wall > 0 else math.nan,
        "warm_start": warm,
        "hyperparameters": {k: v for k, v in hyper.items() if k != "policy_kwargs"},
        "hyperparameters_source": hyperparameters_source,
    }
    with atomic_write(run / "training.json") as fh:
        fh.write(json.dumps(record, indent=2) + "\n")
    return path


def reported_reward(meta: dict[str, Any]) -> str:
    """The reward preset a saved model's return is reported under (shaping left out)."""
    objective = meta.get("objective")
    if objective is not None:
        return str(objective["reward"])
    return str(meta["env_options"].get("reward", "regret"))


def evaluate(
    model_path: str | Path,
    config: QBMConfig,
    seeds: Sequence[int],
    baselines: Sequence[str] = BASELINES,
    jobs: int = 1,
    figure: bool = True,
    out: str | Path | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """The trained policy and the baselines on ``seeds``; tables (and figure) in ``out``.

    ``out`` defaults to ``eval/`` beside the model (a link there is refused); without the
    figure a ``cracks.png`` left from an earlier evaluation is removed, so the folder never
    shows a picture of other episodes than its tables. ``progress``: a progress bar (tqdm,
    on a terminal) over the episodes.
    """
    model_path = Path(model_path)
    meta = json.loads(model_path.with_name("env_options.json").read_text())
    env_options = {"reward": reported_reward(meta)}
    specs = list(baselines) + [f"sb3:{model_path}"]
    if out is None:
        folder = own_subfolder(model_path.parent, "eval")
    else:
        folder = output_folder(out, "evaluation folder")
    from tqdm import tqdm

    with tqdm(
        total=len(specs) * len(seeds),
        desc="evaluation",
        unit=" episodes",
        disable=None if progress else True,
    ) as bar:
        records = compare(
            specs, config, seeds, env_options, jobs=jobs, progress=lambda _: bar.update()
        )
    header = (
        f"{config.width}x{config.height} {config.boundary}, eta={config.eta:g}; "
        f"evaluation seeds {list(seeds)}; {meta['label']} after {meta['timesteps']} steps"
    )
    rows = save_tables(records, folder, header)
    if figure:
        save_figure(records, config, folder / "cracks.png")
    else:
        (folder / "cracks.png").unlink(missing_ok=True)
    return rows


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Options of ``qbm train`` (and ``python -m agents.train``)."""
    from qbm_env.cli import add_model_options

    parser.add_argument("--algo", default="maskable_ppo", help="maskable_ppo | ppo [maskable_ppo]")
    parser.add_argument(
        "--env",
        default=None,
        help="a named task, e.g. QBM-Strength-32x32-v0 (fixes the lattice and the reward) "
        "[QBM-v0: the model options and --reward]",
    )
    parser.add_argument("--observation", default=None, help="interface | image | candidates")
    parser.add_argument("--timesteps", type=int, default=20_000, help="training budget [20000]")
    parser.add_argument("--seed", type=int, default=0, help="training seed [0]")
    parser.add_argument("--run-dir", default="runs/train", help="run folder [runs/train]")
    parser.add_argument(
        "--no-tuned",
        action="store_true",
        help="with --env: train()'s defaults, not the task's tuned hyperparameters "
        "(agents.zoo.TUNED; options given here override either)",
    )
    parser.add_argument("--n-envs", type=int, default=None, help="parallel training envs [4]")
    parser.add_argument("--vec", default="dummy", help="dummy | subproc [dummy]")
    parser.add_argument("--n-steps", type=int, default=None, help="rollout steps per env [64]")
    parser.add_argument("--batch-size", type=int, default=None, help="PPO minibatch [64]")
    parser.add_argument("--n-epochs", type=int, default=None, help="passes per rollout [5]")
    parser.add_argument("--learning-rate", type=float, default=None, help="Adam step [6e-4]")
    parser.add_argument(
        "--clip-range", type=float, default=None, help="PPO's clip of the policy ratio [0.2]"
    )
    parser.add_argument(
        "--ent-coef", type=float, default=None, help="entropy bonus in the PPO loss (>= 0) [0]"
    )
    parser.add_argument(
        "--gamma",
        type=float,
        default=None,
        help="discount of the optimised return, in (0, 1]; 1 is the discount every task is "
        "reported at [1]",
    )
    parser.add_argument(
        "--gae-lambda",
        type=float,
        default=None,
        help="GAE parameter of the advantage estimate, in [0, 1] [0.95]",
    )
    parser.add_argument(
        "--shaping",
        action="store_true",
        help="add the potential-based strength_shaping reward component (strength rewards; "
        "a terminated episode keeps its return)",
    )
    parser.add_argument(
        "--policy", default=None, help="slots | mlp (MaskablePPO on interface) [slots]"
    )
    parser.add_argument("--hidden", type=int, default=None, help="SlotPolicy width [32]")
    parser.add_argument(
        "--warm-start",
        default=None,
        help="clone a baseline (e.g. smallest_threshold) into the policy before PPO trains",
    )
    parser.add_argument(
        "--warm-start-episodes",
        type=int,
        default=None,
        help="episodes of the baseline cloned by --warm-start [2]",
    )
    parser.add_argument(
        "--warm-start-scale",
        type=float,
        default=None,
        help="sharpness of a closed-form warm start (smallest_threshold, extremal): "
        "logits -SCALE times the rule's input [30]",
    )
    parser.add_argument(
        "--reward", default=None, help="reward preset (the task's with --env) [regret]"
    )
    parser.add_argument("--capacity", type=int, default=None, help="interface slots")
    parser.add_argument("--k", type=int, default=8, help="candidates of the compact kind [8]")
    parser.add_argument("--eval-seeds", default="1000-1009", help="evaluation seeds [1000-1009]")
    parser.add_argument("--no-eval", action="store_true", help="train only")
    parser.add_argument("--jobs", type=int, default=1, help="evaluation worker processes [1]")
    parser.add_argument(
        "--torch-threads", type=int, default=1, help="torch threads in the PPO updates [1]"
    )
    parser.add_argument(
        "--verbose", type=int, default=0, help="SB3's log: 0 none, 1 per update, 2 debug [0]"
    )
    add_model_options(parser)


def task_config(env_id: str, config: QBMConfig, width: int | None, height: int | None) -> QBMConfig:
    """``config`` on the lattice of task ``env_id``; a ``--width``/``--height`` that differs
    from it is an error (the task fixes the lattice)."""
    resolved, _, _ = resolve_task(env_id, config, None)
    for name, given in (("width", width), ("height", height)):
        fixed = getattr(resolved, name)
        if given is not None and given != fixed:
            raise ValueError(f"--{name} {given}: the task {env_id} fixes {name}={fixed}")
    return resolved


#: The options of ``qbm train`` that a tuned entry (:data:`agents.zoo.TUNED`) may set.
TUNABLE = (
    "n_envs",
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "clip_range",
    "ent_coef",
    "gamma",
    "gae_lambda",
    "hidden",
    "warm_start",
    "warm_start_episodes",
    "warm_start_scale",
)


def tuned_keywords(args: argparse.Namespace) -> tuple[dict[str, Any], str]:
    """The :func:`train` keywords of the hyperparameters, and where they come from.

    With ``--env`` (and without ``--no-tuned``) the task's tuned entry for ``--algo``
    (:func:`agents.zoo.hyperparameters_for`), then every option given on the command line
    over it; the rest are :func:`train`'s defaults.
    """
    from agents.zoo import hyperparameters_for

    tuned: dict[str, Any] = {}
    if args.env is not None and not args.no_tuned:
        tuned = hyperparameters_for(args.env, args.algo)
    given = {k: getattr(args, k) for k in TUNABLE if getattr(args, k) is not None}
    source = f"agents.zoo.TUNED[{args.env!r}][{args.algo!r}]" if tuned else "defaults"
    if given:
        source += " and the command line"
    return {**tuned, **given}, source


def run_from_args(args: argparse.Namespace) -> int:
    """Train (and evaluate) as the parsed options say; 2 with a one-line message on bad input."""
    from qbm_env.cli import config_from_args

    try:
        config = config_from_args(args)
        if args.env is not None:
            config = task_config(args.env, config, args.width, args.height)
        elif args.width is None and args.height is None:
            config = config.replace(width=16, height=16)
        seeds = parse_seeds(args.eval_seeds, "--eval-seeds")
        checks.integer("jobs", args.jobs, 1)
        keywords, source = tuned_keywords(args)
        eval_folder = Path(args.run_dir) / "eval"
        if not args.no_eval and (eval_folder.is_symlink() or eval_folder.is_file()):
            raise ValueError(f"{eval_folder}: is a link or a file; the evaluation writes there")
        path = train(
            config,
            args.run_dir,
            algo=args.algo,
            observation=args.observation,
            timesteps=args.timesteps,
            seed=args.seed,
            vec=args.vec,
            policy=args.policy,
            reward=args.reward,
            capacity=args.capacity,
            k=args.k,
            verbose=args.verbose,
            torch_threads=args.torch_threads,
            env_id=args.env,
            shaping=args.shaping,
            hyperparameters_source=source,
            **keywords,
        )
        if args.no_eval:
            print(f"saved {path}")
            return 0
        figure = figure_possible("qbm train", "eval/cracks.png")
        rows = evaluate(path, config, seeds, jobs=args.jobs, figure=figure, progress=True)
    except ModuleNotFoundError as exc:
        print(f"qbm train: {missing_extra(exc)}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"qbm train: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(rows))
    print(f"saved {path} and {path.parent / 'eval'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agents.train", description=__doc__.split("\n")[0]
    )
    configure_parser(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
