"""qbm_env: the quenched Born model of fracture, and a Gymnasium environment around it."""

from qbm_env.config import QBMConfig, QBMConfigError
from qbm_env.dynamics import InvalidBondError, Simulation, run_realization
from qbm_env.lattice import Lattice, build_lattice

__all__ = [
    "InvalidBondError",
    "Lattice",
    "QBMConfig",
    "QBMConfigError",
    "Simulation",
    "build_lattice",
    "run_realization",
]
__version__ = "0.1.0"
