"""Which jobs are still to run, in the order the budget wants them, and how they run."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.study.config import Study
from agents.study.jobs import EpisodeJob, TrainJob, run_job
from agents.study.report import write_report
from agents.study.store import Costs, EpisodeStore, lattice_group
from qbm_env.files import folder_lock, output_folder


def plan_jobs(study: Study, out: Path, store: EpisodeStore) -> tuple[list[Any], list[Any]]:
    """The jobs still to run: (episode jobs, training jobs), in the config's priority order.

    Trainings go by priority (the task's plus the agent's, lower first), then seed by seed,
    each seed through the tasks and agents of that level in the config's order.
    """
    episode_jobs: list[EpisodeJob] = []
    # the reference answers first, then the baselines (each lattice's extremal rule first)
    for task in study.tasks:
        for spec in task.references:
            seeds = store.missing(task.name, spec, study.eval_seeds_of(task))
            if seeds:
                env = {"reward": task.reward}
                episode_jobs.append(
                    EpisodeJob(task.config.to_dict(), spec, spec, seeds, env, task.name)
                )
    # a baseline plays once per lattice, on the union of its tasks' held-out seeds
    wanted: dict[tuple[str, str], tuple[Any, set[int]]] = {}
    for task in study.tasks:
        group = lattice_group(task.config)
        for spec in study.baselines_of(task):
            _, seen = wanted.setdefault((group, spec), (task.config, set()))
            seen.update(study.eval_seeds_of(task))
    for (group, spec), (config, union) in wanted.items():
        seeds = store.missing(group, spec, [s for s in study.eval_seeds if s in union])
        if seeds:
            episode_jobs.append(EpisodeJob(config.to_dict(), spec, spec, seeds, {}, group))
    train_jobs: list[TrainJob] = []
    # seed-major, like the experiment runner: a run stopped early has every task's first
    # seeds rather than all seeds of the first task; the level of a (task, agent) pair is
    # the sum of their priorities
    pairs = [(t, a) for t in study.tasks for a in study.agents_of(t)]
    levels = sorted({t.priority + a.priority for t, a in pairs})
    for level, seed in [(lv, s) for lv in levels for s in study.all_train_seeds()]:
        for task, agent in [(t, a) for t, a in pairs if t.priority + a.priority == level]:
            if seed not in study.train_seeds_of(task, agent):
                continue
            run = out / task.name / "train" / f"{agent.name}-s{seed}"
            label = f"{agent.name}/s{seed}"
            seeds = store.missing(task.name, label, study.eval_seeds_of(task))
            trained = (run / "env_options.json").is_file() and (run / "training.json").is_file()
            if trained and not seeds:
                continue
            hyper = study.hyperparameters_of(task, agent)
            # the training reward (a shaped one, say) may differ; the evaluation reports the task's
            train_reward = hyper.pop("reward", task.reward)
            env = {"reward": task.reward}
            evaluation = EpisodeJob(
                task.config.to_dict(), f"sb3:{run / 'model.zip'}", label, seeds, env, task.name
            )
            train_jobs.append(
                TrainJob(
                    task.config.to_dict(),
                    str(run),
                    agent.algo,
                    agent.observation,
                    train_reward,
                    seed,
                    study.timesteps_of(task, agent),
                    hyper,
                    evaluation,
                )
            )
    return episode_jobs, train_jobs


def _chunks(job: EpisodeJob, size: int) -> list[EpisodeJob]:
    """Split an episode job into jobs of at most ``size`` seeds (for the workers' balance)."""
    return [
        EpisodeJob(job.config, job.spec, job.label, job.seeds[i : i + size], job.env, job.group)
        for i in range(0, len(job.seeds), size)
    ]


def run_study(
    study: Study,
    out: str | os.PathLike[str],
    *,
    workers: int | None = 1,
    scheduler: Any = None,
    stages: Sequence[str] = ("references", "train", "report"),
    chunk: int = 10,
    log: Any = None,
) -> dict[str, Any]:
    """Run what is not yet done of ``study`` into ``out``; returns the summary.

    ``stages``: ``"references"`` (baselines and reference policies), ``"train"`` (train
    and evaluate the agents), ``"report"`` (tables and figures).
    The summary's ``"failed"`` lists the jobs that failed (``label (group)``), which a
    later run retries.
    """
    log = log if log is not None else (lambda text: print(text, file=sys.stderr))
    out = output_folder(out, "--out")
    # one study process per folder: a second one (another stage, other tasks) is refused
    lock = folder_lock(out / LOCK_FILE, "qbm study")
    try:
        return _run_locked(study, out, workers, scheduler, stages, chunk, log)
    finally:
        os.close(lock)


#: The lock file of a study folder (held while a study process runs in it).
LOCK_FILE = ".study.lock"


def _run_locked(
    study: Study,
    out: Path,
    workers: int | None,
    scheduler: Any,
    stages: Sequence[str],
    chunk: int,
    log: Any,
) -> dict[str, Any]:
    from qbm_env.experiment.runner import _execute

    store = EpisodeStore(out / "episodes.jsonl")
    costs = Costs(out / "costs.json")
    clock = "thread" if scheduler is not None else "process"
    all_failed: list[str] = []
    for stage in ("references", "train"):
        if stage not in stages:
            continue
        episode_jobs, train_jobs = plan_jobs(study, out, store)
        jobs: list[Any]
        if stage == "references":
            jobs = [j for e in episode_jobs for j in _chunks(e, chunk)]
        else:
            jobs = train_jobs
        jobs = [_with_clock(j, clock) for j in jobs]
        if not jobs:
            continue
        log(f"agents.study: {stage}: {len(jobs)} job(s)")
        # the stage's wall time is added as each job ends (a stage stopped part way keeps
        # what its finished jobs took), the rest when the stage ends
        since = time.perf_counter()
        failed: list[str] = []
        for job, result in _execute(jobs, workers, scheduler, run_job):
            name = job.evaluation.label if isinstance(job, TrainJob) else job.label
            where = job.evaluation.group if isinstance(job, TrainJob) else job.group
            now = time.perf_counter()
            costs.add_wall(stage, now - since)
            since = now
            if isinstance(result, BaseException):
                failed.append(f"{name} ({where})")
                log(f"  failed: {name} ({where}): {type(result).__name__}: {result}")
                continue
            store.append(result["episodes"])
            costs.add(stage, result)
            log(f"  done: {name}: {len(result['episodes'])} episode(s)")
        costs.add_wall(stage, time.perf_counter() - since)
        if failed:
            log(f"agents.study: {stage}: {len(failed)} job(s) failed; run again to retry them")
        all_failed += failed
    summary: dict[str, Any] = {}
    if "report" in stages:
        summary = write_report(study, out, store.records, costs.data, log)
    summary["failed"] = all_failed
    return summary


def _with_clock(job: Any, clock: str) -> Any:
    from dataclasses import replace

    if isinstance(job, TrainJob):
        return replace(job, clock=clock, evaluation=replace(job.evaluation, clock=clock))
    return replace(job, clock=clock)
