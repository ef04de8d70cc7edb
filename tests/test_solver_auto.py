"""The default solver hands over from Woodbury to the direct solver without changing a bond."""

import pickle

import numpy as np
import pytest

from qbm_env import QBMConfig, Simulation
from qbm_env.elastic import AutoSolver, DirectSolver, WoodburySolver
from qbm_env.elastic.auto import default_max_variables
from qbm_env.lattice import build_lattice


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("QBM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "qbm-cache-auto"))


@pytest.mark.parametrize("beta, boundary", [(0.5, "periodic"), (0.0, "periodic"), (5.0, "free")])
def test_switch_to_direct_keeps_the_break_sequence(beta, boundary):
    cfg = QBMConfig(width=20, height=20, beta=beta, boundary=boundary, eta=0.5)
    lat = build_lattice(20, 20, boundary)
    auto = Simulation(cfg, seed=2, solver=AutoSolver(lat, cfg, max_variables=40))
    ref = Simulation(cfg.replace(solver="direct"), seed=2)
    switched_at = None
    while not ref.done:
        bonds = ref.interface
        np.testing.assert_allclose(
            auto.bond_energy(bonds),
            ref.bond_energy(bonds),
            rtol=0,
            atol=1e-9 * max(ref.bond_energy(bonds).max(), cfg.zero_energy),
        )
        assert auto.step() == ref.step()
        if switched_at is None and isinstance(auto.solver.active, DirectSolver):
            switched_at = auto.n_steps
    assert auto.order == ref.order and auto.stop_reason == ref.stop_reason
    assert switched_at is not None and switched_at <= 41  # at most two variables per break


def test_default_switch_point_and_pickling():
    cfg = QBMConfig(width=16, height=16)
    lat = build_lattice(16, 16, "periodic")
    solver = AutoSolver(lat, cfg)
    assert solver.max_variables == int(1.5 * lat.n_nodes)
    assert default_max_variables(build_lattice(256, 256, "free")) == 20_000
    sim = Simulation(cfg, seed=1)
    for _ in range(10):
        sim.step()
    clone = pickle.loads(pickle.dumps(sim))
    assert isinstance(clone.solver.active, WoodburySolver)
    assert clone.run().order == sim.run().order
