"""Leader trajectory: analytic derivatives, autodiff derivatives, Eq. (16) bounds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax


def test_circle_derivatives_match_autodiff():
    circle = mrmjax.paper_circle()
    generic = mrmjax.LeaderFunction(lambda t: jnp.stack([1 + 0.5 * jnp.cos(t), 1 + 0.5 * jnp.sin(t)]))
    for t in (0.0, 0.7, 3.0):
        np.testing.assert_allclose(circle.derivatives(jnp.asarray(t), 4), generic.derivatives(jnp.asarray(t), 4), atol=1e-13)


def test_observer_bounds_closed_form():
    """Spec section 3: for the paper's circle and k1 = 2, c1 = c2 = 0.5 √10."""
    c1, c2 = mrmjax.observer_bounds(mrmjax.paper_circle(), 2.0, 20.0)
    assert c1 == pytest.approx(0.5 * np.sqrt(10), rel=1e-9)
    assert c2 == pytest.approx(0.5 * np.sqrt(10), rel=1e-9)


def test_circle_derivatives_broadcast_over_array_t():
    """An array ``t`` gives its axes last, equal to mapping over it."""
    c = mrmjax.paper_circle()
    ts = jnp.linspace(0.0, 7.0, 5)
    np.testing.assert_allclose(c.derivatives(ts, 3), jnp.moveaxis(jax.vmap(lambda t: c.derivatives(t, 3))(ts), 0, -1),
                               rtol=0, atol=1e-15)
    # The quarter-turn recursion is the k-th derivative of cos and sin.
    t = jnp.asarray(0.7)
    np.testing.assert_allclose(c.derivatives(t, 4)[4], 0.5 * jnp.stack([jnp.cos(t), jnp.sin(t)]), atol=1e-15)


# -- the TOML leaders: circle in any plane, helix, Lissajous, waypoints -----------------
from mrmjax.network._leader import LeaderError, leader_from_config  # noqa: E402

_TILTED = {"kind": "circle", "center": [0.4, -0.1, 0.3], "radius": 0.15, "omega": 1.3, "phase": 0.4, "normal": [1.0, 0.2, 1.0]}
_LEADERS = {
    "circle3": _TILTED,
    "circle2_axes": {"kind": "circle", "center": [0.7, 1.1], "radius": 0.3, "omega": -0.8, "phase": 1.1,
                     "axes": [[0.6, 0.8], [0.8, -0.6]]},
    "helix": {**_TILTED, "kind": "helix", "rise": 0.021},
    "lissajous": {"kind": "lissajous", "amplitude": [0.2, 0.13, 0.07], "omega": [0.9, 1.8, 0.5],
                  "phase": [0.1, -0.3, 0.7], "offset": [0.5, 0.2, 0.35]},
    "waypoints_closed": {"kind": "waypoints", "points": [[0.5, 0.0, 0.2], [0.6, 0.2, 0.3], [0.4, 0.35, 0.25],
                                                         [0.3, 0.1, 0.1]], "times": [0.0, 1.5, 4.0, 5.0, 7.5]},
    "waypoints_open": {"kind": "waypoints", "points": [[0.5, 0.0], [0.6, 0.2], [0.4, 0.5]], "times": [-0.5, 2.0, 3.5],
                       "closed": False},
}


def _build(name, dtype=jnp.float64):
    cfg = _LEADERS[name]
    n_x = len(cfg.get("center", cfg.get("offset", cfg.get("points", [[0, 0]])[0])))
    return leader_from_config(cfg, n_x, horizon=3.0, dtype=dtype)


@pytest.mark.parametrize("name", sorted(_LEADERS))
def test_leader_derivatives_match_autodiff_of_position(name):
    """Each leader's closed-form derivatives to order 4 against nested
    ``jacfwd`` of its position alone (at a knot of the waypoints too, and past
    the wrap of the closed ones)."""
    lead = _build(name)
    by_ad = jax.jit(mrmjax.LeaderFunction(lambda t: lead.derivatives(t, 0)[0]).derivatives, static_argnums=1)
    closed = jax.jit(lead.derivatives, static_argnums=1)
    for t in (0.37, 1.9, 3.1, 9.2):
        np.testing.assert_allclose(closed(jnp.asarray(t), 4), by_ad(jnp.asarray(t), 4), rtol=1e-10, atol=1e-12)
    single = jax.jit(_build(name, jnp.float32).derivatives, static_argnums=1)(jnp.float32(1.9), 4)
    assert single.dtype == jnp.float32
    np.testing.assert_allclose(single, closed(jnp.asarray(1.9), 4), rtol=2e-4, atol=2e-5)


