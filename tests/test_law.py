"""Consensus law (17)/(20), leader law and the formation feasibility condition (18)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control import topology
from gcs.control.checks import DimensionError
from gcs.control.law import (
    ConsensusLaw,
    FormationError,
    check_formation,
    consensus_term,
    formation_residual,
    graph_operator,
    input_split,
    leader_input,
)
from gcs.control.model import paper_plant
from tests.test_observers import connected_graphs

PLANT = paper_plant()
K = np.array([[-1.0, 0.1, -3.0, 0.0], [0.0, -0.5, 0.0, -2.0]])
U = np.array([[-0.25, 0.0], [0.0, -0.006]])
PAPER_H = np.array([[10.0 * i, 10.0 * i, 0.0, 0.0] for i in range(1, 5)])


def test_input_split() -> None:
    bhat, bbar = input_split(PLANT.B)
    assert np.allclose(bhat @ PLANT.B, np.eye(2))
    assert np.allclose(bbar @ PLANT.B, 0.0)
    assert np.linalg.matrix_rank(np.vstack([bhat, bbar])) == 4
    with pytest.raises(ValueError, match="full column rank"):
        input_split(np.zeros((4, 2)))


def test_check_formation_accepts_paper_vectors() -> None:
    check_formation(PLANT, PAPER_H)
    assert np.allclose(formation_residual(PLANT.A, PLANT.B, PAPER_H), 0.0)
    # velocity offsets that B compensates (v, psi rows) are also feasible when hdot matches
    h = np.array([[0.0, 0.0, 2.0, 0.0]])
    check_formation(PLANT, h, hdot=np.array([[2.0, 0.0, 0.0, 0.0]]))


def test_check_formation_rejects_infeasible_and_names_follower() -> None:
    h = PAPER_H.copy()
    h[2, 2] = 3.0  # follower 3 with a constant speed offset: A h has an x-rate B cannot cancel
    with pytest.raises(FormationError, match="follower 3") as exc:
        check_formation(PLANT, h)
    assert "residual" in str(exc.value)
    assert isinstance(exc.value, ValueError)
    with pytest.raises(FormationError, match="follower 1"):
        check_formation(PLANT, np.array([[0.0, 0.0, 0.0, 0.0]]), hdot=np.array([[0.0, 1.0, 0.0, 0.0]]))
    with pytest.raises(DimensionError, match=r"h: expected shape \(2, 4\), got \(2, 3\)"):
        check_formation(PLANT, np.zeros((2, 3)))


@settings(max_examples=40, deadline=None)
@given(
    h=st.lists(st.floats(-50, 50), min_size=2, max_size=2),
    dv=st.one_of(st.just(0.0), st.floats(0.01, 5), st.floats(-5, -0.01)),
    dpsi=st.one_of(st.just(0.0), st.floats(0.001, 1), st.floats(-1, -0.001)),
)
def test_feasible_iff_bbar_residual_zero(h: list[float], dv: float, dpsi: float) -> None:
    hv = np.array([[h[0], h[1], dv, dpsi]])
    infeasible = dv != 0.0 or dpsi != 0.0
    if infeasible:
        with pytest.raises(FormationError):
            check_formation(PLANT, hv)
    else:
        check_formation(PLANT, hv)


@settings(max_examples=40, deadline=None)
@given(top=connected_graphs(), seed=st.integers(0, 2**16))
def test_law_zero_when_phi_zero_and_q_zero(top: topology.Topology, seed: int) -> None:
    law = ConsensusLaw.build(PLANT, K, U)
    rng = np.random.default_rng(seed)
    n = top.n
    xhat0 = rng.normal(size=4) * 100
    h = np.column_stack([rng.normal(size=(n, 2)) * 20, np.zeros((n, 2))])  # feasible, A h = 0
    xhat = xhat0 + h  # Phi = 0
    u = law(top.H(), xhat, xhat0, h, np.zeros((n, 2)))
    assert u.shape == (n, 2)
    assert np.allclose(u, 0.0, atol=1e-9)
    # Perturb follower 1 by d: Phi = e_1 (x) d, so the feedback part (H (x) K) Phi is column 1 of H
    # times K d: follower 1 gets H_11 K d (H_11 = degree + pinning >= 1), each neighbour -K d, the
    # rest 0; the feedforward U vhat comes on top.
    d = rng.normal(size=4)
    xhat[0] += d
    vhat = rng.normal(size=(n, 2))
    u1 = law(top.H(), xhat, xhat0, h, vhat)
    feedback = u1 - law.feedforward(h, vhat)
    np.testing.assert_allclose(feedback, np.outer(top.H()[:, 0], K @ d), atol=1e-9)
    assert np.linalg.norm(feedback[0]) > 0.5 * np.linalg.norm(K @ d)
    np.testing.assert_allclose(law.feedforward(h, vhat), vhat @ U.T, atol=1e-12)  # A h = 0: q1 = 0


@settings(max_examples=30, deadline=None)
@given(top=connected_graphs(), seed=st.integers(0, 2**16))
def test_law_matches_eq16_per_follower(top: topology.Topology, seed: int) -> None:
    """Row i: K [sum_j a_ij (Phi_i - Phi_j) + a_i0 Phi_i] + q_i; batched and sparse forms agree."""
    law = ConsensusLaw.build(PLANT, K, U)
    rng = np.random.default_rng(seed)
    n = top.n
    xhat, xhat0, vh = rng.normal(size=(n, 4)), rng.normal(size=4), rng.normal(size=(n, 2))
    h = np.column_stack([rng.normal(size=(n, 2)), np.zeros((n, 2))])
    u = law(top.H(), xhat, xhat0, h, vh)
    adj, pin = top.adjacency(), np.diag(top.pinning())
    phi = xhat - xhat0 - h
    for i in range(n):
        s = sum(adj[i, j] * (phi[i] - phi[j]) for j in range(n)) + pin[i] * phi[i]
        assert np.allclose(u[i], K @ s + U @ vh[i])
    batch = law(np.stack([top.H()] * 3), np.stack([xhat] * 3), np.stack([xhat0] * 3), h, np.stack([vh] * 3))
    assert np.allclose(batch, u[None])
    sparse = law(scipy.sparse.csr_matrix(top.H()), xhat, xhat0, h, vh)
    assert np.allclose(sparse, u)


def test_unpinned_followers_do_not_use_leader_estimate() -> None:
    law = ConsensusLaw.build(PLANT, K, U)
    top = topology.line(4)
    rng = np.random.default_rng(3)
    xhat, vh = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    u_a = law(top.H(), xhat, np.zeros(4), PAPER_H, vh)
    u_b = law(top.H(), xhat, np.full(4, 7.0), PAPER_H, vh)
    # xhat_0 enters only through the pinning: the change is -Delta_ii K (7 1), on follower 1 alone
    np.testing.assert_allclose(u_b - u_a, np.outer(np.diag(top.pinning()), -K @ np.full(4, 7.0)), atol=1e-9)
    assert np.linalg.norm(u_b[0] - u_a[0]) > 1.0


def test_isolated_follower_gets_feedforward_only() -> None:
    law = ConsensusLaw.build(PLANT, K, U)
    top = topology.full(4).without(4)
    rng = np.random.default_rng(4)
    xhat, vh = rng.normal(size=(4, 4)) * 10, rng.normal(size=(4, 2))
    u = law(top.H(), xhat, np.zeros(4), PAPER_H, vh)
    assert np.allclose(u[3], law.feedforward(PAPER_H, vh)[3])
    assert np.allclose(u[3], U @ vh[3])


def test_formation_compensation_cancels_drift() -> None:
    law = ConsensusLaw.build(PLANT, K, U)
    h = np.array([[0.0, 0.0, 0.0, 0.2]])
    hdot = np.array([[0.0, 3.1416 * 0.2, 0.0, 0.0]])  # z drifts as the heading offset demands
    check_formation(PLANT, h, hdot)
    q = law.feedforward(h, np.zeros((1, 2)), hdot)
    assert np.allclose(np.asarray(PLANT.B) @ q[0] + np.asarray(PLANT.A) @ h[0] - hdot[0], 0.0)


def test_graph_operator_picks_sparse_for_large_sparse_graphs() -> None:
    assert isinstance(graph_operator(topology.line(4).H()), np.ndarray)
    big = graph_operator(topology.line(400).H())
    assert scipy.sparse.issparse(big)
    law = ConsensusLaw.build(PLANT, K, U)
    rng = np.random.default_rng(7)
    xhat, vh = rng.normal(size=(400, 4)), rng.normal(size=(400, 2))
    h = np.zeros((400, 4))
    assert np.allclose(
        law(big, xhat, np.zeros(4), h, vh), law(topology.line(400).H(), xhat, np.zeros(4), h, vh)
    )


def test_leader_input_and_shapes() -> None:
    x_ref = np.zeros((4, 2))
    x_ref[0, 0] = x_ref[1, 1] = 1.0
    v = np.array([200.0, 0.0])
    assert np.allclose(leader_input(K, x_ref, U, x_ref @ v, v), U @ v)  # on its reference: feedforward
    d = np.array([1.5, -2.0, 0.3, 0.05])  # off its reference by d: the feedback K d comes on top
    np.testing.assert_allclose(leader_input(K, x_ref, U, x_ref @ v + d, v) - U @ v, K @ d, atol=1e-12)
    with pytest.raises(DimensionError, match=r"K: expected shape \(2, 4\), got \(4, 2\)"):
        ConsensusLaw.build(PLANT, np.zeros((4, 2)), U)
    assert consensus_term(np.eye(2), K, np.zeros((2, 4))).shape == (2, 2)


def test_stacked_law_and_leader_input_give_each_run_its_own_law() -> None:
    # the offline simulator flies S runs with a gain each through one stacked law
    rng = np.random.default_rng(7)
    k2, u2 = 1.5 * K + 0.1, np.array([[-0.3, 0.01], [0.02, -0.004]])
    laws = [ConsensusLaw.build(PLANT, K, U), ConsensusLaw.build(PLANT, k2, u2)]
    both = ConsensusLaw.stack(laws)
    hs = np.stack([topology.full(3).H(), topology.line(3).H()])
    xhat, xhat0 = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 4))
    h, vhat = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 3, 2))
    got = both(hs, xhat, xhat0, h, vhat)
    x_ref, v = rng.normal(size=(2, 4, 2)), rng.normal(size=(2, 2))
    lead = leader_input(both.K, x_ref, both.U, xhat0, v)
    for s, law in enumerate(laws):
        np.testing.assert_allclose(got[s], law(hs[s], xhat[s], xhat0[s], h[s], vhat[s]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(lead[s], leader_input(law.K, x_ref[s], law.U, xhat0[s], v[s]), atol=1e-12)
    with pytest.raises(ValueError, match="no laws"):
        ConsensusLaw.stack([])
