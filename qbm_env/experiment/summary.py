"""Ensemble summaries of a results file: mean +- standard error per parameter point.

The table (Markdown and CSV) has one row per parameter point with the number of
realizations ``N``, the CPU time they took, and for every scalar measurement the mean and
its standard error ``s / sqrt(N)`` (``s`` the sample standard deviation, ``ddof = 1``).
:func:`error_against_cpu` gives, for the realizations taken in seed order, how the
standard error of each estimate shrinks with the CPU time spent on them.
"""

from __future__ import annotations

import csv
import decimal
import io
import json
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qbm_env.measure import acceptance_step, box_convention, ensemble_roughness

# Measurements that the table shows first, in this order, when present.
PREFERRED_ORDER = (
    "n_broken",
    "D_f",
    "chemical_length",
    "D_C",
    "backbone_size",
    "D_B",
    "chi",
    "chi_ensemble",
    "acceptance_step",
    "log_strength",
    "strength",
)
# Scalars that describe another estimate (its error or range), not estimates of their own.
_NOT_ESTIMATES_SUFFIXES = ("_err", "_range", "_lo", "_hi")
_NOT_ESTIMATES = ("acceptance_steps",)


@dataclass
class Estimate:
    """Mean and standard error of one measurement over the realizations that have it."""

    mean: float
    se: float
    n: int

    @property
    def text(self) -> str:
        return format_pm(self.mean, self.se)


@dataclass
class PointSummary:
    """The ensemble of one parameter point."""

    key: str
    params: dict[str, Any]
    lines: list[dict[str, Any]]
    estimates: dict[str, Estimate] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.lines)

    @property
    def cpu_time(self) -> float:
        """Total CPU seconds of the realizations (simulation and measurements)."""
        return float(sum(ln["cpu_time"] for ln in self.lines))

    @property
    def stop_reasons(self) -> Counter[str]:
        return Counter(str(ln["stop_reason"]) for ln in self.lines)

    @property
    def seeds(self) -> list[int]:
        return sorted(int(ln["seed"]) for ln in self.lines)


def mean_se(values: Iterable[float]) -> Estimate:
    """Mean and standard error of the finite values (``se`` is NaN for fewer than two)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if len(x) == 0:
        return Estimate(float("nan"), float("nan"), 0)
    se = float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")
    return Estimate(float(x.mean()), se, len(x))


def format_pm(mean: float, se: float) -> str:
    """``mean +- se`` with the error to two significant digits and the mean to match."""
    if not math.isfinite(mean):
        return "n/a"
    if not math.isfinite(se) or se <= 0:
        return f"{mean:.4g}"
    decimals = max(0, 1 - math.floor(math.log10(se)))
    return f"{_round_half_up(mean, decimals)} ± {_round_half_up(se, decimals)}"


def _round_half_up(value: float, decimals: int) -> str:
    """``value`` to ``decimals`` places, halves rounded away from zero on its shortest
    decimal form (so 186.85 gives 186.9, as a reader rounds, not 186.8 as binary does)."""
    quantum = decimal.Decimal(1).scaleb(-decimals)
    return str(decimal.Decimal(repr(value)).quantize(quantum, rounding=decimal.ROUND_HALF_UP))


def scalar_names(lines: Sequence[Mapping[str, Any]]) -> list[str]:
    """Measurement names whose values are numbers (or missing) in every line, in table order."""
    names: dict[str, bool] = {}
    for ln in lines:
        for name, value in ln.get("measurements", {}).items():
            ok = value is None or (isinstance(value, int | float) and not isinstance(value, bool))
            names[name] = names.get(name, True) and ok
    scalars = [
        n
        for n, ok in names.items()
        if ok and not n.endswith(_NOT_ESTIMATES_SUFFIXES) and n not in _NOT_ESTIMATES
    ]
    if "n_broken" not in scalars:
        scalars.insert(0, "n_broken")
    first = [n for n in PREFERRED_ORDER if n in scalars]
    return first + sorted(n for n in scalars if n not in first)


def metric_values(lines: Sequence[Mapping[str, Any]], name: str) -> list[float | None]:
    """One measurement of every line, in the lines' order (``n_broken`` also from the line)."""
    out = []
    for ln in lines:
        meas = ln.get("measurements", {})
        out.append(meas.get(name, ln.get(name)))
    return out


