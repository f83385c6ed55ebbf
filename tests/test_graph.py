"""Graphs: Lemma 2, the consensus term, validation and generators."""

import jax
import numpy as np
import pytest

import mrmjax
from mrmjax import GraphError


#: H = L + diag(b) of the paper's graphs written by hand (spec section 8: (a) the
#: ring 1-2-3-4-1 with the leader at agents 3 and 4; (b) the path 1-…-5 with the
#: leader at agent 5), and their eigenvalues in closed form: (a) (3 ∓ √5)/2 and
#: (7 ∓ √5)/2; (b) the grounded path, 2 − 2 cos((2k − 1)π/11), k = 1..5.
PAPER_H = {
    "a": (np.array([[2, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 3, -1], [-1, 0, -1, 3]], float),
          np.sort([(3 - 5**0.5) / 2, (3 + 5**0.5) / 2, (7 - 5**0.5) / 2, (7 + 5**0.5) / 2])),
    "b": (np.array([[1, -1, 0, 0, 0], [-1, 2, -1, 0, 0], [0, -1, 2, -1, 0], [0, 0, -1, 2, -1], [0, 0, 0, -1, 2]], float),
          2 - 2 * np.cos((2 * np.arange(1, 6) - 1) * np.pi / 11)),
}


@pytest.mark.parametrize("name", ["a", "b"])
def test_lemma2_paper_graphs(name):
    """H of each paper graph is the hand-written matrix, and λmin(H) is the
    closed form (Lemma 2: positive, so H is positive definite)."""
    h_hand, eig = PAPER_H[name]
    a, b = mrmjax.paper_graph(name)
    g = mrmjax.make_graph(a, b)
    np.testing.assert_array_equal(np.asarray(mrmjax.h_matrix(g)), h_hand)
    assert float(mrmjax.lambda_min_h(g)) == pytest.approx(eig[0], rel=1e-12)
    assert eig[0] > 0
    np.testing.assert_allclose(np.linalg.eigvalsh(h_hand), eig, rtol=1e-12)  # the closed forms themselves


def test_lemma2_fails_without_leader_or_connectivity():
    """H is singular for a disconnected graph or b = 0 (Lemma 2's converse)."""
    a = mrmjax.ring(4)
    g = mrmjax.Graph(np.asarray(a), np.zeros(4))
    assert abs(float(mrmjax.lambda_min_h(g))) < 1e-12
    a2 = np.zeros((4, 4)); a2[0, 1] = a2[1, 0] = a2[2, 3] = a2[3, 2] = 1
    g2 = mrmjax.Graph(a2, np.array([1.0, 0, 0, 0]))
    assert abs(float(mrmjax.lambda_min_h(g2))) < 1e-12


def test_consensus_error_is_h_z_minus_b_z0():
    a, b = mrmjax.paper_graph("b")
    g = mrmjax.make_graph(a, b)
    z, z0 = np.random.default_rng(1).normal(size=(5, 2)), np.array([0.3, -0.2])
    expected = np.asarray(mrmjax.h_matrix(g)) @ z - b[:, None] * z0
    np.testing.assert_allclose(mrmjax.consensus_error(g, z, z0), expected, atol=1e-13)
    manual = [sum(a[i, j] * (z[i] - z[j]) for j in range(5)) + b[i] * (z[i] - z0) for i in range(5)]
    np.testing.assert_allclose(mrmjax.consensus_error(g, z, z0), manual, atol=1e-13)


@pytest.mark.parametrize("adj, b, match", [
    (np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0]]), [1, 0, 0], "not symmetric"),
    (np.array([[0, -1, 0], [-1, 0, 1], [0, 1, 0]]), [1, 0, 0], "negative"),
    (np.array([[1, 1, 0], [1, 0, 1], [0, 1, 0]]), [1, 0, 0], "self-loop"),
    (np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]]), [1, 0, 0], "disconnected"),
    (mrmjax.ring(3), [0, 0, 0], "no agent has leader access"),
    (mrmjax.ring(3), [1, 0], "one entry per agent"),
    (np.ones((2, 3)), [1, 0], "square"),
    (np.array([[0.0, np.nan], [np.nan, 0.0]]), [1, 0], "finite"),
    (np.zeros((1, 1)), [1], "at least 2"),
])
def test_bad_graphs_rejected(adj, b, match):
    with pytest.raises(GraphError, match=match):
        mrmjax.validate(adj, np.asarray(b, float))


def test_indefinite_allowed_on_request():
    a, b = mrmjax.validate(mrmjax.ring(3), np.zeros(3), allow_indefinite=True)
    assert a.shape == (3, 3)


@pytest.mark.parametrize("gen", [mrmjax.ring, mrmjax.path, mrmjax.star, mrmjax.complete])
def test_generators_connected_symmetric(gen):
    for n in (2, 5, 8):
        a = gen(n)
        mrmjax.validate(a, np.eye(n)[0])


def test_random_connected_seeded():
    a1, a2 = mrmjax.random_connected(7, 0.3, seed=3), mrmjax.random_connected(7, 0.3, seed=3)
    np.testing.assert_array_equal(a1, a2)
    mrmjax.validate(a1, np.eye(7)[0])


