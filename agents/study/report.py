"""The study's report: per-task tables, ``report.md``, ``summary.json`` and the docs block."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.compare import COLUMNS, has_matplotlib
from agents.study.config import EXTREMAL, Study
from agents.study.figures import _crack_records, learning_curves, save_curves
from agents.study.jobs import _plain
from agents.study.statistics import DISAGREE_P, disagreement_rows, learned_names, task_rows
from agents.study.targets import geometry_markdown, targets_markdown
from qbm_env.files import atomic_write, copy_file, fill_marked_block

#: The captions' statement of the objective every return is reported at.
RETURN_NOTE = (
    "returns undiscounted (gamma = 1), the objective the agents are trained on; a pooled "
    "row's interval is the t-interval over its trainings' means"
)
#: The block of the docs page that ``--docs`` fills with the report.
DOCS_PAGE = "rl-study.md"
DOCS_IMG = "rl-study"
START_MARK = "<!-- rl-study-report:start -->"
END_MARK = "<!-- rl-study-report:end -->"


def _fmt(m: float, half: float, n: int, total: int) -> str:
    if n == 0 or math.isnan(m):
        return "n/a"
    digits = 3 if abs(m) < 10 else 1
    text = f"{m:.{digits}f}" if math.isnan(half) else f"{m:.{digits}f} ± {half:.{digits}f}"
    return text if n == total else f"{text} ({n}/{total})"


def markdown_tables(rows: Sequence[dict[str, Any]], references: Sequence[str] = ()) -> str:
    """The task's tables: metrics (mean ± 95% CI), paired differences to extremal, and
    (with reference policies) the return minus each reference's on the same seeds."""
    head = ["policy", "n", "runs"] + [title for _, title in COLUMNS]
    out = []
    for prefix, caption in (("", "mean ± 95% CI"), ("d_", "minus extremal, same seeds")):
        caption += f"; {RETURN_NOTE}"
        out.append(f"*{caption}*\n")
        out.append("| " + " | ".join(head) + " |")
        out.append("| " + " | ".join(["---"] * len(head)) + " |")
        for row in rows:
            if prefix and row["policy"] == EXTREMAL:
                continue
            cells = [row["policy"], str(row["n"]), str(row.get("runs", 1))]
            for key, _ in COLUMNS:
                k = prefix + key
                cells.append(_fmt(row[k], row[k + "_ci"], row[k + "_n"], row["n"]))
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    best = rows[0].get("best") if rows else None
    refs = list(dict.fromkeys([*references, *(["best"] if best else [])]))
    if refs:
        out.append(f"*return minus the reference's, same seeds; {RETURN_NOTE}*\n")
        titles = [f"minus {best} (best fixed)" if r == "best" else f"minus {r}" for r in refs]
        out.append("| policy | n | runs | " + " | ".join(titles) + " |")
        out.append("| " + " | ".join(["---"] * (3 + len(refs))) + " |")
        for row in rows:
            cells = [row["policy"], str(row["n"]), str(row.get("runs", 1))]
            for r in refs:
                k = "gap_" + r
                cells.append(_fmt(row[k], row[k + "_ci"], row[k + "_n"], row["n"]))
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def write_report(
    study: Study,
    out: Path,
    records: Sequence[dict[str, Any]],
    costs: Mapping[str, Any],
    log: Any,
) -> dict[str, Any]:
    """Tables, curves and crack figures per task; ``report.md`` and ``summary.json``."""
    from agents.compare import save_figure

    plots = has_matplotlib()
    if not plots:
        log("agents.study: no figures (matplotlib is not installed: pip install 'qbm_env[plot]')")
    summary: dict[str, Any] = {"tasks": {}, "costs": dict(costs)}
    report = ["# RL study", ""]
    for task in study.tasks:
        seeds = study.eval_seeds_of(task)
        folder = out / task.name
        folder.mkdir(parents=True, exist_ok=True)
        rows, fit = task_rows(study, task, records)
        c = task.config
        header = (
            f"## {task.name}: reward {task.reward!r}, {c.width}x{c.height} {c.boundary}, "
            f"eta={c.eta:g}, a={c.a:g}, beta={c.beta:g}, interface={c.interface}\n\n"
            f"{len(seeds)} held-out seeds ({seeds[0]}..), "
            f"D_f fitted over {fit}."
        )
        tables = markdown_tables(rows, task.references)
        with atomic_write(folder / "table.md") as fh:
            fh.write(header + "\n\n" + tables)
        if rows:
            with atomic_write(folder / "table.csv") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)
        curves = learning_curves(study, task, out)
        with atomic_write(folder / "curves.csv") as fh:
            lines = csv.writer(fh)
            lines.writerow(["run", "env_steps", "return"])
            for label, points in curves.items():
                lines.writerows([label, s, r] for s, r in points)
        report += [header, "", tables]
        if plots:
            if curves:
                save_curves(curves, folder / "curves.png", f"{task.name}: training return")
                report.append(f"![learning curves]({task.name}/curves.png)\n")
            shown = _crack_records(study, task, records, seeds[0])
            if shown:
                save_figure(shown, c, folder / "cracks.png")
                report.append(f"![cracks]({task.name}/cracks.png)\n")
        summary["tasks"][task.name] = {"rows": rows, "D_f_fit": fit, "curves": curves}
    with atomic_write(out / "report.md") as fh:
        fh.write("\n".join(report) + "\n")
    blocks = {
        "headline": headline_markdown(study, summary["tasks"]),
        "aggregate": _aggregate_block(study, out, records, summary, plots, log),
        "costs": costs_markdown(costs),
        "targets": targets_markdown(study, summary, records),
        "status": status_markdown(study, records),
        "trainings": trainings_markdown(study, records),
        "geometry": geometry_markdown(study, summary),
    }
    blocks["summary"] = summary_markdown(study, summary)
    for name, text in blocks.items():
        with atomic_write(out / f"{name}.md") as fh:
            fh.write(text.strip() + "\n")
    with atomic_write(out / "summary.json") as fh:
        fh.write(json.dumps(_plain(summary), indent=1) + "\n")
    log(f"agents.study: wrote {out}/report.md, summary.json and the task folders")
    return summary