def test_circle_in_a_plane_and_helix_geometry():
    """The tilted circle stays in its plane at its radius; the helix climbs the
    normal at ``rise``; ``axes = I`` in 2-D is the paper's formula."""
    c, h = _build("circle3"), _build("helix")
    n = np.asarray([1.0, 0.2, 1.0]) / np.linalg.norm([1.0, 0.2, 1.0])
    for t in (0.0, 1.0, 2.5):
        x = np.asarray(c.derivatives(jnp.asarray(t), 0)[0]) - [0.4, -0.1, 0.3]
        assert abs(x @ n) < 1e-14 and np.linalg.norm(x) == pytest.approx(0.15, rel=1e-14)
        lift = np.asarray(h.derivatives(jnp.asarray(t), 0)[0] - c.derivatives(jnp.asarray(t), 0)[0])
        np.testing.assert_allclose(lift, 0.021 * t * n, atol=1e-15)
    # phase 0 starts on u, the base x axis projected onto the plane
    u = np.asarray([1.0, 0.0, 0.0]) - n[0] * n
    np.testing.assert_allclose(c.axes[0], u / np.linalg.norm(u), atol=1e-15)
    paper = mrmjax.paper_circle()
    turned = mrmjax.Circle(paper.center, paper.radius, paper.omega, paper.phase, jnp.eye(2))
    np.testing.assert_allclose(turned.derivatives(jnp.asarray(0.8), 4), paper.derivatives(jnp.asarray(0.8), 4), atol=1e-15)


def test_observer_bounds_tilted_circle_closed_form():
    """``c1 = r ω² √(ω² + (k1+1)²)``, ``c2 = ω c1`` in any plane (k1 = 1.5)."""
    c1, c2 = mrmjax.observer_bounds(_build("circle3"), 1.5, 10.0)
    expected = 0.15 * 1.3**2 * np.sqrt(1.3**2 + 2.5**2)
    assert c1 == pytest.approx(expected, rel=1e-12) and c2 == pytest.approx(1.3 * expected, rel=1e-12)


@pytest.mark.parametrize("name", ["waypoints_closed", "waypoints_open"])
def test_waypoints_pass_through_with_continuous_fourth_derivative(name):
    """Through every waypoint at its time; derivatives 1-4 equal from both
    sides of every knot (the wrap of a closed path too), computed from each
    piece's polynomial; the 4th derivative (piecewise linear) bounded by its
    knot values on a fine grid; an open path at rest at both ends."""
    cfg, lead = _LEADERS[name], _build(name)
    knots, coef = np.asarray(lead.knots), np.asarray(lead.coef)
    h = np.diff(knots)
    pts = np.asarray(cfg["points"] + (cfg["points"][:1] if lead.closed else []))
    np.testing.assert_allclose(coef[:, 0], pts[:-1], atol=1e-14)
    np.testing.assert_allclose(coef.sum(1), pts[1:], atol=1e-13)

    def piece(j, d, u):  # the d-th derivative of piece j at u, by numpy's own polynomial derivative
        return np.stack([np.polynomial.polynomial.polyval(u, np.polynomial.polynomial.polyder(coef[j, :, a], d))
                         for a in range(coef.shape[2])]) / h[j] ** d

    joins = [(j, j + 1) for j in range(len(h) - 1)] + ([(len(h) - 1, 0)] if lead.closed else [])
    for j, k in joins:
        for d in range(1, 5):
            np.testing.assert_allclose(piece(j, d, 1.0), piece(k, d, 0.0), rtol=1e-9, atol=1e-9)
        assert np.max(np.abs(piece(j, 5, 1.0) - piece(k, 5, 0.0))) > 1e-6  # quintic: the 5th jumps
    if not lead.closed:
        for d in (1, 2):
            np.testing.assert_allclose([piece(0, d, 0.0), piece(len(h) - 1, d, 1.0)], 0.0, atol=1e-12)
    ts = np.concatenate([knots, np.linspace(knots[0], knots[-1], 2001)])
    d = np.asarray(jax.jit(jax.vmap(lambda t: lead.derivatives(t, 4)))(jnp.asarray(ts)))
    np.testing.assert_allclose(d[:len(knots), 0], pts, atol=1e-13)
    at_knots = max(np.max(np.abs(piece(j, 4, u))) for j in range(len(h)) for u in (0.0, 1.0))
    assert np.all(np.isfinite(d)) and np.max(np.abs(d[:, 4])) <= at_knots * (1 + 1e-9)


