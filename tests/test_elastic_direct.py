"""The direct reference solver against closed forms and a dense minimum-norm solve."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qbm_env.config import QBMConfig
from qbm_env.elastic.direct import DirectSolver, attached_nodes, load_bearing_bonds
from qbm_env.elastic.stiffness import bond_energy_of, stiffness_matrix
from qbm_env.lattice import build_lattice


@pytest.mark.parametrize("beta", [0.0, 0.5, 3.0])
def test_affine_grips_periodic_give_the_homogeneous_field(beta):
    cfg = QBMConfig(width=12, height=10, beta=beta, grips="affine", strain=0.3)
    lat = build_lattice(12, 10, "periodic")
    solver = DirectSolver(lat, cfg)
    e = cfg.strain / (cfg.width - 1)
    u = solver.displacement()
    np.testing.assert_allclose(u[:, 0], e * lat.node_pos[:, 0], atol=1e-13)
    np.testing.assert_allclose(u[:, 1], 0.0, atol=1e-13)
    V = solver.bond_energy(np.arange(lat.n_bonds))
    horizontal = lat.unit[:, 1] == 0
    np.testing.assert_allclose(V[horizontal], cfg.alpha * e**2, rtol=1e-10)
    np.testing.assert_allclose(V[~horizontal], (cfg.alpha / 16 + 3 * beta / 16) * e**2, rtol=1e-10)
    assert solver.elastic_energy() == pytest.approx(0.5 * V.sum(), rel=1e-12)


def test_rigid_grips_intact_field_is_affine_away_from_the_grips():
    W, H = 40, 8
    cfg = QBMConfig(width=W, height=H)
    lat = build_lattice(W, H, "periodic")
    u = DirectSolver(lat, cfg).displacement()
    np.testing.assert_allclose(u[:, 1], 0.0, atol=1e-13)
    # u_x is the same on every row pair and linear in x in the bulk (boundary layer near the grips)
    x = lat.node_pos[:, 0]
    bulk = (x > 10) & (x < W - 11)
    slope, intercept = np.polyfit(x[bulk], u[bulk, 0], 1)
    np.testing.assert_allclose(u[bulk, 0], slope * x[bulk] + intercept, atol=1e-6 * cfg.strain)
    assert slope == pytest.approx(cfg.strain / (W - 1), rel=0.05)


def _dense_min_norm_energies(lat, cfg, broken):
    """Reference: dense minimum-norm least-squares solve of all free DOFs."""
    solver = DirectSolver(lat, cfg)
    intact = ~broken
    K = stiffness_matrix(lat, solver.blocks, intact).toarray()
    u = solver.u_grip.ravel().copy()
    free = np.flatnonzero(np.repeat(lat.grip == 0, 2))
    f = -(K @ u)[free]
    sol, *_ = np.linalg.lstsq(K[np.ix_(free, free)], f, rcond=None)
    u[free] = sol
    # the solver's blocks and grips are in model units (alpha = 1, strain = 1)
    v = bond_energy_of(lat, 1.0, solver.ratio, u.reshape(-1, 2), np.arange(lat.n_bonds))
    v[broken] = 0.0
    return v * solver.energy_unit


@pytest.mark.parametrize("beta", [0.0, 0.5])
@pytest.mark.parametrize("boundary", ["periodic", "free"])
@pytest.mark.parametrize("fraction", [0.15, 0.35, 0.55])
def test_loose_pieces_and_mechanisms_match_dense_min_norm(beta, boundary, fraction):
    rng = np.random.default_rng(int(100 * fraction) + int(10 * beta))
    for trial in range(6):
        W = int(rng.integers(3, 9))
        H = int(rng.integers(1, 5)) * 2
        lat = build_lattice(W, H, boundary)
        cfg = QBMConfig(width=W, height=H, beta=beta, boundary=boundary)
        broken = (rng.random(lat.n_bonds) < fraction) & lat.breakable
        solver = DirectSolver(lat, cfg)
        for b in np.flatnonzero(broken):
            solver.on_break(int(b))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            V = solver.bond_energy(np.arange(lat.n_bonds))
        ref = _dense_min_norm_energies(lat, cfg, broken)
        assert np.isfinite(V).all() and (V >= 0).all()
        scale = max(ref.max(), cfg.alpha * (cfg.strain / W) ** 2)
        np.testing.assert_allclose(V, ref, rtol=0, atol=1e-9 * scale, err_msg=f"trial {trial}")
        # stress-free bonds must fall below the zero floor, or the extremal rule sees them
        assert (V[ref < 1e-20] < cfg.zero_energy).all()


def test_cut_off_piece_carries_no_energy():
    W, H = 8, 6
    lat = build_lattice(W, H, "periodic")
    cfg = QBMConfig(width=W, height=H)
    solver = DirectSolver(lat, cfg)
    node = 2 * W + 3  # an interior node: break all six of its bonds
    around = np.flatnonzero((lat.bonds == node).any(axis=1))
    assert len(around) == 6
    for b in around:
        solver.on_break(int(b))
    V = solver.bond_energy(np.arange(lat.n_bonds))
    assert (V[around] == 0).all()
    assert np.isfinite(V).all() and V.max() > 0


def test_beta_zero_dangling_node_and_collinear_pair():
    """A node on one spring, and a node between two collinear springs, with beta = 0."""
    W, H = 8, 6
    lat = build_lattice(W, H, "periodic")
    cfg = QBMConfig(width=W, height=H, beta=0.0)
    solver = DirectSolver(lat, cfg)
    dangling = 2 * W + 3
    around = np.flatnonzero((lat.bonds == dangling).any(axis=1))
    for b in around[1:]:
        solver.on_break(int(b))
    collinear = 4 * W + 3
    keep = [lat.bond_slot[collinear, 0], lat.bond_slot[collinear - 1, 0]]
    for b in np.flatnonzero((lat.bonds == collinear).any(axis=1)):
        if b not in keep:
            solver.on_break(int(b))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        V = solver.bond_energy(np.arange(lat.n_bonds))
    assert V[around[0]] < cfg.zero_energy  # a dangling spring is stress-free
    assert V[keep[0]] > 0 and V[keep[0]] == pytest.approx(V[keep[1]], rel=1e-9)
    broken = ~solver.intact
    ref = _dense_min_norm_energies(lat, cfg, broken)
    np.testing.assert_allclose(V, ref, rtol=0, atol=1e-10 * ref.max())


@settings(max_examples=40, deadline=None)
@given(
    W=st.integers(3, 9),
    half_height=st.integers(1, 4),
    boundary=st.sampled_from(["periodic", "free"]),
    grips=st.sampled_from(["rigid", "affine"]),
    beta=st.sampled_from([0.0, 0.5]),
    fraction=st.floats(0.1, 0.6),
    seed=st.integers(0, 2**31 - 1),
)
def test_bonds_off_the_load_bearing_blocks_carry_no_energy(
    W, half_height, boundary, grips, beta, fraction, seed
):
    H = 2 * half_height
    lat = build_lattice(W, H, boundary)
    cfg = QBMConfig(width=W, height=H, beta=beta, boundary=boundary, grips=grips)
    rng = np.random.default_rng(seed)
    broken = (rng.random(lat.n_bonds) < fraction) & lat.breakable
    bearing = load_bearing_bonds(lat, ~broken)
    ref = _dense_min_norm_energies(lat, cfg, broken)
    scale = max(ref.max(), cfg.alpha * (cfg.strain / W) ** 2)
    assert not bearing[broken].any()
    assert (ref[~bearing] <= 1e-20 * scale).all()
    # pieces cut off from both grips are among them
    loose = ~attached_nodes(lat, ~broken)[lat.bonds[:, 0]]
    assert not bearing[loose].any()


def test_a_piece_hinged_on_one_node_is_not_load_bearing():
    W, H = 10, 8
    lat = build_lattice(W, H, "periodic")
    cfg = QBMConfig(width=W, height=H)
    # a triangle of three interior nodes held by its corner `hinge` alone
    a, b = 3 * W + 4, 3 * W + 5

    def neighbours(n):
        return set(lat.bonds[(lat.bonds == n).any(axis=1)].ravel()) - {n}

    assert b in neighbours(a)
    hinge = min(neighbours(a) & neighbours(b))
    piece = {a, b, hinge}
    inside = np.isin(lat.bonds, list(piece)).all(axis=1)
    touches = np.isin(lat.bonds, [a, b]).any(axis=1)
    broken = touches & ~inside
    bearing = load_bearing_bonds(lat, ~broken)
    solver = DirectSolver(lat, cfg)
    for bond in np.flatnonzero(broken):
        solver.on_break(int(bond))
    V = solver.bond_energy(np.arange(lat.n_bonds))
    assert inside.sum() == 3 and not bearing[inside].any()
    assert attached_nodes(lat, ~broken)[[a, b]].all()  # still joined to the grips, via the hinge
    assert (V[inside] < 1e-20 * V.max()).all()
    assert bearing[~broken & ~inside].all()


@settings(max_examples=25, deadline=None)
@given(
    boundary=st.sampled_from(["periodic", "free"]),
    beta=st.sampled_from([0.0, 0.5, 1e3]),
    fraction=st.floats(0.0, 0.9),
    seed=st.integers(0, 2**16),
)
def test_stiffness_operator_is_the_matrix_in_extended_precision(boundary, beta, fraction, seed):
    """The referee's bond-by-bond ``K x`` equals the assembled sparse matrix's, entry for entry."""
    from qbm_env.elastic.referee import EXTENDED, extended_blocks
    from qbm_env.elastic.stiffness import stiffness_operator

    lat = build_lattice(9, 8, boundary)
    rng = np.random.default_rng(seed)
    intact = rng.random(lat.n_bonds) >= fraction
    blocks = extended_blocks(lat, beta)
    x = rng.standard_normal(2 * lat.n_nodes).astype(EXTENDED)
    got = stiffness_operator(lat, blocks, intact)(x)
    want = stiffness_matrix(lat, blocks, intact) @ x
    assert got.dtype == EXTENDED
    scale = float(np.abs(blocks).max() * np.abs(x).max())
    assert float(np.abs(got - want).max()) <= 1e-17 * scale


def test_extended_blocks_are_kept_read_only():
    """The referee forms the extended-precision bond blocks once per lattice and ratio, and no
    caller can change the kept ones."""
    from qbm_env.elastic.referee import extended_blocks

    lat = build_lattice(9, 8, "periodic")
    blocks = extended_blocks(lat, 0.5)
    assert extended_blocks(lat, 0.5) is blocks
    assert not blocks.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        blocks[0, 0, 0] = 0
    assert extended_blocks(lat, 2.0) is not blocks
