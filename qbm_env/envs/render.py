"""Pictures of the env's state: numpy rasterisation for ``rgb_array``, a matplotlib window for
``human``.

The pixels of every bond are computed once per lattice and scale (:func:`raster`); a frame is
then a few fancy-indexed writes into a white canvas: intact bonds grey, the crack black, the
interface coloured by ``y`` (red: the weakest, about to break; blue: the strongest; violet:
no load), the grip nodes dark blue.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from qbm_env.lattice import SQRT3_2, Lattice

BACKGROUND = (255, 255, 255)
INTACT = (215, 215, 215)
BROKEN = (0, 0, 0)
UNLOADED = (190, 160, 230)
GRIP = (20, 40, 120)
# Interface colour ramp from the weakest bond (log y gap 0) to the strongest.
_RAMP = np.array([(215, 25, 28), (253, 174, 97), (171, 217, 233), (44, 123, 182)], dtype=float)


@dataclass(frozen=True)
class Raster:
    """Pixel indices of a lattice drawn at ``scale`` pixels per lattice spacing.

    ``thin[b]`` and ``thick[b]`` are flat indices into an ``(height, width)`` canvas.
    """

    height: int
    width: int
    thin: np.ndarray
    thick: np.ndarray
    grip: np.ndarray


def default_scale(lattice: Lattice) -> int:
    """Pixels per lattice spacing: about 512 pixels across, at least 4 per spacing."""
    return max(4, 512 // max(lattice.width, lattice.height))


@functools.lru_cache(maxsize=8)
def raster(lattice: Lattice, scale: int) -> Raster:
    """The :class:`Raster` of ``lattice`` (memoised per lattice and scale)."""
    margin = 1.0
    width = int(np.ceil((lattice.width - 0.5 + 2 * margin) * scale))
    height = int(np.ceil((lattice.height * SQRT3_2 + 2 * margin) * scale))

    def to_flat(xy: np.ndarray) -> np.ndarray:
        col = np.clip(np.round((xy[..., 0] + margin) * scale), 0, width - 1).astype(np.int64)
        row = np.clip(height - 1 - np.round((xy[..., 1] + margin) * scale), 0, height - 1).astype(
            np.int64
        )
        return row * width + col

    # Samples along the middle of each bond, so that bonds meeting at a node stay apart.
    t = np.linspace(0.18, 0.82, max(2, scale))
    p = lattice.node_pos[lattice.bonds[:, 0]]
    pts = p[:, None, :] + t[None, :, None] * lattice.unit[:, None, :]
    thin = to_flat(pts)
    offsets = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=float) / scale
    thick = to_flat(pts[:, :, None, :] + offsets[None, None, :, :]).reshape(len(p), -1)
    g = lattice.node_pos[lattice.grip != 0]
    grip = to_flat(g[:, None, :] + offsets[None, :, :]).ravel()
    for arr in (thin, thick, grip):
        arr.setflags(write=False)
    return Raster(height=height, width=width, thin=thin, thick=thick, grip=grip)


def ramp(t: np.ndarray) -> np.ndarray:
    """Colours (uint8, shape ``(n, 3)``) of values ``t`` in ``[0, 1]`` along the y ramp."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(t.astype(np.int64), len(_RAMP) - 2)
    f = (t - i)[:, None]
    return np.round(_RAMP[i] * (1 - f) + _RAMP[i + 1] * f).astype(np.uint8)


def draw_frame(
    lattice: Lattice,
    broken: np.ndarray,
    interface: np.ndarray,
    log_y_gap: np.ndarray,
    loaded: np.ndarray,
    scale: int | None = None,
) -> np.ndarray:
    """An RGB frame (uint8, ``(height, width, 3)``) of a crack and its interface.

    Parameters
    ----------
    lattice : Lattice
    broken : ndarray of bool, shape (n_bonds,)
    interface, log_y_gap, loaded : ndarray
        Interface bond ids, their ``log y - log y_min`` and whether they carry load.
    scale : int, optional
        Pixels per lattice spacing (default :func:`default_scale`).
    """
    r = raster(lattice, default_scale(lattice) if scale is None else int(scale))
    canvas = np.empty((r.height * r.width, 3), dtype=np.uint8)
    canvas[:] = BACKGROUND
    canvas[r.thin[~broken].ravel()] = INTACT
    canvas[r.grip] = GRIP
    canvas[r.thick[broken].ravel()] = BROKEN
    if len(interface):
        gap = np.asarray(log_y_gap, dtype=float)
        top = float(gap[loaded].max()) if loaded.any() else 0.0
        colours = ramp(gap / top if top > 0 else np.zeros_like(gap))
        colours[~loaded] = UNLOADED
        pix = r.thick[interface]
        canvas[pix.ravel()] = np.repeat(colours, pix.shape[1], axis=0)
    return canvas.reshape(r.height, r.width, 3)


class HumanWindow:
    """A matplotlib window showing frames (matplotlib is imported on first use)."""

    def __init__(self, fps: float) -> None:
        try:
            import matplotlib.pyplot as plt
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise ImportError(
                "render_mode='human' needs matplotlib: pip install 'qbm_env[plot]'"
            ) from exc
        self._plt = plt
        self._fps = fps
        self._fig: Any = None
        self._image: Any = None

    def show(self, frame: np.ndarray, title: str) -> None:
        """Draw ``frame`` (creating the window on the first call)."""
        plt = self._plt
        if self._fig is None or not plt.fignum_exists(self._fig.number):
            self._fig, ax = plt.subplots(figsize=(6, 6 * frame.shape[0] / frame.shape[1]))
            ax.set_axis_off()
            self._image = ax.imshow(frame, interpolation="nearest")
        else:
            self._image.set_data(frame)
        self._fig.axes[0].set_title(title, fontsize=9)
        self._fig.canvas.draw_idle()
        if plt.get_backend().lower() != "agg":  # a non-interactive backend cannot pause
            plt.pause(1.0 / self._fps)

    def close(self) -> None:
        if self._fig is not None:
            self._plt.close(self._fig)
            self._fig = None