@pytest.mark.parametrize("cfg, n_x, match", [
    ({"kind": "spiral", "center": [0, 0]}, 2, r"leader.kind = 'spiral' is unknown"),
    ({**_TILTED, "center": [0.4, 0.1]}, 3, r"leader.center must be numbers of shape \(3,\)"),
    ({k: v for k, v in _TILTED.items() if k != "normal"}, 3, r"3-D needs its plane.*leader.normal"),
    ({**{k: v for k, v in _TILTED.items() if k != "normal"}, "axes": [[1, 0, 0], [0.1, 1, 0]]}, 3,
     r"leader.axes must be two orthonormal rows"),
    ({**_TILTED, "axes": [[1, 0, 0], [0, 1, 0]]}, 3, r"one of axes.*or normal"),
    ({**_TILTED, "kind": "helix"}, 3, r"leader.rise is missing"),
    ({**_TILTED, "rise": 0.1}, 3, r"leader.rise does not apply to kind = 'circle'"),
    ({"kind": "lissajous", "amplitude": [1, 1], "omega": [1, 2, 3], "offset": [0, 0]}, 2,
     r"leader.omega must be numbers of shape \(2,\)"),
    ({"kind": "waypoints", "points": [[0, 0, 0]], "period": 5.0}, 3, r"leader.points has 1 waypoint.*at least 2"),
    ({"kind": "waypoints", "points": [[0, 0], [1, 0], [0, 1]], "times": [0, 1, 2]}, 2,
     r"leader.times must hold 4 increasing times \(s\), one per point plus one for the return to the first point \(closed = true\); got 3"),
    ({"kind": "waypoints", "points": [[0, 0], [1, 0]], "times": [0, 2, 1]}, 2, r"strictly increasing"),
    ({"kind": "waypoints", "points": [[0, 0], [1, 0]], "times": [0, 2], "closed": False}, 2,
     r"leader.times spans \[0, 2\] s.*horizon \[0, 3\]"),
])
def test_bad_leader_tables_name_the_key(cfg, n_x, match):
    with pytest.raises(LeaderError, match=match):
        leader_from_config(cfg, n_x, horizon=3.0)


def test_scenario_leader_kinds_and_errors():
    """A scenario's ``[leader]`` of another kind replaces the default circle
    (no leftover keys), and a bad one is a ScenarioError naming the key."""
    sc = mrmjax.load_scenario("sim2", overrides={"leader": _LEADERS["waypoints_open"] | {"times": [0.0, 10.0, 20.0]}})
    assert isinstance(sc.params.leader, mrmjax.Waypoints) and not sc.params.leader.closed
    with pytest.raises(mrmjax.ScenarioError, match=r"leader.normal applies to a 3-D task; this task is 2-D"):
        mrmjax.load_scenario("sim2", overrides={"leader": {"normal": [0, 0, 1]}})
    # The task's dimension is named where the error is about a point's, and only there.
    with pytest.raises(mrmjax.ScenarioError, match=r"leader.center must be numbers of shape \(2,\), got shape \(3,\) "
                       r"\(a 2-D task\)$"):
        mrmjax.load_scenario("sim2", overrides={"leader": {"center": [1.0, 1.0, 0.0]}})
    with pytest.raises(mrmjax.ScenarioError, match=r"leader.times must hold 4 increasing times .* got 3$") as err:
        mrmjax.load_scenario("sim2", overrides={"leader": {"kind": "waypoints", "points": [[1, 1], [1.5, 1], [1, 1.5]],
                                                           "times": [0.0, 1.0, 2.0]}})
    assert "-D task" not in str(err.value)