def summarize(lines: Iterable[Mapping[str, Any]]) -> list[PointSummary]:
    """Group lines by parameter point and estimate every scalar measurement.

    Points come out sorted by their parameters; the lines of a point by seed. A second
    line with the same ``(point, seed)`` (which the runner never writes) raises
    ``ValueError``.
    """
    groups: dict[str, PointSummary] = {}
    for ln in lines:
        key = str(ln["key"])
        if key not in groups:
            groups[key] = PointSummary(key, dict(ln["params"]), [])
        groups[key].lines.append(dict(ln))
    # A line leaves out temperature = 0 (QBMConfig.to_dict): where another point has it, every
    # point gets it, so that the table has one set of columns.
    if any("temperature" in ps.params for ps in groups.values()):
        for ps in groups.values():
            ps.params.setdefault("temperature", 0.0)
    for ps in groups.values():
        ps.lines.sort(key=lambda ln: int(ln["seed"]))
        seeds = [int(ln["seed"]) for ln in ps.lines]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"point {ps.key}: seed listed twice")
        for name in scalar_names(ps.lines):
            ps.estimates[name] = mean_se(_floats(metric_values(ps.lines, name)))
        ps.estimates.update(ensemble_estimates(ps.lines))
    return sorted(groups.values(), key=lambda ps: _sort_key(ps.params))


def ensemble_estimates(lines: Sequence[Mapping[str, Any]]) -> dict[str, Estimate]:
    """Estimates that pool the realizations of a point rather than average them.

    - ``chi_ensemble``: ``chi`` of the mean ``W(l)^2`` over the realizations' chemical
      paths (:func:`qbm_env.measure.ensemble_roughness`, jackknife error);
    - ``acceptance_step``: where the summed acceptance profile ``a(z)`` falls through 1/2
      (:func:`qbm_env.measure.acceptance_step`), with a jackknife error over realizations.
    """
    out: dict[str, Estimate] = {}
    meas = [ln.get("measurements", {}) for ln in lines]
    profiles = [
        (m["roughness_l"], m["roughness_W2"]) for m in meas if m.get("roughness_l") is not None
    ]
    if len(profiles) >= 2:
        r: dict[str, Any] = dict(ensemble_roughness(profiles))
        if r["chi"] is not None:
            err = r["chi_err"]
            out["chi_ensemble"] = Estimate(
                float(r["chi"]), float(err) if err is not None else float("nan"), len(profiles)
            )
    counts = [
        (np.asarray(m["acceptance_accepted"]), np.asarray(m["acceptance_offered"]))
        for m in meas
        if m.get("acceptance_accepted") is not None
    ]
    if counts:
        edges = next(m["acceptance_edges"] for m in meas if m.get("acceptance_edges"))
        acc = np.sum([c[0] for c in counts], axis=0)
        off = np.sum([c[1] for c in counts], axis=0)
        z = acceptance_step(edges, acc, off)
        if z is not None:
            out["acceptance_step"] = Estimate(
                float(z), _jackknife_step(edges, counts, acc, off), len(counts)
            )
    return out


def _jackknife_step(
    edges: Any, counts: Sequence[tuple[np.ndarray, np.ndarray]], acc: np.ndarray, off: np.ndarray
) -> float:
    n = len(counts)
    if n < 3:
        return float("nan")
    loo = [acceptance_step(edges, acc - a, off - o) for a, o in counts]
    if any(v is None for v in loo):
        return float("nan")
    v = np.asarray(loo, dtype=float)
    return float(np.sqrt((n - 1) / n * np.sum((v - v.mean()) ** 2)))


def _floats(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values if v is not None]