# -- directed graphs (spec section 10) ---------------------------------------------
def _directed_cycle(n):
    """The directed cycle 1 → 2 → … → n → 1 as ``[i, j]`` = ``i ← j`` edges."""
    return mrmjax.from_edges(n, [[i % n + 1, i] for i in range(1, n + 1)], directed=True)


def test_directed_cycle_h_and_its_eigenvalues():
    """H of the directed cycle with one leader edge (weight β into agent 1) is
    I − P + β e1 e1ᵀ (P the cyclic shift), whose characteristic polynomial is
    (μ − β) μ^(N−1) − (−1)^N, μ = λ − 1 (a bidiagonal matrix with one corner);
    with the leader at every agent H = (1 + β) I − P is circulant, eigenvalues
    1 + β − e^(2πik/N)."""
    n, beta = 5, 0.7
    a = _directed_cycle(n)
    assert a[1, 0] == 1 and a[0, n - 1] == 1 and a[0, 1] == 0  # 2 ← 1 and 1 ← n, not 1 ← 2
    shift = np.roll(np.eye(n), 1, axis=0)  # row i has its 1 at column i − 1
    b = np.zeros(n); b[0] = beta
    g = mrmjax.make_graph(a, b, directed=True)
    np.testing.assert_array_equal(np.asarray(mrmjax.h_matrix(g)), np.eye(n) - shift + np.diag(b))
    mu = np.roots(np.r_[1.0, -beta, np.zeros(n - 2), -(-1.0) ** n])
    eig = np.linalg.eigvals(np.asarray(mrmjax.h_matrix(g)))
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(mu + 1), atol=1e-12)
    assert mrmjax.min_real_eig_h(a, b) == pytest.approx(float((mu + 1).real.min()), abs=1e-12)
    assert (mu + 1).real.min() > 0
    full = np.full(n, beta)
    circ = 1 + beta - np.exp(2j * np.pi * np.arange(n) / n)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(np.asarray(mrmjax.h_matrix(mrmjax.Graph(a, full))))),
                               np.sort_complex(circ), atol=1e-12)
    assert mrmjax.min_real_eig_h(a, full) == pytest.approx(beta, abs=1e-12)  # k = 0: 1 + β − 1


def test_directed_consensus_uses_row_i(sim2):
    """Σ_j A_ij (z_i − z_j) + b_i (z_i − z0): row i of A is what agent i hears,
    in the generic term and in the closed-form path's (one team and a batch)."""
    from mrmjax.laws._c29_planar import _layout

    rng = np.random.default_rng(4)
    a = _directed_cycle(4) * np.array([1.0, 2.0, 3.0, 4.0])[:, None]  # distinct in-weights
    a[2, 0] = 0.5  # and one more edge, 3 ← 1
    b = np.array([1.5, 0.0, 0.0, 0.0])
    g = mrmjax.make_graph(a, b, directed=True)
    z, z0 = rng.normal(size=(4, 2)), np.array([0.3, -0.2])
    manual = np.array([sum(a[i, j] * (z[i] - z[j]) for j in range(4)) + b[i] * (z[i] - z0) for i in range(4)])
    np.testing.assert_allclose(mrmjax.consensus_error(g, z, z0), manual, atol=1e-13)
    p = sim2.params.replace(graph=g)
    y = {("q", 0): z[:, 0]}
    _, cons, _ = _layout(p, y, 0.0, False, 1)
    np.testing.assert_allclose(cons(z[:, 0], z0[0]), manual[:, 0], atol=1e-13)
    pb = jax.tree.map(lambda x: np.stack([x, 2 * x]), p)  # a batch of two teams, batch-minor columns
    _, cons_b, _ = _layout(pb, {("q", 0): np.stack([z[:, 0]] * 2, -1)}, 0.0, True, 1)
    np.testing.assert_allclose(cons_b(np.stack([z[:, 0]] * 2, -1), z0[0])[:, 1], 2 * manual[:, 0], atol=1e-13)


@pytest.mark.parametrize("edges, b, match", [
    ([[2, 1], [3, 2]], [1, 0, 0, 0], r"agents 4 are reached by no directed path"),
    ([[1, 2], [2, 3], [3, 4]], [1, 0, 0, 0], r"agents 2, 3, 4 are reached by no directed path"),  # edges point away
    ([[2, 1], [3, 2], [4, 3]], [0, 0, 0, 0], r"agents 1, 2, 3, 4 are reached"),
])
def test_directed_unreached_agents_named(edges, b, match):
    with pytest.raises(GraphError, match=match):
        mrmjax.validate(mrmjax.from_edges(4, edges, directed=True), np.asarray(b, float), directed=True)
    mrmjax.validate(mrmjax.from_edges(4, edges, directed=True), np.asarray(b, float), directed=True,
                    allow_indefinite=True)


def test_negative_weights_all_named():
    a = _directed_cycle(3)
    a[1, 0], a[0, 2] = -0.5, -2.0
    with pytest.raises(GraphError, match=r"A\[1,3\] = -2, A\[2,1\] = -0.5"):
        mrmjax.validate(a, np.array([1.0, 0, 0]), directed=True)
    with pytest.raises(GraphError, match=r"b\[2\] = -1"):
        mrmjax.validate(mrmjax.ring(3), np.array([1.0, -1.0, 0]))


def test_asymmetric_needs_directed():
    with pytest.raises(GraphError, match="directed = true"):
        mrmjax.validate(_directed_cycle(3), np.array([1.0, 0, 0]))
