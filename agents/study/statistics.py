"""The study's numbers: per-task rows of means, paired differences and their intervals."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from agents.compare import COLUMNS
from agents.study.config import EXTREMAL, Study, Task
from agents.study.store import lattice_group
from qbm_env.envs.rewards import reward_weights


def mean_ci(values: Sequence[Any]) -> tuple[float, float, int]:
    """Mean, half-width of the 95% t-interval and count of the finite values."""
    from scipy import stats

    x = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))])
    if len(x) == 0:
        return math.nan, math.nan, 0
    if len(x) == 1:
        return float(x[0]), math.nan, 1
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return float(x.mean()), half, len(x)


def episode_return(rec: Mapping[str, Any], reward: str) -> float:
    """An episode's return under a reward preset, from its summed reward components."""
    weights = reward_weights(reward)
    return float(sum(weights[k] * v for k, v in rec["components"].items()))


def metric_value(rec: Mapping[str, Any], key: str, reward: str) -> Any:
    return episode_return(rec, reward) if key == "return" else rec.get(key)


def policy_episodes(
    study: Study, task: Task, records: Sequence[dict[str, Any]]
) -> tuple[dict[str, dict[int, dict[str, Any]]], list[str]]:
    """A task's episodes by policy and held-out seed, and the table's order of the policies.

    A pooled agent (its name without ``/sN``, when more than one training has episodes)
    maps each seed to ``{"pooled": [the trainings' records]}``.
    """
    group = lattice_group(task.config)
    baselines = study.baselines_of(task)
    seeds = set(study.eval_seeds_of(task))
    by_policy: dict[str, dict[int, dict[str, Any]]] = {}
    for r in records:
        if r["seed"] not in seeds:
            continue
        if (r["group"] == group and r["spec"] in baselines) or (r["group"] == task.name):
            by_policy.setdefault(r["policy"], {})[r["seed"]] = r
    # only the agents the config trains on this task (a folder may hold runs of an agent
    # taken off it since)
    agents = study.agents_of(task)
    order = list(baselines) + list(task.references)
    for agent in agents:
        order += [f"{agent.name}/s{s}" for s in study.train_seeds_of(task, agent)] + [agent.name]
    for agent in agents:
        runs = [by_policy.get(f"{agent.name}/s{s}", {}) for s in study.train_seeds_of(task, agent)]
        if sum(bool(run) for run in runs) > 1:
            pooled: dict[int, list[dict[str, Any]]] = {}
            for run in runs:
                for seed, rec in run.items():
                    pooled.setdefault(seed, []).append(rec)
            by_policy[agent.name] = {s: {"pooled": recs} for s, recs in pooled.items()}
    return by_policy, order


def learned_names(study: Study) -> set[str]:
    """The policy names of the learned rows: each agent pooled and each of its trainings."""
    return {a.name for a in study.agents} | {
        f"{a.name}/s{s}" for a in study.agents for s in study.all_train_seeds()
    }


