"""Scores normalised per task and aggregated across tasks with ``rliable`` (Agarwal et al. 2021).

Per task, a return ``R`` becomes the score ``(R - low) / (high - low)``: ``low`` is the mean
return of ``random`` on the held-out seeds (of the weakest baseline where the task has no
``random``), ``high`` that of the task's reference answer (its first reference policy;
``extremal`` where it has none, which is the optimum of ``regret``). A learned agent has one
score per training (its mean over the held-out seeds); a fixed policy has one score per
task. Across the tasks where an agent has at least two trainings evaluated (each agent over
its own tasks, each comparison over the tasks both sides have), ``rliable`` gives the IQM,
the mean and the optimality gap (the mean shortfall below 1) with stratified bootstrap
intervals over the trainings, the probability that each agent improves on ``extremal`` and
on each other agent, and the performance profiles (the fraction of (training, task) scores
above a threshold).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from agents.study.config import EXTREMAL, Study
from agents.study.statistics import episode_return, policy_episodes

#: Bootstrap resamplings of every interval (rliable's stratified bootstrap, fixed seed).
REPS = 2000
#: The seed of the bootstrap: rliable 1.2's stratified bootstrap draws its indices from
#: NumPy's global generator (``np.random.choice``) whatever ``random_state`` it is given, so
#: :func:`aggregate` seeds that generator for its own calls and restores it afterwards.
BOOTSTRAP_SEED = 0
RANDOM = "random"


@contextmanager
def _global_numpy_seeded(seed: int) -> Iterator[None]:
    state = np.random.get_state()  # noqa: NPY002 (rliable draws from the global generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def task_scale(
    study: Study, task: Any, by_policy: Mapping[str, Any]
) -> tuple[float, float, str, str]:
    """``(low, high, low policy, high policy)`` of a task's normalised score (NaN: missing)."""

    def mean_return(name: str) -> float:
        eps = by_policy.get(name, {})
        values = [episode_return(r, task.reward) for r in eps.values() if "pooled" not in r]
        return float(np.mean(values)) if values else math.nan

    baselines = study.baselines_of(task)
    if RANDOM in baselines:
        low_name = RANDOM
    else:
        means = {b: mean_return(b) for b in baselines}
        finite = {b: m for b, m in means.items() if math.isfinite(m)}
        low_name = min(finite, key=finite.__getitem__) if finite else baselines[0]
    # the reference answer: the task's first reference, else its best fixed policy (extremal
    # on regret, whose optimum it is; smallest_threshold on a strength task without one)
    high_name = task.references[0] if task.references else EXTREMAL
    if not task.references:
        fixed = [b for b in baselines if math.isfinite(mean_return(b))]
        high_name = max(fixed, key=mean_return) if fixed else EXTREMAL
    return mean_return(low_name), mean_return(high_name), low_name, high_name


