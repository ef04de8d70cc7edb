"""Named studies that mirror the source paper's tables, and plain parameter grids.

A study is a grid: a value list per varied parameter (``size`` is the side ``L`` of an
``L x L`` lattice), fixed values for the others, the number of realizations per point,
what to measure, and options for ``measure_crack``. Any axis can be overridden from the
command line (``qbm experiment eta --sizes 32 --eta 1 2``); ``interface`` takes one or both
growth rules (MODEL.md §4), which then becomes an axis too.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from qbm_env.config import QBMConfig, QBMConfigError

# Config fields that may be an axis of a grid (besides ``size``).
GRID_FIELDS = (
    "eta",
    "a",
    "beta",
    "alpha",
    "strain",
    "x_sup",
    "boundary",
    "grips",
    "interface",
    "max_steps",
)


@dataclass(frozen=True)
class Study:
    """A named grid of parameter points.

    Attributes
    ----------
    name, description : str
        Name on the command line and one line on what it measures.
    axes : dict
        Parameter -> tuple of values (``"size"`` or a field of :class:`QBMConfig`).
    n : int
        Realizations per point (seeds ``0 .. n-1``).
    metrics : tuple of str or None
        Names of ``qbm_env.measure`` metrics (``None``: its defaults).
    options : dict
        Keyword options for ``measure_crack``.
    """

    name: str
    description: str
    axes: dict[str, tuple[Any, ...]]
    n: int = 20
    metrics: tuple[str, ...] | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def with_axes(self, overrides: Mapping[str, Sequence[Any] | None]) -> Study:
        """A copy with some axes replaced (``None`` values leave an axis as it is)."""
        axes = dict(self.axes)
        for name, values in overrides.items():
            if values is None:
                continue
            if name != "size" and name not in GRID_FIELDS:
                raise QBMConfigError(
                    f"{name!r} is not a grid parameter; valid ones are {['size', *GRID_FIELDS]}"
                )
            values = tuple(values)
            if not values:
                raise QBMConfigError(f"{name}: give at least one value")
            axes[name] = values
        return Study(self.name, self.description, axes, self.n, self.metrics, dict(self.options))

    def varied(self) -> list[str]:
        """The parameters that take more than one value."""
        return [name for name, values in self.axes.items() if len(values) > 1]

    def points(self, **fixed: Any) -> list[QBMConfig]:
        """Every point of the grid (``fixed``: extra config fields, e.g. ``solver``)."""
        return grid_points(self.axes, fixed)


def grid_points(
    axes: Mapping[str, Sequence[Any]], fixed: Mapping[str, Any] | None = None
) -> list[QBMConfig]:
    """The product of the axes as configs, in axis order (the last axis varies fastest).

    ``size`` sets ``width = height``; every other name is a :class:`QBMConfig` field.
    Invalid values raise :class:`QBMConfigError` naming the parameter.
    """
    fixed = dict(fixed or {})
    names = list(axes)
    points = []
    for combo in itertools.product(*(tuple(axes[k]) for k in names)):
        values = dict(fixed)
        for name, value in zip(names, combo, strict=True):
            if name == "size":
                values["width"] = values["height"] = value
            else:
                values[name] = value
        points.append(QBMConfig.from_dict(values))
    return points


def _study(name: str, description: str, **kw: Any) -> Study:
    return Study(name=name, description=description, **kw)


SIZES = (64, 128)

STUDIES: dict[str, Study] = {
    s.name: s
    for s in (
        _study(
            "beta",
            "D_f and breakdown against the non-central constant beta (eta = a = 1)",
            axes={"size": SIZES, "beta": (0.0, 0.005, 0.05, 0.5, 5.0), "eta": (1.0,), "a": (1.0,)},
        ),
        _study(
            "eta",
            "D_f and breakdown against the field exponent eta (a = 1, beta = 0.5)",
            axes={"size": SIZES, "eta": (0.5, 1.0, 2.0, 3.0), "a": (1.0,), "beta": (0.5,)},
        ),
        _study(
            "a",
            "D_f and breakdown against the disorder shape a (eta = 1, beta = 0.5)",
            axes={"size": SIZES, "a": (0.5, 1.0, 2.0, 3.0), "eta": (1.0,), "beta": (0.5,)},
        ),
        _study(
            "backbone",
            "backbone (D_B) and chemical path (D_C) dimensions (eta = a = 1, beta = 0.5)",
            axes={"size": SIZES, "eta": (1.0,), "a": (1.0,), "beta": (0.5,)},
            metrics=(
                "n_broken",
                "D_f",
                "chemical_length",
                "D_C",
                "backbone_size",
                "D_B",
            ),
        ),
        _study(
            "roughness",
            "roughness exponent chi of the chemical path (128 x 128, a = 1, beta = 0.5)",
            axes={"size": (128,), "eta": (0.2, 1.0, 3.0), "a": (1.0,), "beta": (0.5,)},
            metrics=("n_broken", "chemical_length", "D_C", "chi"),
        ),
        _study(
            "acceptance",
            "acceptance profile a(x) over the first 500 steps (512 x 512, a = 1, beta = 0.5)",
            axes={
                "size": (512,),
                "eta": (0.0, 1.0, 2.0, 3.0),
                "a": (1.0,),
                "beta": (0.5,),
                "max_steps": (500,),
            },
            n=10,
            metrics=("n_broken", "acceptance"),
        ),
    )
}
