"""Hyperparameter search with Optuna, the way RL Baselines3 Zoo tunes (TPE and median pruning).

``python -m agents.tune --env QBM-Strength-32x32-v0 --trials 12 --timesteps 10000
--out runs/tune/strength32`` runs ``--trials`` trainings of :func:`agents.train.train` on the
task, each with hyperparameters drawn by Optuna's TPE sampler from :func:`sample` (the search
space, :data:`SPACE`), and scores each by the **mean undiscounted return of the task's reward**
(shaping left out) of its deterministic policy on the validation seeds (default
:data:`VALIDATION_SEEDS`: apart from the held-out evaluation seeds 100000-100029 of the study,
from the demonstrations of :mod:`agents.warmstart` at 500000 and up, and from the training
envs' first realizations ``seed, seed + 1, ...``). As in rl-zoo3, each training is evaluated
``--evaluations`` times on its way and stopped early when the median pruner says its
intermediate value is below the median of the earlier trials at the same step.

Fixed options (``--warm-start`` with ``--warm-start-episodes`` and ``--warm-start-scale``,
``--algo``, ``--observation``, ``--shaping``, ``--n-envs``) hold for every trial. Into
``--out`` go ``trials.json`` (the search space, the fixed options, and every trial: number,
state, parameters, intermediate and final values, CPU time), ``trials.csv`` (one row per
trial), ``best.json`` (the best trial's :func:`agents.train.train` keywords, the form
:mod:`agents.zoo` checks in), ``sampler.pkl`` (the sampler with its random state) and the
trainings under ``trial_NNN/``; all written through :func:`qbm_env.files.atomic_write` after
every trial. Running the command again on the same folder resumes: the recorded trials are
given back to the pickled sampler and only the missing ones run, drawn as an uninterrupted
search would draw them. The first trial is always the defaults of ``qbm train`` (an enqueued
trial), so the table shows whether the search beats them.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.compare import parse_seeds
from qbm_env.config import QBMConfig
from qbm_env.envs.qbm import QBMEnv
from qbm_env.files import atomic_write, output_folder

#: Validation seeds of the trials (see the module docstring).
VALIDATION_SEEDS = tuple(range(200_000, 200_005))
#: The sampler's pickled state in a tuning folder (:func:`_save_sampler`).
SAMPLER_FILE = "sampler.pkl"
#: The search space: name -> choices (categorical, as rl-zoo3's PPO sampler) or
#: ``("log", low, high)`` (log-uniform).
SPACE: dict[str, Any] = {
    "learning_rate": ("log", 1e-5, 2e-3),
    "clip_range": (0.05, 0.1, 0.2, 0.3),
    "n_epochs": (1, 3, 5, 10),
    "ent_coef": (0.0, 1e-4, 1e-3, 1e-2),
    "n_steps": (64, 128, 256),
    "gae_lambda": (0.9, 0.95, 0.98, 1.0),
}
#: The defaults of ``qbm train`` in the space's keys: the first (enqueued) trial.
DEFAULTS: dict[str, Any] = {
    "learning_rate": 6e-4,
    "clip_range": 0.2,
    "n_epochs": 5,
    "ent_coef": 0.0,
    "n_steps": 64,
    "gae_lambda": 0.95,
}


def _optuna() -> Any:
    try:
        import optuna
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(
            "optuna is not installed; tuning needs the tune extra: pip install 'qbm_env[tune]'",
            name="optuna",
        ) from exc
    return optuna


def distributions() -> dict[str, Any]:
    """:data:`SPACE` as Optuna distributions."""
    optuna = _optuna()
    out: dict[str, Any] = {}
    for name, spec in SPACE.items():
        if spec[0] == "log":
            out[name] = optuna.distributions.FloatDistribution(spec[1], spec[2], log=True)
        else:
            out[name] = optuna.distributions.CategoricalDistribution(list(spec))
    return out


def sample(trial: Any) -> dict[str, Any]:
    """The :func:`agents.train.train` keywords of one trial, drawn from :data:`SPACE`."""
    params: dict[str, Any] = {}
    for name, spec in SPACE.items():
        if spec[0] == "log":
            params[name] = trial.suggest_float(name, spec[1], spec[2], log=True)
        else:
            params[name] = trial.suggest_categorical(name, list(spec))
    return params


def policy_return(
    model: Any,
    algo: str,
    config: QBMConfig,
    env_options: dict[str, Any],
    reward: str,
    seeds: Sequence[int],
) -> float:
    """Mean undiscounted return under ``reward`` of ``model``'s deterministic policy."""
    options = {**env_options, "reward": reward, "metrics": ()}
    returns = []
    for seed in seeds:
        env = QBMEnv.from_config(config, **options)
        obs, _ = env.reset(seed=seed)
        total = 0.0
        while True:
            if algo == "maskable_ppo":
                action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
            else:
                action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = env.step(int(np.asarray(action).item()))
            total += float(r)
            if terminated or truncated:
                break
        returns.append(total)
    return float(np.mean(returns))