def score_matrices(
    study: Study, records: Sequence[dict[str, Any]]
) -> tuple[dict[str, np.ndarray], list[str], dict[str, Any]]:
    """Normalised scores: ``{policy: (runs, tasks)}``, the tasks used and each task's scale.

    Learned agents have one row per training (the first ``runs`` trainings of each task,
    ``runs`` the fewest any agent has on any task it is scored on), NaN in the columns of the
    tasks where an agent has fewer than two trainings evaluated (or does not train: its
    ``tasks``); ``extremal`` has one row. A task is used where its scale is finite and some
    agent has at least two trainings evaluated.
    """
    scales: dict[str, Any] = {}
    per_task: dict[str, dict[str, list[float]]] = {}
    for task in study.tasks:
        by_policy, _ = policy_episodes(study, task, records)
        low, high, low_name, high_name = task_scale(study, task, by_policy)
        scales[task.name] = {
            "low": low,
            "high": high,
            "low_policy": low_name,
            "high_policy": high_name,
        }
        if not (math.isfinite(low) and math.isfinite(high)) or high == low:
            continue
        scores: dict[str, list[float]] = {}
        for agent in study.agents_of(task):
            runs = []
            for seed in study.train_seeds_of(task, agent):
                eps = by_policy.get(f"{agent.name}/s{seed}", {})
                if len(eps) == len(study.eval_seeds_of(task)):
                    ret = np.mean([episode_return(r, task.reward) for r in eps.values()])
                    runs.append((ret - low) / (high - low))
            if len(runs) >= 2:
                scores[agent.name] = runs
        if not scores:
            continue
        eps = by_policy.get(EXTREMAL, {})
        if eps:
            ret = np.mean([episode_return(r, task.reward) for r in eps.values()])
            scores[EXTREMAL] = [(ret - low) / (high - low)]
        per_task[task.name] = scores
    tasks = [t.name for t in study.tasks if t.name in per_task]
    if not tasks:
        return {}, [], scales
    n_runs = min(len(v) for t in tasks for k, v in per_task[t].items() if k != EXTREMAL)
    out = {}
    for a in study.agents:
        if any(a.name in per_task[t] for t in tasks):
            out[a.name] = np.array(
                [
                    [per_task[t].get(a.name, [math.nan] * n_runs)[r] for t in tasks]
                    for r in range(n_runs)
                ]
            )
    if all(EXTREMAL in per_task[t] for t in tasks):
        out[EXTREMAL] = np.array([[per_task[t][EXTREMAL][0] for t in tasks]])
    return out, tasks, scales


def _columns(*matrices: np.ndarray) -> np.ndarray:
    """The task columns where every matrix has scores (an agent may skip tasks)."""
    keep = np.ones(matrices[0].shape[1], dtype=bool)
    for m in matrices:
        keep &= np.isfinite(m).all(axis=0)
    return keep


def aggregate(scores: Mapping[str, np.ndarray], tasks: Sequence[str] = ()) -> dict[str, Any]:
    """IQM, mean and optimality gap (point and 95% interval) per policy, over the tasks it
    has scores on, and the probabilities of improvement over the tasks both policies have,
    from ``rliable``'s stratified bootstrap."""
    with _global_numpy_seeded(BOOTSTRAP_SEED), warnings.catch_warnings():
        # arch (rliable's bootstrap) deprecates the RandomState that rliable 1.2 hands it
        warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
        return _aggregate(scores, tasks)


def _aggregate(scores: Mapping[str, np.ndarray], tasks: Sequence[str]) -> dict[str, Any]:
    from rliable import library as rly
    from rliable import metrics

    def three(x: np.ndarray) -> np.ndarray:
        return np.array(
            [
                metrics.aggregate_iqm(x),
                metrics.aggregate_mean(x),
                metrics.aggregate_optimality_gap(x),
            ]
        )

    names = list(tasks) or [str(i) for i in range(next(iter(scores.values())).shape[1])]
    own = {name: m[:, _columns(m)] for name, m in scores.items()}
    points, intervals = rly.get_interval_estimates(
        own, three, reps=REPS, random_state=np.random.RandomState(0)
    )
    table = {}
    for name in scores:
        p, ci = points[name], intervals[name]
        table[name] = {
            "runs": int(scores[name].shape[0]),
            "tasks": [t for t, k in zip(names, _columns(scores[name]), strict=True) if k],
            **{
                key: {"point": float(p[i]), "low": float(ci[0, i]), "high": float(ci[1, i])}
                for i, key in enumerate(("iqm", "mean", "optimality_gap"))
            },
        }
    learned = [n for n in scores if n != EXTREMAL]
    pairs = {}
    for x in learned:
        for y in [*([EXTREMAL] if EXTREMAL in scores else []), *[o for o in learned if o != x]]:
            keep = _columns(scores[x], scores[y])
            if keep.any():
                pairs[f"{x},{y}"] = (scores[x][:, keep], scores[y][:, keep])
    improvement = {}
    if pairs:
        p, ci = rly.get_interval_estimates(
            pairs,
            metrics.probability_of_improvement,
            reps=REPS,
            random_state=np.random.RandomState(0),
        )
        for key in pairs:
            x, y = key.split(",")
            keep = _columns(scores[x], scores[y])
            improvement[key] = {
                "x": x,
                "y": y,
                "tasks": [t for t, k in zip(names, keep, strict=True) if k],
                "point": float(np.squeeze(p[key])),
                "low": float(np.squeeze(ci[key][0])),
                "high": float(np.squeeze(ci[key][1])),
            }
    return {"aggregate": table, "improvement": improvement}


