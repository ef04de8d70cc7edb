"""The study's figures: learning curves from SB3's monitor files and the cracks side by side."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.study.config import Study, Task
from agents.study.store import lattice_group


def learning_curves(study: Study, task: Task, out: Path) -> dict[str, list[list[float]]]:
    """Training episodes' ``(env steps, return)`` of every finished run, from SB3's monitor
    files.

    The ``n`` training envs step in lockstep, so an episode that ends when its env has made
    ``c`` steps ends at ``n * c`` env steps of the run.
    """
    curves: dict[str, list[list[float]]] = {}
    for agent in study.agents_of(task):
        for seed in study.train_seeds_of(task, agent):
            run = out / task.name / "train" / f"{agent.name}-s{seed}"
            if not (run / "training.json").is_file():
                continue  # unfinished (an interrupted training's files are not its curve)
            files = sorted((run / "monitor").glob("*.monitor.csv"))
            points: list[list[float]] = []
            for path in files:
                with open(path) as fh:
                    rows = [line for line in fh if not line.startswith("#")]
                steps = 0
                for row in csv.DictReader(rows):
                    steps += int(row["l"])
                    points.append([float(len(files) * steps), float(row["r"])])
            if points:
                curves[f"{agent.name}/s{seed}"] = sorted(points)
    return curves


def save_curves(curves: Mapping[str, list[list[float]]], path: Path, title: str) -> None:
    """Return against env steps, one line per run (trailing mean over 20 episodes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from qbm_env import plot

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    colours: dict[str, str] = {}
    for label, points in curves.items():
        agent = label.split("/")[0]
        colour = colours.setdefault(agent, f"C{len(colours)}")
        p = np.asarray(points)
        # trailing mean over the last (up to) 20 episodes, so the curve starts at the start
        total = np.concatenate([[0.0], np.cumsum(p[:, 1])])
        n = np.arange(1, len(p) + 1)
        window = np.minimum(n, 20)
        smooth = (total[n] - total[n - window]) / window
        ax.plot(p[:, 0], smooth, color=colour, lw=1, label=label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("training return (mean of the last 20 episodes)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    plot.save_figure(fig, path, dpi=100)
    plt.close(fig)


def _crack_records(
    study: Study, task: Task, records: Sequence[dict[str, Any]], seed: int
) -> list[dict[str, Any]]:
    """The first seed's episode of every baseline, reference and seed-0 model of a task."""
    group = lattice_group(task.config)
    baselines = study.baselines_of(task)
    wanted = list(baselines) + list(task.references)
    wanted += [
        f"{a.name}/s{study.train_seeds_of(task, a)[0]}"
        for a in study.agents_of(task)
        if study.train_seeds_of(task, a)
    ]
    found = {}
    for r in records:
        if r["seed"] == seed and r["policy"] in wanted:
            if r["group"] == task.name or (r["group"] == group and r["spec"] in baselines):
                found[r["policy"]] = r
    return [found[name] for name in wanted if name in found]