def task_rows(
    study: Study, task: Task, records: Sequence[dict[str, Any]]
) -> tuple[list[dict[str, Any]], str]:
    """Rows of a task's table (every policy and the pooled agents) and the D_f fit range."""
    by_policy, order = policy_episodes(study, task, records)
    extremal = by_policy.get(EXTREMAL, {})
    learned = learned_names(study)
    best = best_fixed_policy(by_policy, [n for n in order if n not in learned], task.reward)
    rows = []
    ranges = set()
    for name in order:
        eps = by_policy.get(name)
        if not eps:
            continue
        pooled_rows = any("pooled" in rec for rec in eps.values())
        runs = (
            len({r["policy"] for rec in eps.values() for r in rec["pooled"]}) if pooled_rows else 1
        )
        row: dict[str, Any] = {"policy": name, "n": len(eps), "runs": runs, "best": best}
        for key, _ in COLUMNS:
            if pooled_rows:
                # a pooled agent: t-interval over its trainings of each one's mean over the
                # held-out seeds (the lattice noise is inside each run's mean)
                m, half, n = run_mean_ci(_run_matrix(eps, key, task.reward))
                d, dhalf, dn = run_mean_ci(_run_matrix(eps, key, task.reward, extremal))
            else:
                per_seed = {s: _value(rec, key, task.reward) for s, rec in eps.items()}
                m, half, n = mean_ci(list(per_seed.values()))
                d, dhalf, dn = mean_ci(_paired(per_seed, extremal, key, task.reward))
            row[key], row[key + "_ci"], row[key + "_n"] = m, half, n
            row["d_" + key], row["d_" + key + "_ci"], row["d_" + key + "_n"] = d, dhalf, dn
        # the optimality gap (or the gap to the planner, or to the best fixed policy): the
        # return minus the reference's on the same seeds, by the same method as the rest
        for spec in dict.fromkeys([*task.references, "best"]):
            ref = best if spec == "best" else spec
            ref_eps = by_policy.get(ref, {}) if ref is not None else {}
            if pooled_rows:
                g, ghalf, gn = run_mean_ci(_run_matrix(eps, "return", task.reward, ref_eps))
            else:
                mine = {s: _value(rec, "return", task.reward) for s, rec in eps.items()}
                g, ghalf, gn = mean_ci(_paired(mine, ref_eps, "return", task.reward))
            row["gap_" + spec], row["gap_" + spec + "_ci"], row["gap_" + spec + "_n"] = g, ghalf, gn
        for rec in eps.values():
            for r in rec.get("pooled", [rec]):
                if r.get("D_f_range") is not None:
                    ranges.add(tuple(r["D_f_range"]))
        rows.append(row)
    fit = ", ".join(f"s = {a:g}..{b:g}" for a, b in sorted(ranges)) or "n/a"
    return rows, fit


def _paired(
    mine: Mapping[int, float | None], ref: Mapping[int, Mapping[str, Any]], key: str, reward: str
) -> list[float]:
    """``mine`` minus the reference's metric, seed by seed, where both exist."""
    out = []
    for s, value in mine.items():
        other = metric_value(ref[s], key, reward) if s in ref else None
        if value is not None and other is not None:
            out.append(value - float(other))
    return out


def best_fixed_policy(
    by_policy: Mapping[str, Mapping[int, Mapping[str, Any]]], names: Sequence[str], reward: str
) -> str | None:
    """The baseline or reference (not a learned policy) with the highest mean return."""
    means = {}
    for name in names:
        values = [episode_return(r, reward) for r in by_policy.get(name, {}).values()]
        if values:
            means[name] = float(np.mean(values))
    return max(means, key=means.__getitem__) if means else None


def run_mean_ci(values: np.ndarray) -> tuple[float, float, int]:
    """Mean and 95% t-interval over the trainings of a ``(trainings, seeds)`` array.

    Each training's mean over its finite cells (its held-out seeds) is one sample; the
    interval is the t-interval of those means (``runs - 1`` degrees of freedom), so its
    width comes from the spread between trainings, with the lattice-seed noise inside each
    training's mean. Returns ``(mean, half-width, trainings with a finite mean)``; with one
    training the half-width is NaN.
    """
    x = np.asarray(values, dtype=float)
    finite = np.isfinite(x)
    counts = finite.sum(axis=1)
    means = np.where(finite, x, 0.0).sum(axis=1)[counts > 0] / counts[counts > 0]
    m, half, n = mean_ci(list(means))
    return m, half, n


BOOTSTRAP_SAMPLES = 4000


