"""qbm_env: the quenched Born model of fracture, and a Gymnasium environment around it."""

from qbm_env.config import QBMConfig, QBMConfigError
from qbm_env.dynamics import InvalidBondError, Simulation
from qbm_env.lattice import Lattice, build_lattice

__all__ = [
    "InvalidBondError",
    "Lattice",
    "QBMConfig",
    "QBMConfigError",
    "Simulation",
    "build_lattice",
]
__version__ = "0.1.0"


def _register_envs() -> None:
    """Register ``QBM-v0`` with Gymnasium if it is installed (the physics core needs it not)."""
    import importlib.util

    if importlib.util.find_spec("gymnasium") is None:
        return
    from qbm_env.envs import register_envs

    register_envs()


_register_envs()
del _register_envs
