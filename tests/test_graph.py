"""Graphs: Lemma 2, the consensus term, validation and generators."""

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