# The log of the commands that ran realizations into a folder (written by the CLI).
COMMANDS_NAME = "commands.txt"

# Order of the parameters in tables and in the sorting of points.
PARAM_ORDER = (
    "width",
    "height",
    "eta",
    "temperature",
    "a",
    "beta",
    "alpha",
    "interface",
    "boundary",
)


def _sort_key(params: Mapping[str, Any]) -> tuple[Any, ...]:
    names = [k for k in PARAM_ORDER if k in params] + sorted(set(params) - set(PARAM_ORDER))
    # (is-text, number, text) so that numbers, None and strings never compare with each other
    return tuple(
        (isinstance(v, str) or v is None, v if isinstance(v, int | float) else 0, str(v))
        for v in (params[k] for k in names)
    )


def varied_params(summaries: Sequence[PointSummary]) -> list[str]:
    """Parameters that differ between points (``size`` for equal width and height)."""
    if not summaries:
        return []
    names = [k for k in summaries[0].params if len({_hashable(s.params[k]) for s in summaries}) > 1]
    if "width" in names and all(s.params["width"] == s.params["height"] for s in summaries):
        names = ["size"] + [k for k in names if k not in ("width", "height")]
    order = ["size", *PARAM_ORDER]
    return sorted(names, key=lambda k: (order.index(k) if k in order else len(order), k))


def fixed_params(summaries: Sequence[PointSummary]) -> dict[str, Any]:
    """Parameters that are the same at every point."""
    varied = set(varied_params(summaries))
    if "size" in varied:
        varied |= {"width", "height"}
    return {k: v for k, v in summaries[0].params.items() if k not in varied} if summaries else {}


def param_value(params: Mapping[str, Any], name: str) -> Any:
    return params["width"] if name == "size" else params[name]


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _fmt_param(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def table_rows(
    summaries: Sequence[PointSummary], metrics: Sequence[str] | None = None
) -> tuple[list[str], list[str], list[str]]:
    """Column names: varied parameters, the metric names shown, and all metric names."""
    varied = varied_params(summaries)
    names: list[str] = []
    for s in summaries:
        names += [n for n in s.estimates if n not in names]
    shown = [n for n in (metrics or names) if n in names]
    return varied, shown, names


def markdown_table(summaries: Sequence[PointSummary], metrics: Sequence[str] | None = None) -> str:
    """A Markdown table: varied parameters, N, CPU time, stop reasons, mean ± se per metric."""
    varied, shown, _ = table_rows(summaries, metrics)
    header = [*varied, "N", "CPU time (s)", "stop", *shown]
    rows = [header, ["---"] * len(header)]
    for s in summaries:
        stop = ", ".join(f"{r} {c}" for r, c in sorted(s.stop_reasons.items()))
        cells = [_fmt_param(param_value(s.params, k)) for k in varied]
        cells += [str(s.n), f"{s.cpu_time:.1f}", stop]
        for name in shown:
            est = s.estimates.get(name)
            text = est.text if est is not None else "n/a"
            if est is not None and 0 < est.n < s.n:
                text += f" (N={est.n})"
            cells.append(text)
        rows.append(cells)
    return "\n".join("| " + " | ".join(r) + " |" for r in rows) + "\n"


def csv_table(summaries: Sequence[PointSummary]) -> str:
    """The same table as CSV, every parameter and ``<metric>_mean, _se, _n`` columns."""
    _, _, names = table_rows(summaries)
    params = list(summaries[0].params) if summaries else []
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        [*params, "N", "cpu_time_s", *[f"{n}_{p}" for n in names for p in ("mean", "se", "n")]]
    )
    for s in summaries:
        row: list[Any] = [s.params[p] for p in params] + [s.n, f"{s.cpu_time:.3f}"]
        for name in names:
            est = s.estimates.get(name, Estimate(float("nan"), float("nan"), 0))
            row += [_csv_float(est.mean), _csv_float(est.se), est.n]
        writer.writerow(row)
    return buf.getvalue()


