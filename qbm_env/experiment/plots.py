"""PNG plots of an experiment's summary (matplotlib, the ``plot`` extra, imported lazily).

- ``<metric>_vs_<param>.png``: an estimate (``D_f``, ``n_broken``, ...) against each varied
  parameter, one line per value of the other varied parameters, with standard errors;
- ``error_vs_cpu.png``: how the standard error of every estimate shrinks with the CPU time
  spent, one line per point, with a ``t^(-1/2)`` guide;
- ``box_counting.png``: the ensemble-mean box counts ``N(s)`` and the fitted power law;
- ``roughness.png``: ``W(l)`` of the chemical path, log-log, with the fit of ``chi``;
- ``acceptance.png``: the acceptance profile ``a(x)`` of every point;
- ``crack_<point>.png``: one crack (the lowest seed) with its backbone and chemical path.

The geometric plots re-measure the cracks from the break order stored in each line, with
the functions of ``qbm_env.measure``; a plot whose inputs are missing is skipped, and a note
says why.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qbm_env.experiment.summary import (
    PointSummary,
    error_against_cpu,
    param_value,
    varied_params,
)
from qbm_env.lattice import Lattice, build_lattice

# Estimates plotted against the parameters, when measured.
PARAM_PLOTS = ("D_f", "n_broken", "D_C", "D_B", "chi")


def _figure(figsize: tuple[float, float]) -> Any:
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError("plots need matplotlib: pip install 'qbm_env[plot]'") from exc
    return Figure(figsize=figsize)


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _point_name(params: dict[str, Any], names: Sequence[str]) -> str:
    return " ".join(f"{'L' if n == 'size' else n}={_fmt(param_value(params, n))}" for n in names)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "point"


def write_plots(
    summaries: Sequence[PointSummary], folder: str | Path, title: str = ""
) -> tuple[list[Path], list[str]]:
    """Write every plot that the data allows; returns the files and notes on skipped ones."""
    folder = Path(folder)
    paths: list[Path] = []
    notes: list[str] = []
    varied = varied_params(summaries)
    for metric in PARAM_PLOTS:
        if not any(metric in s.estimates for s in summaries):
            continue
        for param in varied or ["size"]:
            if param == "size" and len(varied) > 1:
                continue
            paths.append(plot_against(summaries, metric, param, varied, folder, title))
    paths.append(plot_error_vs_cpu(summaries, folder / "error_vs_cpu.png", varied, title))
    makers: list[tuple[str, Callable[..., Path | None]]] = [
        ("box-counting plot", plot_box_counting),
        ("roughness plot", plot_roughness),
        ("acceptance plot", plot_acceptance),
    ]
    for what, maker in makers:
        try:
            path = maker(summaries, folder, varied, title)
        except (ImportError, NotImplementedError) as exc:
            notes.append(f"No {what}: {type(exc).__name__} {exc}".rstrip())
            continue
        if path is not None:
            paths.append(path)
    for s in summaries:
        try:
            paths.append(plot_crack(s, folder, varied))
        except (ImportError, NotImplementedError) as exc:
            notes.append(f"No crack picture: {type(exc).__name__} {exc}".rstrip())
            break
    return paths, notes


def plot_against(
    summaries: Sequence[PointSummary],
    metric: str,
    param: str,
    varied: Sequence[str],
    folder: Path,
    title: str = "",
) -> Path:
    """``metric`` (mean ± se) against ``param``, a line per value of the other varied ones."""
    fig = _figure((5.5, 4.0))
    ax = fig.add_subplot()
    others = [v for v in varied if v != param]
    groups: dict[str, list[PointSummary]] = {}
    for s in summaries:
        if metric in s.estimates:
            groups.setdefault(_point_name(s.params, others), []).append(s)
    for name, group in groups.items():
        group.sort(key=lambda s: param_value(s.params, param))
        x = [param_value(s.params, param) for s in group]
        y = [s.estimates[metric].mean for s in group]
        err = [
            s.estimates[metric].se if math.isfinite(s.estimates[metric].se) else 0.0 for s in group
        ]
        categorical = any(isinstance(v, str) for v in x)
        xs = list(range(len(x))) if categorical else x
        ax.errorbar(xs, y, yerr=err, marker="o", capsize=3, label=name or None)
        if categorical:
            ax.set_xticks(xs, [str(v) for v in x])
    ax.set_xlabel("L" if param == "size" else param)
    ax.set_ylabel(metric)
    if param == "beta" and all(
        param_value(s.params, "beta") >= 0 for g in groups.values() for s in g
    ):
        ax.set_xscale("symlog", linthresh=0.005)
    ax.set_title(f"{title}: {metric} against {param}".strip(": "), fontsize=9)
    if any(groups):
        ax.legend(fontsize=8)
    return _save(fig, folder / f"{metric}_vs_{param}.png")


def plot_error_vs_cpu(
    summaries: Sequence[PointSummary], path: Path, varied: Sequence[str], title: str = ""
) -> Path:
    """Standard error of every estimate against the CPU time spent on its realizations."""
    names: list[str] = []
    for s in summaries:
        names += [n for n in s.estimates if n not in names]
    ncol = min(3, max(1, len(names)))
    nrow = max(1, math.ceil(len(names) / ncol))
    fig = _figure((4.2 * ncol, 3.3 * nrow))
    for i, name in enumerate(names):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        drew = False
        for s in summaries:
            _, t, se = error_against_cpu(s, name)
            keep = se > 0
            if keep.any():
                ax.loglog(t[keep], se[keep], marker=".", label=_point_name(s.params, varied))
                drew = True
        if drew:
            lo, hi = ax.get_xlim()
            t_ref = np.geomspace(lo, hi, 2)
            first = [error_against_cpu(s, name) for s in summaries]
            y0 = np.nanmedian([f[2][0] * math.sqrt(f[1][0]) for f in first if len(f[2])])
            ax.loglog(t_ref, y0 / np.sqrt(t_ref), "k:", lw=1, label="∝ t^-1/2")
        ax.set_xlabel("CPU time (s)")
        ax.set_ylabel(f"s.e. of {name}")
        if i == 0:
            ax.legend(fontsize=6)
    fig.suptitle(f"{title}: standard error against CPU time".strip(": "), fontsize=9)
    return _save(fig, path)


def _lattice(params: dict[str, Any]) -> Lattice:
    return build_lattice(int(params["width"]), int(params["height"]), str(params["boundary"]))


def _broken(line: dict[str, Any]) -> np.ndarray:
    return np.asarray(line["broken"], dtype=np.int64)


def plot_box_counting(
    summaries: Sequence[PointSummary], folder: Path, varied: Sequence[str], title: str = ""
) -> Path:
    """Ensemble-mean ``log N(s)`` against ``log s`` per point, with the fitted power law."""
    from qbm_env.measure import box_count, crack_points, fit_loglog

    fig = _figure((5.5, 4.2))
    ax = fig.add_subplot()
    for s in summaries:
        lat = _lattice(s.params)
        counts = []
        sizes = None
        for line in s.lines:
            bc = box_count(crack_points(lat, _broken(line)), max(lat.width, lat.height))
            sizes = np.asarray(bc.sizes, dtype=float)
            counts.append(np.log(np.asarray(bc.counts, dtype=float)))
        assert sizes is not None
        mean = np.mean(counts, axis=0)
        slope, err = fit_loglog(sizes, np.exp(mean))
        label = _point_name(s.params, varied)
        if slope is not None:
            label += f": D = {-slope:.3f}" + (f" ± {err:.3f}" if err is not None else "")
        line_ = ax.plot(np.log2(sizes), mean / math.log(2), "o", ms=4, label=label)[0]
        if slope is not None:
            b0 = np.mean(mean - slope * np.log(sizes))
            ax.plot(
                np.log2(sizes),
                (b0 + slope * np.log(sizes)) / math.log(2),
                "-",
                color=line_.get_color(),
                lw=1,
            )
    ax.set_xlabel("log2 s (box side)")
    ax.set_ylabel("log2 N(s) (ensemble mean)")
    ax.set_title(f"{title}: box counting".strip(": "), fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, folder / "box_counting.png")


def plot_roughness(
    summaries: Sequence[PointSummary], folder: Path, varied: Sequence[str], title: str = ""
) -> Path | None:
    """``W(l)`` of the chemical path (pooled over realizations), log-log, with ``chi``."""
    from qbm_env.measure import chemical_path, fit_roughness, roughness

    fig = _figure((5.5, 4.2))
    ax = fig.add_subplot()
    for s in summaries:
        lat = _lattice(s.params)
        period = lat.height if lat.boundary == "periodic" else None
        pooled: dict[float, list[float]] = {}
        for line in s.lines:
            path = chemical_path(lat, _broken(line))
            if path is None:
                continue
            ls, w2 = roughness(path.coords, period=period)
            for l_, v in zip(np.asarray(ls, float), np.asarray(w2, float), strict=True):
                pooled.setdefault(float(l_), []).append(float(v))
        if not pooled:
            continue
        ls_ = np.array(sorted(pooled))
        w2_ = np.array([np.mean(pooled[v]) for v in ls_])
        chi, err = fit_roughness(ls_, w2_)
        label = _point_name(s.params, varied)
        if chi is not None:
            label += f": chi = {chi:.3f}" + (f" ± {err:.3f}" if err is not None else "")
        pts = ls_ > 0
        line_ = ax.loglog(ls_[pts], np.sqrt(w2_[pts]), "o", ms=3, label=label)[0]
        if chi is not None:
            c = np.exp(
                np.mean(0.5 * np.log(w2_[pts & (w2_ > 0)]) - chi * np.log(ls_[pts & (w2_ > 0)]))
            )
            ax.loglog(ls_[pts], c * ls_[pts] ** chi, "-", color=line_.get_color(), lw=1)
    ax.set_xlabel("window l (rows)")
    ax.set_ylabel("W(l)")
    ax.set_title(f"{title}: roughness of the chemical path".strip(": "), fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, folder / "roughness.png")


def plot_acceptance(
    summaries: Sequence[PointSummary], folder: Path, varied: Sequence[str], title: str = ""
) -> Path | None:
    """``a(x)`` per point from the summed acceptance counts (``None`` if none measured)."""
    from qbm_env.measure import acceptance_ratio

    fig = _figure((5.5, 4.2))
    ax = fig.add_subplot()
    drew = False
    for s in summaries:
        data = [ln["measurements"].get("acceptance") for ln in s.lines]
        data = [d for d in data if d]
        if not data:
            continue
        accepted = np.sum([np.asarray(d["accepted"], float) for d in data], axis=0)
        offered = np.sum([np.asarray(d["offered"], float) for d in data], axis=0)
        edges = np.asarray(data[0]["edges"], float)
        centres, ratio = acceptance_ratio(accepted, offered)
        centres = 0.5 * (edges[:-1] + edges[1:]) if len(centres) != len(edges) - 1 else centres
        ax.plot(centres, ratio, "o-", ms=3, label=_point_name(s.params, varied))
        drew = True
    if not drew:
        return None
    ax.axvline(2 * math.sin(math.pi / 18), color="0.5", ls=":", lw=1, label="p_c")
    ax.axvline(1 - 2 * math.sin(math.pi / 18), color="0.5", ls="--", lw=1, label="1 - p_c")
    ax.set_xlabel("z = (x / x_sup)^a")
    ax.set_ylabel("a(x): broken / offered")
    ax.set_title(f"{title}: acceptance profile".strip(": "), fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, folder / "acceptance.png")


def plot_crack(s: PointSummary, folder: Path, varied: Sequence[str]) -> Path:
    """The crack of the lowest seed of a point, with its backbone and chemical path."""
    from qbm_env.plot import draw_crack

    line = s.lines[0]
    lat = _lattice(s.params)
    broken = _broken(line)
    scale = 7.0 / max(lat.width, lat.height * math.sqrt(3) / 2)
    fig = _figure((max(4.0, lat.width * scale), max(3.5, lat.height * math.sqrt(3) / 2 * scale)))
    ax = fig.add_subplot()
    draw_crack(ax, lat, broken, color="0.55", linewidth=1.0, label="crack")
    notes = []
    try:
        from qbm_env.measure import backbone, chemical_path

        bb = np.asarray(backbone(lat, broken), dtype=np.int64)
        if bb.dtype == bool or (len(bb) == lat.n_bonds and set(np.unique(bb)) <= {0, 1}):
            bb = np.flatnonzero(bb)
        draw_crack(ax, lat, bb, color="tab:orange", linewidth=1.6, outline=False, label="backbone")
        path = chemical_path(lat, broken)
        if path is not None:
            draw_crack(
                ax,
                lat,
                np.asarray(path.bonds, dtype=np.int64),
                color="crimson",
                linewidth=2.2,
                outline=False,
                label=f"chemical path ({path.length})",
            )
    except NotImplementedError:
        notes.append("backbone and path not measured")
    ax.legend(fontsize=7, loc="upper right")
    name = _point_name(s.params, varied) or _point_name(s.params, ["size"])
    ax.set_title(
        f"{name} seed {line['seed']}: {line['n_broken']} bonds, {line['stop_reason']}"
        + (f" ({notes[0]})" if notes else ""),
        fontsize=8,
    )
    return _save(fig, folder / f"crack_{_slug(name)}_seed{line['seed']}.png")