def _callback(trial: Any, every: int, total: int, score: Any) -> Any:
    """An SB3 callback that reports ``score(model)`` to ``trial`` every ``every`` steps before
    step ``total`` (the final model is scored apart) and stops the training when the pruner
    says so (rl-zoo3's ``TrialEvalCallback``)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Report(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = every
            self.pruned = False

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next or self.next >= total:
                return True
            self.next += every
            trial.report(score(self.model), self.num_timesteps)
            self.pruned = bool(trial.should_prune())
            return not self.pruned

    return Report()


def _record(trial: Any) -> dict[str, Any]:
    return {
        "number": trial.number,
        "state": trial.state.name,
        "params": trial.params,
        "value": trial.value,
        "intermediate": {str(k): v for k, v in sorted(trial.intermediate_values.items())},
        "cpu_time": trial.user_attrs.get("cpu_time"),
        "timesteps": trial.user_attrs.get("timesteps"),
    }


def _restore(optuna: Any, study: Any, recorded: list[dict[str, Any]]) -> None:
    dists = distributions()
    for rec in recorded:
        if rec["state"] not in ("COMPLETE", "PRUNED"):
            continue
        study.add_trial(
            optuna.trial.create_trial(
                params=rec["params"],
                distributions={k: dists[k] for k in rec["params"]},
                value=rec["value"] if rec["state"] == "COMPLETE" else None,
                intermediate_values={int(k): v for k, v in rec["intermediate"].items()},
                state=getattr(optuna.trial.TrialState, rec["state"]),
                user_attrs={"cpu_time": rec["cpu_time"], "timesteps": rec["timesteps"]},
            )
        )


def _save_sampler(out: Path, study: Any) -> None:
    """Pickle the sampler with the number of trials it has drawn (``sampler.pkl``).

    The sampler's random state is part of the search: a sampler made afresh on resume would
    draw again what the first trials drew (a resumed search would repeat them). Pickling it
    is how Optuna's FAQ makes a resumed search draw what an uninterrupted one would.
    Written before ``trials.json``.
    """
    import pickle

    with atomic_write(out / SAMPLER_FILE, "wb") as fh:
        pickle.dump({"trials": len(study.trials), "sampler": study.sampler}, fh)


def _load_sampler(out: Path, recorded: int) -> Any:
    """The sampler pickled after the last recorded trial (or after one more, whose record was
    not written: its draws are then skipped, none repeated); ``ValueError`` without one."""
    import pickle

    path = out / SAMPLER_FILE
    if not path.exists():
        raise ValueError(
            f"{out}: {recorded} trial(s) recorded without the sampler's state ({SAMPLER_FILE}, "
            "written since the tuner pickles its sampler); resumed, the search would draw "
            "its first trials again: use another --out"
        )
    with open(path, "rb") as fh:
        state = pickle.load(fh)
    if state["trials"] not in (recorded, recorded + 1):
        raise ValueError(
            f"{path}: the sampler's state follows {state['trials']} trial(s), trials.json "
            f"records {recorded}; use another --out"
        )
    return state["sampler"]


def _best_and_defaults(
    trials: Sequence[dict[str, Any]],
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The completed trial of the highest value and the completed defaults trial (None
    where there is none), from recorded trials."""
    done = [t for t in trials if t["state"] == "COMPLETE"]
    best = max(done, key=lambda t: t["value"]) if done else None
    return best, next((t for t in done if t["params"] == DEFAULTS), None)