def _csv_float(v: float) -> str:
    return repr(v) if math.isfinite(v) else ""


def error_against_cpu(
    summary: PointSummary, name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Standard error of ``name`` over the first ``k`` realizations against their CPU time.

    Realizations are taken in seed order; returns ``(k, cpu seconds, se)`` for ``k >= 2``
    (only realizations where the measurement is finite count).
    """
    pairs = [
        (float(v), float(ln["cpu_time"]))
        for ln, v in zip(summary.lines, metric_values(summary.lines, name), strict=True)
        if v is not None and math.isfinite(v)
    ]
    if len(pairs) < 2:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros(0)
    x = np.array([p[0] for p in pairs])
    t = np.cumsum([p[1] for p in pairs])
    k = np.arange(2, len(x) + 1)
    se = np.array([np.std(x[:m], ddof=1) / math.sqrt(m) for m in k])
    return k, t[1:], se


_POOLED_NOTES = {
    "chi_ensemble": "chi of the ensemble-mean W(l)^2 of the chemical paths (jackknife error "
    "over realizations); chi is the mean of the per-path fits.",
    "acceptance_step": "where the acceptance profile a(z), counts summed over the "
    "realizations, falls through 1/2 (jackknife error over realizations).",
}


def dimension_note(summaries: Sequence[PointSummary], options: Mapping[str, Any]) -> str:
    """How the dimensions were measured: the box-counting convention and the fit ranges."""
    ranges: dict[str, set[tuple[int, float, float]]] = {}
    for s in summaries:
        for ln in s.lines:
            for name in ("D_f", "D_C", "D_B"):
                rng = ln.get("measurements", {}).get(f"{name}_range")
                if rng:
                    L = max(int(s.params["width"]), int(s.params["height"]))
                    ranges.setdefault(name, set()).add((L, float(rng[0]), float(rng[1])))
    if not ranges:
        return ""
    parts = []
    for name, found in ranges.items():
        by_size = ", ".join(f"{lo:g}..{hi:g} at L = {L}" for L, lo, hi in sorted(found))
        parts.append(f"{name} fitted over s = {by_size}")
    return f"Dimensions: {box_convention(**options)}; " + "; ".join(parts) + "."


def mass_size_exponents(
    summaries: Sequence[PointSummary],
) -> list[tuple[dict[str, Any], list[int], Estimate]]:
    """``D_M`` in ``n_broken ~ L^D_M`` for every group of points that differ only in size.

    Weighted least squares of ``log <n_broken>`` against ``log L`` with weights
    ``(<n_broken> / se)^2``; the error is that fit's, so with two sizes it is the
    propagated error of ``log(n_2 / n_1) / log(L_2 / L_1)``. Needs equal width and height
    and at least two sizes with a standard error each.
    """
    groups: dict[str, list[PointSummary]] = {}
    for s in summaries:
        if s.params["width"] != s.params["height"] or "n_broken" not in s.estimates:
            continue
        rest = {k: v for k, v in s.params.items() if k not in ("width", "height")}
        groups.setdefault(json.dumps(rest, sort_keys=True, default=str), []).append(s)
    out = []
    for group in groups.values():
        ok = [
            s
            for s in group
            if s.estimates["n_broken"].se > 0 and math.isfinite(s.estimates["n_broken"].se)
        ]
        sizes = sorted({int(s.params["width"]) for s in ok})
        if len(sizes) < 2 or len(sizes) != len(ok):
            continue
        ok.sort(key=lambda s: int(s.params["width"]))
        x = np.log([float(s.params["width"]) for s in ok])
        n = np.array([s.estimates["n_broken"].mean for s in ok])
        w = (n / np.array([s.estimates["n_broken"].se for s in ok])) ** 2
        xm = float(np.sum(w * x) / np.sum(w))
        sxx = float(np.sum(w * (x - xm) ** 2))
        slope = float(np.sum(w * (x - xm) * np.log(n)) / sxx)
        rest = {k: v for k, v in ok[0].params.items() if k not in ("width", "height")}
        out.append((rest, sizes, Estimate(slope, math.sqrt(1.0 / sxx), sum(s.n for s in ok))))
    return out


def mass_size_table(summaries: Sequence[PointSummary]) -> str:
    """Markdown table of :func:`mass_size_exponents` (empty when no size series exists)."""
    rows = mass_size_exponents(summaries)
    if not rows:
        return ""
    varied = [k for k in varied_params(summaries) if k != "size"]
    header = [*varied, "sizes L", "N", "D_M (n_broken ~ L^D_M)"]
    lines = [header, ["---"] * len(header)]
    for rest, sizes, est in rows:
        cells = [_fmt_param(rest[k]) for k in varied]
        lines.append([*cells, ", ".join(map(str, sizes)), str(est.n), est.text])
    return "\n".join("| " + " | ".join(r) + " |" for r in lines) + "\n"


def error_table(summaries: Sequence[PointSummary]) -> str:
    """CSV of :func:`error_against_cpu` for every point and estimate (long format)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["point", "metric", "k", "cpu_time_s", "se"])
    for s in summaries:
        for name in s.estimates:
            for k, t, se in zip(*error_against_cpu(s, name), strict=True):
                writer.writerow([s.key, name, int(k), f"{t:.4f}", repr(float(se))])
    return buf.getvalue()