def headline_rows(study: Study, task_summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per task, the best fixed policy and every agent (pooled if it has several trainings,
    else its one training), with the return minus the best fixed policy's."""
    out = []
    for task in study.tasks:
        rows = task_summary.get(task.name, {}).get("rows", [])
        by = {r["policy"]: r for r in rows}
        best = rows[0]["best"] if rows else None
        if best is None:
            continue
        picked = [by[best]]
        for agent in study.agents:
            if agent.name in by:
                picked.append(by[agent.name])
            else:
                picked += [
                    by[f"{agent.name}/s{s}"]
                    for s in study.all_train_seeds()
                    if f"{agent.name}/s{s}" in by
                ]
        for row in picked:
            out.append({"task": task.name, **row})
    return out


def headline_markdown(study: Study, task_summary: Mapping[str, Any]) -> str:
    """The headline table: every agent against the best fixed policy of each task."""
    rows = headline_rows(study, task_summary)
    if not rows:
        return "No task has episodes yet."
    keys = [
        ("return", "return"),
        ("gap_best", "minus best fixed, same seeds"),
        ("n_broken", "bonds to breakdown"),
        ("D_f", "D_f"),
        ("log_strength", "log strength"),
    ]
    out = [
        "*mean ± 95% CI; " + RETURN_NOTE + "; best fixed: the baseline or reference "
        "policy with the highest mean return on the task*\n",
        "| task | policy | runs | " + " | ".join(t for _, t in keys) + " |",
        "| " + " | ".join(["---"] * (3 + len(keys))) + " |",
    ]
    for row in rows:
        cells = [
            row["task"],
            row["policy"] + (" (best fixed)" if row["policy"] == row["best"] else ""),
            str(row["runs"]),
        ]
        for k, _ in keys:
            cells.append(
                _fmt(
                    row[k],
                    row[k + "_ci"],
                    row[k + "_n"],
                    row["n"] if row["runs"] == 1 else row["runs"],
                )
            )
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def costs_markdown(costs: Mapping[str, Any]) -> str:
    """CPU and wall time of the stages, and per training."""
    out = ["| stage | episodes | CPU s (episodes) | wall s |", "| --- | --- | --- | --- |"]
    for stage in ("references", "train"):
        c = costs.get(stage)
        if c:
            out.append(
                f"| {stage} | {c['episodes']} | {c['cpu_time']:.0f} | {c['wall_time']:.0f} |"
            )
    runs = costs.get("trainings", {})
    train_cpu = sum(float(r["cpu_time"]) for r in runs.values())
    episode_cpu = sum(float(costs.get(s, {}).get("cpu_time", 0.0)) for s in ("references", "train"))
    wall = sum(float(costs.get(s, {}).get("wall_time", 0.0)) for s in ("references", "train"))
    out.append("")
    out.append(
        f"{len(runs)} training(s): {train_cpu:.0f} CPU s; evaluation episodes: {episode_cpu:.0f} "
        f"CPU s; total {train_cpu + episode_cpu:.0f} CPU s in {wall:.0f} s of wall time "
        "(the stages' wall time, summed over the parts run)."
    )
    if runs:
        out += [
            "",
            "| training | env steps | CPU s | wall s | env steps per CPU s |",
            "| --- | --- | --- | --- | --- |",
        ]
        for run in sorted(runs):
            r = runs[run]
            name = "/".join(Path(run).parts[-3::2])
            rate = r["timesteps"] / r["cpu_time"] if r["cpu_time"] else math.nan
            out.append(
                f"| {name} | {r['timesteps']} | {r['cpu_time']:.0f} | {r['wall_time']:.0f} "
                f"| {rate:.0f} |"
            )
    return "\n".join(out) + "\n"


def status_markdown(study: Study, records: Sequence[dict[str, Any]]) -> str:
    """What of the config has run: per task, the trainings evaluated on every held-out seed
    and the fixed policies played, and what is left (which the same command runs)."""
    from agents.study.statistics import policy_episodes

    out = ["| task | policy | done | left |", "| --- | --- | --- | --- |"]
    left_any = []
    for task in study.tasks:
        total = len(study.eval_seeds_of(task))
        by_policy, _ = policy_episodes(study, task, records)
        for spec in [*task.references, *study.baselines_of(task)]:
            n = len(by_policy.get(spec, {}))
            left = "" if n == total else f"{total - n} of {total} seeds"
            out.append(f"| {task.name} | {spec} | {n}/{total} seeds | {left} |")
            if left:
                left_any.append(f"{task.name}: {spec}")
        for agent in study.agents_of(task):
            wanted = study.train_seeds_of(task, agent)
            done = [s for s in wanted if len(by_policy.get(f"{agent.name}/s{s}", {})) == total]
            missing = [s for s in wanted if s not in done]
            left = "seeds " + ", ".join(map(str, missing)) if missing else ""
            out.append(
                f"| {task.name} | {agent.name} | {len(done)}/{len(wanted)} trainings | {left} |"
            )
            if missing:
                left_any.append(f"{task.name}: {agent.name} ({left})")
    out.append("")
    if left_any:
        out.append(
            f"Left to run ({len(left_any)}): " + "; ".join(left_any) + ". The same command "
            "resumes the study and runs only these."
        )
    else:
        out.append("Everything the config asks for has run.")
    return "\n".join(out) + "\n"


def trainings_markdown(study: Study, records: Sequence[dict[str, Any]]) -> str:
    """Whether each agent's trainings on a task disagree (the seeds a row needs)."""
    out = [
        "*per task and agent, the complete trainings, the range of their mean returns on the "
        "held-out lattices, and the F test of the training seed with the lattices as blocks "
        f"(two-way ANOVA without replication); disagree: p < {DISAGREE_P:g}*",
        "",
        "| task | agent | trainings | mean returns | F | p | disagree |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for task in study.tasks:
        for row in disagreement_rows(study, task, records):
            digits = 3 if max(abs(row["low"]), abs(row["high"])) < 10 else 1
            span = f"{row['low']:.{digits}f} to {row['high']:.{digits}f}"
            f = "n/a" if math.isnan(row["F"]) else f"{row['F']:.3g}"
            p = "n/a" if math.isnan(row["p"]) else f"{row['p']:.2g}"
            out.append(
                f"| {task.name} | {row['agent']} | {row['runs']} | {span} | {f} | {p} "
                f"| {'yes' if row['disagree'] else 'no'} |"
            )
    return "\n".join(out) + "\n"


def summary_markdown(study: Study, summary: Mapping[str, Any]) -> str:
    """One generated sentence per task: its best agent against its best fixed policy."""
    out = []
    learned = learned_names(study)
    for task in study.tasks:
        rows = summary["tasks"].get(task.name, {}).get("rows", [])
        agents = [
            r
            for r in rows
            if r["policy"] in learned
            and (r["policy"] in {a.name for a in study.agents} or r["runs"] == 1)
        ]
        pooled = [r for r in agents if r["policy"] in {a.name for a in study.agents}]
        agents = pooled or agents
        if not rows or not agents:
            out.append(f"- `{task.name}`: no learned policy evaluated yet.")
            continue
        top = max(agents, key=lambda r: r["return"])
        best = rows[0]["best"]

        def f(key: str, row: Mapping[str, Any] = top) -> str:
            return _fmt(row[key], row[key + "_ci"], 1, 1)

        out.append(
            f"- `{task.name}`: the best learned agent is `{top['policy']}` "
            f"({top['runs']} training(s)), return {f('return')}, {f('gap_best')} against "
            f"`{best}` (the best fixed policy) on the same seeds, {f('n_broken')} bonds to "
            f"breakdown, D_f {f('D_f')}."
        )
    agg = summary.get("aggregate")
    if agg and agg.get("aggregate"):
        for name, row in agg["aggregate"].items():
            iqm, gap = row["iqm"], row["optimality_gap"]
            over = ", ".join(row.get("tasks", summary.get("aggregate_tasks", [])))
            out.append(
                f"- aggregate (rliable, {over}): `{name}` "
                f"IQM {iqm['point']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}], optimality gap "
                f"{gap['point']:.3f} [{gap['low']:.3f}, {gap['high']:.3f}]."
            )
        for row in agg.get("improvement", {}).values():
            out.append(
                f"- P(`{row['x']}` > `{row['y']}`) = {row['point']:.3f} "
                f"[{row['low']:.3f}, {row['high']:.3f}] over {', '.join(row.get('tasks', []))}."
            )
    return "\n".join(out) + "\n"


def _aggregate_block(
    study: Study,
    out: Path,
    records: Sequence[dict[str, Any]],
    summary: dict[str, Any],
    plots: bool,
    log: Any,
) -> str:
    """The rliable aggregate (tables and performance-profile figure), or why there is none."""
    try:
        import rliable  # noqa: F401
    except ImportError:
        log("agents.study: no aggregate (rliable is not installed: pip install 'qbm_env[study]')")
        return "No aggregate: `rliable` is not installed (`pip install 'qbm_env[study]'`)."
    from agents.study.aggregate import aggregate, aggregate_markdown, save_profiles, score_matrices

    scores, tasks, scales = score_matrices(study, records)
    result = aggregate(scores, tasks) if tasks else {"aggregate": {}, "improvement": {}}
    summary["aggregate"] = result
    summary["aggregate_tasks"] = tasks
    summary["scales"] = scales
    text = aggregate_markdown(result, tasks, scales)
    if plots and tasks:
        folder = out / "aggregate"
        folder.mkdir(exist_ok=True)
        save_profiles(scores, folder / "profiles.png")
        text += "\n![performance profiles](aggregate/profiles.png)\n"
    return text


#: The docs page's generated blocks besides the report: ``<!-- rl-study-NAME:start -->``.
BLOCKS = (
    "status",
    "headline",
    "aggregate",
    "costs",
    "summary",
    "targets",
    "geometry",
    "trainings",
)


def write_docs(out: Path, docs: Path) -> list[Path]:
    """Copy the report into the marked block of ``docs/rl-study.md``, its figures beside it.

    The report's headings move one level down (the page has its own title), its figure links
    point to ``docs/rl-study/TASK-NAME.png``. Raises ``ValueError`` if the page has no
    :data:`START_MARK` ... :data:`END_MARK` block or there is no report yet.
    """
    import re

    report = out / "report.md"
    if not report.is_file():
        raise ValueError(f"{report} does not exist: run the report stage first")
    body = report.read_text().split("\n", 2)[2]  # without the report's own title
    figures = re.findall(r"\]\(([^)/]+)/([^)/]+\.png)\)", body)
    body = re.sub(r"\]\(([^)/]+)/([^)/]+\.png)\)", rf"]({DOCS_IMG}/\1-\2)", body)
    body = re.sub(r"^## ", "#### ", body, flags=re.M)
    page = fill_marked_block(docs / DOCS_PAGE, START_MARK, END_MARK, body.strip())
    text = page.read_text()
    for name in BLOCKS:
        start, end = f"<!-- rl-study-{name}:start -->", f"<!-- rl-study-{name}:end -->"
        source = out / f"{name}.md"
        if start in text and source.is_file():
            block = source.read_text()
            figures += re.findall(r"\]\(([^)/]+)/([^)/]+\.png)\)", block)
            block = re.sub(r"\]\(([^)/]+)/([^)/]+\.png)\)", rf"]({DOCS_IMG}/\1-\2)", block)
            fill_marked_block(docs / DOCS_PAGE, start, end, block.strip())
    (docs / DOCS_IMG).mkdir(exist_ok=True)
    copies = []
    for task, name in figures:
        copies.append(copy_file(out / task / name, docs / DOCS_IMG / f"{task}-{name}"))
    return [page, *copies]
