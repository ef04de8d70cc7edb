"""The temperature family's section: the crack against ``T`` at one point, beyond the paper.

The family (docs/model.md#the-temperature-family) breaks interface bond ``b`` with probability
``∝ V_b^(eta/2) (y_b / y_min)^(-1/T)``: ``T = 0`` is the extremal rule (the quenched model of
the tables), ``T = inf`` the stochastic Born model. The section shows every ``T`` found at
L = 64, ``beta = 0.5``, ``eta = a = 1``, from one limit to the other.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping
from typing import Any

from qbm_env.experiment.paper.conventions import RULES
from qbm_env.experiment.paper.ensembles import Ensembles, matches, metric_stat, wall_span
from qbm_env.experiment.paper.stats import fmt_mean, mean_se
from qbm_env.experiment.paper.stochastic import SIGNIFICANT
from qbm_env.experiment.paper.table4 import chi_estimate

THERMAL_SIZE = 64
"""Lattice side of the family's study (``beta = 0.5``, ``eta = a = 1``)."""


def thermal_temperatures(ens: Ensembles) -> list[float]:
    """The temperatures ``T > 0`` (``inf`` included) measured at the study's point."""
    found = set()
    size = ens.sizes.get(THERMAL_SIZE, THERMAL_SIZE)
    for ln in ens.lines:
        params, temperature = ln["params"], float(ln["params"].get("temperature", 0.0))
        if temperature > 0 and matches(
            params, size, params["interface"], 1, 1, 0.5, "rigid", temperature
        ):
            found.add(temperature)
    return sorted(found)


def temperature_text(temperature: float) -> str:
    """``T`` as the tables write it: ``0``, ``0.3``, ``inf``."""
    return "inf" if math.isinf(temperature) else f"{temperature:g}"


def thermal_section(ens: Ensembles) -> list[str]:
    temperatures = thermal_temperatures(ens)
    if not temperatures:
        return []
    size = ens.sizes.get(THERMAL_SIZE, THERMAL_SIZE)
    md = [
        f"### The temperature family (L = {THERMAL_SIZE}, beta = 0.5, eta = a = 1, beyond the "
        "paper)",
        "",
        "Bond `b` of the interface breaks with probability proportional to "
        "`V_b^(eta/2) (y_b / y_min)^(-1/T)` (docs/model.md, the temperature family): `T = 0` "
        "is the extremal rule (the realizations of the tables above), `T = inf` the "
        "stochastic Born model. Mean ± standard error over N realizations (seeds 0..N-1); "
        "`D_f` in the default convention and with random grid offsets, `D_B` and `D_C` in "
        "the default, `chi` of the ensemble-mean `W(l)^2` (rms width, as measured); CPU per "
        "realization: simulation and the run's own measurements.",
        "",
        "| reading | T | N | n_broken | D_f default | D_f random | D_B | D_C | chi rms "
        "| chemical length | stop reasons | CPU s / realization |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    thermal_lines: list[Mapping[str, Any]] = []
    default_stats: dict[str, dict[float, tuple[float | None, float | None, int]]] = {
        rule: {} for rule in RULES
    }
    for rule in RULES:
        for temperature in (0.0, *temperatures):
            chosen = ens.select(THERMAL_SIZE, rule, temperature=temperature)
            if not chosen:
                continue
            if temperature > 0:
                thermal_lines += chosen
            default_stats[rule][temperature] = metric_stat(chosen, "default")
            nb = mean_se(ln["paper"]["n_broken"] for ln in chosen)
            cl = mean_se(ln["paper"]["chemical_length"] for ln in chosen)
            cpu = mean_se(float(ln.get("cpu_time", 0.0)) for ln in chosen)
            stops: dict[str, int] = defaultdict(int)
            for ln in chosen:
                stops[str(ln.get("stop_reason"))] += 1
            row = [rule, temperature_text(temperature), str(len(chosen))]
            row.append(fmt_mean(nb[0], nb[1], 1))
            row += [
                fmt_mean(*default_stats[rule][temperature][:2]),
                fmt_mean(*metric_stat(chosen, "random")[:2]),
            ]
            row += [fmt_mean(*metric_stat(chosen, "default", m)[:2]) for m in ("D_B", "D_C")]
            row.append(fmt_mean(*chi_estimate(chosen, size, "rms", False)))
            row += [
                fmt_mean(cl[0], cl[1], 1),
                ", ".join(f"{k} {v}" for k, v in sorted(stops.items())),
            ]
            row.append("-" if cpu[0] is None else f"{cpu[0]:.2f}")
            md.append("| " + " | ".join(row) + " |")
    cpu_total = sum(float(ln.get("cpu_time", 0.0)) for ln in thermal_lines)
    md += [
        "",
        *family_findings(default_stats),
        f"The `T > 0` rows: {len(thermal_lines)} realizations, {cpu_total:.0f} s CPU"
        f"{wall_span(thermal_lines)} (the run's commands are listed under Run above).",
        "",
    ]
    return md


def family_findings(
    default_stats: Mapping[str, Mapping[float, tuple[float | None, float | None, int]]],
) -> list[str]:
    """Per reading, where along ``T`` the default ``D_f`` (``default_stats``: the section's
    mean, standard error and count per reading, then per ``T``) leaves the extremal rule's (by at
    least 3 standard errors of the difference) and where it comes within 3 of the
    stochastic Born model's; every number computed here."""
    out = []
    for rule in RULES:
        stats = {
            t: (m, se, n)
            for t, (m, se, n) in sorted(default_stats.get(rule, {}).items())
            if m is not None and se
        }
        if 0.0 not in stats or math.inf not in stats or len(stats) < 3:
            continue
        cold, hot = stats[0.0], stats[math.inf]

        def apart(a: tuple[float, float, int], b: tuple[float, float, int]) -> bool:
            return abs(a[0] - b[0]) >= SIGNIFICANT * math.hypot(a[1], b[1])

        finite = [t for t in stats if 0 < t < math.inf]
        leaves = next((t for t in finite if apart(stats[t], cold)), None)
        joins = next((t for t in finite if not apart(stats[t], hot)), None)
        same = [temperature_text(t) for t in finite if not apart(stats[t], cold)]
        text = (
            f"- {rule} reading: `D_f` (default) from {cold[0]:.3f} ± {cold[1]:.3f} at `T = 0` "
            f"to {hot[0]:.3f} ± {hot[1]:.3f} at `T = inf`; "
        )
        text += (
            f"the extremal rule's within {SIGNIFICANT:g} standard errors at `T` = "
            + (", ".join(same) if same else "none of the finite ones")
            + "; "
        )
        text += (
            f"first {SIGNIFICANT:g} standard errors from it at `T = {temperature_text(leaves)}` "
            f"({stats[leaves][0]:.3f} ± {stats[leaves][1]:.3f}); "
            if leaves is not None
            else f"never {SIGNIFICANT:g} standard errors from it at finite `T`; "
        )
        text += (
            f"within {SIGNIFICANT:g} of the stochastic model's from "
            f"`T = {temperature_text(joins)}` ({stats[joins][0]:.3f} ± {stats[joins][1]:.3f})."
            if joins is not None
            else f"at no finite `T` within {SIGNIFICANT:g} of the stochastic model's."
        )
        out.append(text)
    return [*out, ""] if out else []