def summary_markdown(
    summaries: Sequence[PointSummary],
    title: str = "qbm experiment",
    command: str = "",
    logged: Sequence[str] = (),
    metrics: Sequence[str] | None = None,
    options: Mapping[str, Any] | None = None,
    figures: Sequence[str] = (),
    notes: Sequence[str] = (),
) -> str:
    """The text of ``summary.md``.

    Parameters
    ----------
    summaries : the points (:func:`summarize`).
    title, command : the heading and the command that writes the summary.
    logged : lines of ``commands.txt`` (UTC time, what ran, the command; tab-separated).
    metrics, options : the measurements shown and the options of ``measure_crack``.
    figures : plot files, relative to the output folder.
    notes : remarks listed at the end (plots skipped and why).
    """
    from qbm_env.experiment.runner import machine_description

    md = [f"# {title}", ""]
    if logged:
        md += ["Commands that ran the realizations (UTC time, what each one ran):", ""]
        for entry in logged:
            stamp, what, cmd = (entry.split("\t") + ["", ""])[:3]
            md.append(f"- `{cmd}` ({stamp}: {what})")
        md.append("")
    if command:
        md += [f"Summary written by: `{command}`", ""]
    total_cpu = sum(s.cpu_time for s in summaries)
    md += [
        f"Machine: {machine_description()}.",
        f"Realizations: {sum(s.n for s in summaries)} at {len(summaries)} parameter points, "
        f"{total_cpu:.1f} s CPU in all (simulation and measurements).",
        "",
    ]
    fixed = fixed_params(summaries)
    if fixed:
        md += ["Fixed: " + ", ".join(f"{k} = {_fmt_param(v)}" for k, v in fixed.items()), ""]
    md += [
        "Mean ± standard error over the realizations (seeds 0..N-1), CPU time summed over "
        "them; 'stop' counts the stop reasons.",
        "",
        markdown_table(summaries, metrics) if summaries else "(no realizations yet)\n",
    ]
    mass = mass_size_table(summaries)
    if mass:
        md += [
            "Mass-size exponent (the range-free check of docs/model.md): weighted fit of "
            "log <n_broken> against log L.",
            "",
            mass,
        ]
    dims = dimension_note(summaries, options or {})
    if dims:
        md += [dims, ""]
    for name, text in _POOLED_NOTES.items():
        if any(name in s.estimates for s in summaries):
            md += [f"{name}: {text}", ""]
    if figures:
        md += ["## Plots", ""]
        md += [f"![{Path(p).stem}]({p})" for p in figures]
        md += [""]
    if notes:
        md += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    return "\n".join(md)