def aggregate_markdown(
    result: Mapping[str, Any], tasks: Sequence[str], scales: Mapping[str, Any]
) -> str:
    """The aggregate's tables (normalised scales, IQM/mean/gap, probability of improvement)."""
    out = ["*normalised score per task: 0 = low policy's mean return, 1 = high policy's*\n"]
    out.append("| task | low (score 0) | high (score 1) | low return | high return |")
    out.append("| --- | --- | --- | --- | --- |")
    for name, s in scales.items():
        out.append(
            f"| {name} | {s['low_policy']} | {s['high_policy']} | {_num(s['low'])} "
            f"| {_num(s['high'])} |"
        )
    out.append("")
    if not tasks:
        out.append("No task has two or more evaluated trainings of an agent yet.\n")
        return "\n".join(out)
    out.append(
        f"*aggregate over {len(tasks)} task(s) ({', '.join(tasks)}), point estimate "
        f"[95% stratified bootstrap interval, {REPS} resamplings]*\n"
    )
    out.append("| policy | runs | tasks | IQM | mean | optimality gap |")
    out.append("| --- | --- | --- | --- | --- | --- |")
    for name, row in result["aggregate"].items():
        cells = [
            f"{_num(row[k]['point'])} [{_num(row[k]['low'])}, {_num(row[k]['high'])}]"
            for k in ("iqm", "mean", "optimality_gap")
        ]
        used = len(row.get("tasks", tasks))
        out.append(f"| {name} | {row['runs']} | {used} | " + " | ".join(cells) + " |")
    out.append("")
    if result["improvement"]:
        out.append("*probability of improvement P(X > Y), point [95% interval]*\n")
        out.append("| X | Y | tasks | P(X > Y) |")
        out.append("| --- | --- | --- | --- |")
        for row in result["improvement"].values():
            out.append(
                f"| {row['x']} | {row['y']} | {len(row.get('tasks', tasks))} "
                f"| {_num(row['point'])} "
                f"[{_num(row['low'])}, {_num(row['high'])}] |"
            )
        out.append("")
    return "\n".join(out)


def _num(value: float) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.3f}" if abs(value) < 100 else f"{value:.1f}"


def save_profiles(scores: Mapping[str, np.ndarray], path: Path) -> None:
    """Performance profiles (fraction of runs x tasks with score > tau) with 95% bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    from qbm_env import plot

    scores = {name: m[:, _columns(m)] for name, m in scores.items()}
    lo = min(float(v.min()) for v in scores.values())
    hi = max(float(v.max()) for v in scores.values())
    taus = np.linspace(min(lo, 0.0) - 0.05, max(hi, 1.0) + 0.05, 101)
    profiles, bands = rly.create_performance_profile(dict(scores), taus, reps=REPS)
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    for i, name in enumerate(scores):
        ax.plot(taus, profiles[name], color=f"C{i}", lw=1.5, label=name)
        ax.fill_between(taus, bands[name][0], bands[name][1], color=f"C{i}", alpha=0.2)
    ax.set_xlabel("normalised score tau")
    ax.set_ylabel("fraction of runs x tasks with score > tau")
    ax.legend(fontsize=7)
    fig.tight_layout()
    plot.save_figure(fig, path, dpi=100)
    plt.close(fig)