def save(out: Path, header: dict[str, Any], study: Any) -> dict[str, Any] | None:
    """Write ``trials.json``, ``trials.csv`` and ``best.json``; returns the best entry."""
    trials = [_record(t) for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    with atomic_write(out / "trials.json") as fh:
        fh.write(json.dumps({**header, "trials": trials}, indent=2) + "\n")
    with atomic_write(out / "trials.csv") as fh:
        writer = csv.writer(fh)
        writer.writerow(["number", "state", "value", *SPACE, "timesteps", "cpu_time"])
        for t in trials:
            writer.writerow(
                [t["number"], t["state"], t["value"]]
                + [t["params"].get(k) for k in SPACE]
                + [t["timesteps"], t["cpu_time"]]
            )
    best, default = _best_and_defaults(trials)
    if best is None:
        return None
    entry = {
        "env_id": header["env_id"],
        "algo": header["fixed"]["algo"],
        "keywords": {**header["fixed"], **best["params"]},
        "trial": best["number"],
        "value": best["value"],
        "defaults_value": None if default is None else default["value"],
        "validation_seeds": header["validation_seeds"],
    }
    with atomic_write(out / "best.json") as fh:
        fh.write(json.dumps(entry, indent=2) + "\n")
    return entry


def report(out: str | Path) -> str:
    """The search in ``out`` as markdown: one row per recorded trial (its parameters, the
    validation return at each evaluation and at the end, its state and CPU time), the best
    trial and the defaults' value. Raises ``ValueError`` when ``out`` holds no search."""
    path = Path(out) / "trials.json"
    try:
        record = json.loads(path.read_bytes())
        trials = record["trials"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no search recorded there ({exc})") from None
    steps = sorted({int(k) for t in trials for k in t["intermediate"]})
    head = ["trial", "state", *SPACE, *(f"at {s}" for s in steps), "CPU s"]
    lines = [
        f"{record['env_id']}, fixed {json.dumps(record['fixed'])}: {len(trials)} trial(s) of "
        f"{record['timesteps']} env steps, scored by the {record['objective']} on "
        f"validation seeds {record['validation_seeds'][0]}-{record['validation_seeds'][-1]} "
        f"({record['sampler']}, {record['pruner']}).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for t in trials:
        row = [str(t["number"]) + (" (defaults)" if t["params"] == DEFAULTS else ""), t["state"]]
        row += [
            f"{t['params'][k]:.3g}" if isinstance(t["params"][k], float) else str(t["params"][k])
            for k in SPACE
        ]
        row += [
            "" if t["intermediate"].get(str(s)) is None else f"{t['intermediate'][str(s)]:.4g}"
            for s in steps
        ]
        row.append("" if t.get("cpu_time") is None else f"{t['cpu_time']:.0f}")
        lines.append("| " + " | ".join(row) + " |")
    best, default = _best_and_defaults(trials)
    if best is not None:
        done = sum(t["state"] == "COMPLETE" for t in trials)
        cpu = sum(float(t.get("cpu_time") or 0.0) for t in trials)
        lines += [
            "",
            f"Best: trial {best['number']}, {best['value']:.4g}"
            + ("" if default is None else f" (the defaults: {default['value']:.4g})")
            + f"; {done} completed, {len(trials) - done} pruned; {cpu:.0f} CPU s in all.",
        ]
    return "\n".join(lines) + "\n"


def tune(
    env_id: str,
    out: str | Path,
    trials: int = 12,
    timesteps: int = 10_000,
    evaluations: int = 2,
    validation_seeds: Sequence[int] = VALIDATION_SEEDS,
    seed: int = 0,
    fixed: dict[str, Any] | None = None,
    config: QBMConfig | None = None,
) -> dict[str, Any] | None:
    """Run (or resume) the search; returns the best entry (see :func:`save`).

    ``fixed`` are :func:`agents.train.train` keywords every trial shares (``algo``,
    ``warm_start``, ...); a key of :data:`SPACE` there is an error. ``env_id`` names a task
    (or ``"QBM-v0"``: ``config`` as given, with ``fixed["reward"]``). Trial ``i`` trains with
    seed ``seed``; the sampler is seeded with ``seed`` too.
    """
    from agents.train import env_options_for, resolve_task, train
    from agents.warmstart import check_warm_start
    from qbm_env.envs.rewards import reward_weights

    optuna = _optuna()
    fixed = {"algo": "maskable_ppo", **(fixed or {})}
    clash = sorted(set(fixed) & set(SPACE))
    if clash:
        raise ValueError(f"fixed={fixed!r}: {clash} are searched; fix them elsewhere")
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials={trials!r}: must be an integer >= 1")
    if not isinstance(evaluations, int) or evaluations < 1:
        raise ValueError(f"evaluations={evaluations!r}: must be an integer >= 1")
    base = config or QBMConfig()
    task_config, reward, _ = resolve_task(env_id, base, fixed.get("reward"))
    # what train() would refuse at the first trial is refused before the folder is made
    if fixed.get("shaping") and not reward_weights(reward).get("strength"):
        raise ValueError(f"shaping: the task's reward {reward!r} has no strength term to shape")
    check_warm_start(
        fixed.get("warm_start"), fixed.get("warm_start_episodes"), fixed.get("warm_start_scale")
    )
    env_options = env_options_for(
        fixed["algo"],
        fixed.get("observation"),
        reward,
        fixed.get("capacity"),
        fixed.get("k", 8),
    )
    run = output_folder(out, "tuning folder")
    header = {
        "env_id": env_id,
        "objective": f"mean undiscounted {reward!r} return of the deterministic policy",
        "validation_seeds": list(validation_seeds),
        "timesteps": timesteps,
        "evaluations": evaluations,
        "sampler": f"TPESampler(seed={seed}, n_startup_trials=4)",
        "pruner": "MedianPruner(n_startup_trials=3, n_warmup_steps=0)",
        "space": {k: list(v) for k, v in SPACE.items()},
        "defaults": DEFAULTS,
        "fixed": fixed,
        "seed": seed,
    }
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=4),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=0),
    )
    path = run / "trials.json"
    if path.exists():
        previous = json.loads(path.read_text())
        if {k: previous.get(k) for k in header} != header:
            raise ValueError(f"{path}: recorded for other settings; use another --out")
        _restore(optuna, study, previous["trials"])
        study.sampler = _load_sampler(run, len(study.trials))
    if not study.trials:
        study.enqueue_trial(DEFAULTS)

    def objective(trial: Any) -> float:
        params = sample(trial)
        cpu0 = time.process_time()

        def score(model: Any) -> float:
            return policy_return(
                model, fixed["algo"], task_config, env_options, reward, validation_seeds
            )

        report = _callback(trial, max(1, timesteps // evaluations), timesteps, score)
        path = train(
            base,
            run / f"trial_{trial.number:03d}",
            timesteps=timesteps,
            seed=seed,
            env_id=env_id,
            callbacks=[report],
            checkpoints=0,
            **fixed,
            **params,
        )
        trial.set_user_attr("cpu_time", time.process_time() - cpu0)
        trial.set_user_attr("timesteps", timesteps)
        if report.pruned:
            raise optuna.TrialPruned()
        from sb3_contrib import MaskablePPO
        from stable_baselines3 import PPO

        model = (MaskablePPO if fixed["algo"] == "maskable_ppo" else PPO).load(path, device="cpu")
        value = score(model)
        trial.report(value, timesteps)
        return value

    finished = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    for _ in range(max(0, trials - len(finished))):
        study.optimize(objective, n_trials=1)
        _save_sampler(run, study)
        save(run, header, study)
    return save(run, header, study)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Options of ``python -m agents.tune``, each checked as it is parsed."""
    from agents.choices import ALGOS
    from qbm_env.arguments import folder, integer, nonempty, number, seed

    parser.add_argument(
        "--env",
        type=nonempty("a task id"),
        default=None,
        help="a named task, e.g. QBM-Strength-32x32-v0 (required unless --report)",
    )
    parser.add_argument(
        "--report",
        action="store_true",
        help="print the search recorded in --out as a markdown table; no training",
    )
    parser.add_argument(
        "--algo", choices=list(ALGOS), default="maskable_ppo", help="maskable_ppo | ppo"
    )
    parser.add_argument(
        "--observation",
        choices=["interface", "image", "candidates"],
        default=None,
        help="interface | image | candidates",
    )
    parser.add_argument("--trials", type=integer(1), default=12, help="trials in all [12]")
    parser.add_argument(
        "--timesteps", type=integer(1), default=10_000, help="steps per trial [10000]"
    )
    parser.add_argument(
        "--evaluations", type=integer(1), default=2, help="validations per trial, for pruning [2]"
    )
    parser.add_argument(
        "--validation-seeds", default="200000-200004", help="validation seeds [200000-200004]"
    )
    parser.add_argument("--seed", type=seed, default=0, help="training and sampler seed [0]")
    parser.add_argument("--warm-start", default=None, help="a baseline cloned before PPO")
    parser.add_argument(
        "--warm-start-episodes",
        type=integer(1),
        default=None,
        help="demonstrations of --warm-start [train()'s 2]",
    )
    parser.add_argument(
        "--warm-start-scale",
        type=number(positive=True),
        default=None,
        help="sharpness of a closed-form --warm-start [30]",
    )
    parser.add_argument("--shaping", action="store_true", help="potential-based strength shaping")
    parser.add_argument("--n-envs", type=integer(1), default=4, help="training envs [4]")
    parser.add_argument(
        "--out", type=folder, required=True, help="output folder (resumed if it exists)"
    )


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m agents.tune``: one-line errors, exit status 2."""
    from qbm_env.arguments import Parser

    parser = Parser(prog="python -m agents.tune", description=__doc__.split("\n")[0])
    configure_parser(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.report:
        try:
            print(report(args.out), end="")
        except ValueError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
        return 0
    if args.env is None:
        parser.error("the following arguments are required: --env")
    fixed: dict[str, Any] = {"algo": args.algo, "n_envs": args.n_envs}
    if args.observation is not None:
        fixed["observation"] = args.observation
    if args.warm_start is not None:
        fixed["warm_start"] = args.warm_start
    for key in ("warm_start_episodes", "warm_start_scale"):
        if getattr(args, key) is not None:
            if args.warm_start is None:
                parser.error(f"--{key.replace('_', '-')} needs --warm-start")
            fixed[key] = getattr(args, key)
    if args.shaping:
        fixed["shaping"] = True
    try:
        validation_seeds = parse_seeds(args.validation_seeds)
        best = tune(
            args.env,
            args.out,
            trials=args.trials,
            timesteps=args.timesteps,
            evaluations=args.evaluations,
            validation_seeds=validation_seeds,
            seed=args.seed,
            fixed=fixed,
        )
    except ValueError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    except ModuleNotFoundError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    if best is None:
        print("no trial completed")
        return 1
    value = best["value"]
    print(f"best trial {best['trial']}: {value:.4g} (defaults: {best['defaults_value']})")
    print(json.dumps(best["keywords"]))
    return 0 if math.isfinite(value) else 1


if __name__ == "__main__":
    sys.exit(main())
