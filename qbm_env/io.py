"""Plain-JSON records of finished cracks (``crack.json``): what a run saves and measures read.

The record is self-contained: geometry (``bonds``, ``node_pos``), the break order, the load
history and, for the acceptance profile, the thresholds of every bond that was on the
interface at a step where a bond was chosen. See the README for the field list.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from qbm_env.dynamics import Simulation

FORMAT = "qbm_env.crack/1"


def crack_record(sim: Simulation, geometry: bool = True) -> dict[str, Any]:
    """The JSON-ready record of a simulation (``geometry=False`` leaves out bonds and nodes)."""
    lat = sim.lattice
    rec: dict[str, Any] = {
        "format": FORMAT,
        "config": sim.config.to_dict(),
        "seed": sim.seed,
        "width": lat.width,
        "height": lat.height,
        "boundary": lat.boundary,
        "n_bonds": lat.n_bonds,
        "seed_bond": lat.seed_bond,
        "broken": [int(b) for b in sim.order],
        "n_broken": sim.n_broken,
        "stop_reason": sim.stop_reason,
        "logy_min": [_finite_or_none(v) for v in sim.history.logy_min],
        "energy": [_finite_or_none(v) for v in sim.history.energy],
        "interface_size": list(sim.history.interface_size),
        "z_broken": [float(v) for v in sim.z[sim.order]],
    }
    if sim.ever_on_interface is not None:
        visited = np.flatnonzero(sim.ever_on_interface)
        rec["ever_interface"] = [int(b) for b in visited]
        rec["z_ever_interface"] = [float(v) for v in sim.z[visited]]
    if geometry:
        rec["bonds"] = lat.bonds.tolist()
        rec["node_pos"] = lat.node_pos.tolist()
    return rec


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Read once, at import: setting and restoring it per call would race with other threads.
_UMASK = _process_umask()


def save_json(obj: Any, path: str | os.PathLike[str]) -> Path:
    """Write JSON atomically (a temporary file renamed into place).

    The file gets the permissions of one made by ``open`` (``0o666`` less the umask), not
    the owner-only ones of the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, allow_nan=False)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_crack(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``crack.json`` record (checks its format tag)."""
    with open(path) as fh:
        rec = json.load(fh)
    if rec.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} record (format={rec.get('format')!r})")
    return rec


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None