def two_level_ci(values: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """Mean of a ``(trainings, evaluation seeds)`` array and the half-width of its 95% interval.

    The interval is that of a two-level bootstrap: the trainings are resampled, then the
    evaluation seeds (shared by every training), and the mean over the resampled cells (NaN:
    missing) is taken each time; half the width between the 2.5% and 97.5% quantiles is
    returned. So the interval includes the spread between training seeds, which an interval
    over the evaluation seeds of the per-seed means leaves out. Fixed generator seed:
    reproducible.
    """
    x = np.asarray(values, dtype=float)
    if not np.isfinite(x).any():
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    n_runs, n_seeds = x.shape
    runs = rng.integers(0, n_runs, (BOOTSTRAP_SAMPLES, n_runs))
    seeds = rng.integers(0, n_seeds, (BOOTSTRAP_SAMPLES, n_seeds))
    cells = x[runs[:, :, None], seeds[:, None, :]].reshape(BOOTSTRAP_SAMPLES, -1)
    finite = np.isfinite(cells)
    counts = finite.sum(axis=1)
    means = np.where(finite, cells, 0.0).sum(axis=1)[counts > 0] / counts[counts > 0]
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(np.nanmean(x)), float(hi - lo) / 2


def _run_matrix(
    eps: Mapping[int, Mapping[str, Any]],
    key: str,
    reward: str,
    minus: Mapping[int, Mapping[str, Any]] | None = None,
) -> np.ndarray:
    """A pooled agent's metric as a ``(trainings, evaluation seeds)`` array (NaN: missing).

    ``minus``: the records of the policy to subtract on the same seeds (paired differences).
    """
    seeds = sorted(eps)
    labels = sorted({r["policy"] for s in seeds for r in eps[s]["pooled"]})
    out = np.full((len(labels), len(seeds)), np.nan)
    for j, s in enumerate(seeds):
        ref = None
        if minus is not None:
            ref = metric_value(minus[s], key, reward) if s in minus else None
            if ref is None or not math.isfinite(float(ref)):
                continue
        for r in eps[s]["pooled"]:
            v = metric_value(r, key, reward)
            if v is not None and math.isfinite(float(v)):
                offset = float(ref) if ref is not None else 0.0
                out[labels.index(r["policy"]), j] = float(v) - offset
    return out


def _value(rec: Mapping[str, Any], key: str, reward: str) -> float | None:
    """A metric of one seed; a pooled entry (several training seeds) is their mean."""
    recs = rec.get("pooled", [rec])
    vals = [metric_value(r, key, reward) for r in recs]
    vals = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else None


#: Level below which a task's trainings of an agent are said to disagree
#: (:func:`training_disagreement`): such rows get more training seeds in the config.
DISAGREE_P = 0.01


def training_disagreement(returns: np.ndarray) -> tuple[float, float]:
    """F statistic and p-value of the training seed's effect on the return.

    ``returns`` is ``(trainings, lattices)``: every training played on the same held-out
    lattices. The two-way analysis of variance without replication (lattices as blocks,
    which removes the lattice-to-lattice spread that all trainings share) tests whether the
    trainings' means differ by more than their lattice noise allows; a small p says the
    trainings disagree, so the pooled row needs more of them. ``(nan, nan)`` with fewer
    than two trainings or lattices; ``(inf, 0)`` if they differ without any noise.
    """
    from scipy import stats

    x = np.asarray(returns, dtype=float)
    k, n = x.shape
    if k < 2 or n < 2:
        return math.nan, math.nan
    grand = x.mean()
    between = n * ((x.mean(axis=1) - grand) ** 2).sum() / (k - 1)
    residual = x - x.mean(axis=1, keepdims=True) - x.mean(axis=0, keepdims=True) + grand
    noise = (residual**2).sum() / ((k - 1) * (n - 1))
    scale = max(1.0, float(np.abs(x).max()))
    if noise <= 1e-24 * scale**2:
        return (math.inf, 0.0) if between > 1e-24 * scale**2 else (math.nan, math.nan)
    f = float(between / noise)
    return f, float(stats.f.sf(f, k - 1, (k - 1) * (n - 1)))


def disagreement_rows(
    study: Study, task: Task, records: Sequence[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Per agent of ``task`` with two or more complete trainings: their count, the range of
    their mean returns, and :func:`training_disagreement` on the held-out lattices."""
    by_policy, _ = policy_episodes(study, task, records)
    seeds = study.eval_seeds_of(task)
    out = []
    for agent in study.agents_of(task):
        pooled = by_policy.get(agent.name, {})
        if len(pooled) != len(seeds):
            continue  # no training has played every held-out lattice
        x = _run_matrix(pooled, "return", task.reward)
        x = x[~np.isnan(x).any(axis=1)]  # the complete trainings
        if len(x) < 2:
            continue
        f, p = training_disagreement(x)
        means = x.mean(axis=1)
        out.append(
            {
                "task": task.name,
                "agent": agent.name,
                "runs": len(x),
                "low": float(means.min()),
                "high": float(means.max()),
                "F": f,
                "p": p,
                "disagree": bool(p < DISAGREE_P),
            }
        )
    return out
