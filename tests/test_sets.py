"""Set algebra: exactness of maps, sums and differences; reduction; containment; geometry.

Properties are checked with hypothesis over random sets and matrices; every set is drawn
from a seed so failures replay exactly.
"""

import itertools

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbnmpc.sets import (
    Box,
    Ellipsoid,
    HPolytope,
    Zonotope,
    is_subset,
    linear_map,
    minkowski_sum,
    pontryagin_difference,
)
from lbnmpc.sets.zonotope import EXACT_FACET_LIMIT

matplotlib.use("Agg")

PROPS = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**32 - 1)
dims = st.integers(1, 4)


# ---------------------------------------------------------------------- random sets
def rand_zono(rng, n, m=None, scale=1.0):
    m = int(rng.integers(0, 7)) if m is None else m
    return Zonotope(rng.uniform(-1, 1, n) * scale, rng.uniform(-1, 1, (n, m)) * scale)


def rand_box(rng, n):
    lo = rng.uniform(-2, 0.5, n)
    return Box(lo, lo + rng.uniform(0, 2, n))


def rand_poly(rng, n, extra=None):
    """A bounded polytope containing a ball around a random center."""
    extra = int(rng.integers(0, 2 * n + 1)) if extra is None else extra
    H = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(extra, n))])
    c = rng.uniform(-0.5, 0.5, n)
    h = H @ c + rng.uniform(0.5, 2.0, H.shape[0]) * np.linalg.norm(H, axis=1)
    return HPolytope(H, h)


def rand_ellipsoid(rng, n):
    L = rng.normal(size=(n, n))
    return Ellipsoid(L @ L.T + 0.2 * np.eye(n), float(rng.uniform(0.2, 2)),
                     rng.uniform(-1, 1, n))


def rand_dirs(rng, n, k=50):
    return rng.normal(size=(k, n))


def corners(Z):
    """All 2^m points c + G s, s ∈ {-1, 1}^m (the zonotope's vertices are among them)."""
    m = Z.n_generators
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=m))).T if m else \
        np.zeros((0, 1))
    return (Z.c[:, None] + Z.G @ signs).T


def close(a, b, tol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, float(np.abs(b).max())))


# ---------------------------------------------------------------------- linear map
@PROPS
@given(seeds, dims, st.integers(1, 5))
def test_linear_map_exact_for_zonotope_and_box(seed, n, p):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(p, n))
    d = rand_dirs(rng, p)
    for S in (rand_zono(rng, n), rand_box(rng, n)):
        image = M @ S
        assert isinstance(image, Zonotope)
        close(image.support(d), S.support(d @ M))
        close(linear_map(M, S).support(d), S.support(d @ M))


@PROPS
@given(seeds, dims)
def test_linear_map_exact_for_ellipsoid_and_hpolytope(seed, n):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n)) + 2 * np.eye(n)
    d = rand_dirs(rng, n)
    E = rand_ellipsoid(rng, n)
    close((M @ E).support(d), E.support(d @ M))
    P = rand_poly(rng, n)
    MP = M @ P
    # Membership, not LP-based support: x ∈ P iff M x ∈ M P, away from the boundary.
    x = rng.uniform(-3, 3, (400, n))
    slack = (x @ P.H.T - P.h).max(axis=1)
    keep = np.abs(slack) > 1e-9
    assert np.array_equal(P.contains(x[keep]), MP.contains(x[keep] @ M.T))


def test_linear_map_of_ellipsoid_or_polytope_needs_invertible_matrix():
    E = Ellipsoid(np.eye(3))
    with pytest.raises(ValueError, match="invertible"):
        np.ones((2, 3)) @ E
    with pytest.raises(ValueError, match="invertible"):
        np.zeros((3, 3)) @ Box.symmetric(np.ones(3)).to_hpolytope()


# ---------------------------------------------------------------------- Minkowski sum
@PROPS
@given(seeds, dims)
def test_minkowski_sum_exact(seed, n):
    rng = np.random.default_rng(seed)
    d = rand_dirs(rng, n)
    Z1, Z2, B1, B2 = rand_zono(rng, n), rand_zono(rng, n), rand_box(rng, n), rand_box(rng, n)
    for S1, S2 in ((Z1, Z2), (Z1, B1), (B1, Z1), (B1, B2)):
        close((S1 + S2).support(d), S1.support(d) + S2.support(d))
        close(minkowski_sum(S1, S2).support(d), S1.support(d) + S2.support(d))
    assert isinstance(B1 + B2, Box)
    v = rng.normal(size=n)
    for S in (Z1, B1, rand_ellipsoid(rng, n)):
        close((S + v).support(d), S.support(d) + d @ v)
        close((v + S).support(d), S.support(d) + d @ v)
    P = rand_poly(rng, n)
    x = rng.uniform(-3, 3, (200, n))
    assert np.array_equal((P + v).contains(x + v), P.contains(x))


def test_sums_without_an_exact_form_refuse():
    with pytest.raises(TypeError, match="Zonotope/Box"):
        Box.symmetric([1, 1]).to_hpolytope() + Box.symmetric([1, 1])
    with pytest.raises(TypeError):
        Ellipsoid(np.eye(2)) + Ellipsoid(np.eye(2))


# ---------------------------------------------------------------------- Pontryagin difference
@PROPS
@given(seeds, dims, st.integers(0, 4), st.booleans())
def test_pontryagin_difference_exact(seed, n, m, box_minuend):
    rng = np.random.default_rng(seed)
    X = Box.symmetric(rng.uniform(1, 3, n), rng.uniform(-1, 1, n)) if box_minuend else \
        rand_poly(rng, n)
    C = rand_zono(rng, n, m, scale=0.5)
    D = X - C
    assert isinstance(D, HPolytope)
    V = corners(C)
    Hx = X.to_hpolytope()
    x = rng.uniform(-3, 3, (300, n))
    # x ∈ X ⊖ C iff x + every vertex of C lies in X; skip points on the boundary.
    worst = ((x[:, None, :] + V[None]) @ Hx.H.T - Hx.h).max(axis=(1, 2))
    keep = np.abs(worst) > 1e-9
    assert np.array_equal(D.contains(x[keep]), worst[keep] <= 0)
    assert np.array_equal(pontryagin_difference(X, C).h, D.h)


def test_pontryagin_difference_of_box_by_box_and_vector():
    X = Box([-2, -1], [3, 1])
    D = X - Box([-0.5, -0.25], [1, 0.5])
    np.testing.assert_allclose(D.interval_hull().lb, [-1.5, -0.75])
    np.testing.assert_allclose(D.interval_hull().ub, [2, 0.5])
    assert (X - Box.symmetric([3, 3])).is_empty()
    np.testing.assert_allclose((X - np.array([1.0, 0])).interval_hull().ub, [2, 1])


# ---------------------------------------------------------------------- reduction
@PROPS
@given(seeds, dims, st.integers(0, 30), st.sampled_from([1, 1.5, 2, 3]),
       st.sampled_from(["girard", "pca", "box"]))
def test_reduce_is_outer_approximation(seed, n, m, order, method):
    rng = np.random.default_rng(seed)
    Z = rand_zono(rng, n, m)
    R = Z.reduce(order, method=method)
    assert R.n_generators <= max(order * n, n) + 1e-12
    d = rand_dirs(rng, n, 200)
    assert np.all(R.support(d) >= Z.support(d) - 1e-12 * (1 + np.abs(Z.support(d))))
    # Exact containment check on the corners when they are few.
    if Z.n_generators <= 10 and R.n_facet_combinations() <= EXACT_FACET_LIMIT:
        assert np.all(R.contains(corners(Z), tol=1e-9))


def test_reduce_rejects_bad_order():
    with pytest.raises(ValueError, match="order"):
        Zonotope(np.zeros(2), np.eye(2)).reduce(0.5)
    with pytest.raises(ValueError, match="method"):
        Zonotope(np.zeros(2), np.ones((2, 5))).reduce(1, method="nope")


# ---------------------------------------------------------------------- containment
@PROPS
@given(seeds, dims, st.floats(0.2, 3.0))
def test_is_subset_zonotope_in_polytope_agrees_with_vertices(seed, n, s):
    rng = np.random.default_rng(seed)
    Z = rand_zono(rng, n, int(rng.integers(0, 5)), scale=s)
    P = rand_poly(rng, n)
    V = corners(Z)
    margin = (V @ P.H.T - P.h).max()
    if abs(margin) < 1e-7:
        return
    assert Z.is_subset(P) == (margin <= 0)
    B = rand_box(rng, n)
    bm = max((V - B.ub).max(), (B.lb - V).max())
    if abs(bm) > 1e-7:
        assert Z.is_subset(B) == (bm <= 0)


@settings(max_examples=25, deadline=None)
@given(seeds, dims, st.floats(0.3, 3.0))
def test_is_subset_zonotope_in_zonotope(seed, n, s):
    rng = np.random.default_rng(seed)
    Z2 = Zonotope(rng.uniform(-0.3, 0.3, n), rng.uniform(-1, 1, (n, n + 1)) + np.eye(n, n + 1))
    Z1 = Zonotope(Z2.c + rng.uniform(-0.2, 0.2, n), rng.uniform(-1, 1, (n, 3)) * 0.3 * s)
    V = corners(Z1)
    H = Z2.to_hpolytope()
    margin = (V @ H.H.T - H.h).max()
    if abs(margin) < 1e-6:
        return
    truth = margin <= 0
    assert Z1.is_subset(Z2, method="exact") == truth
    # The LP condition is sufficient only: True must be right, False may be conservative.
    if Z1.is_subset(Z2, method="lp"):
        assert truth
    # Scaled copies are always inside (the LP finds Γ = I / 2).
    assert (0.5 * (Z2 + (-Z2.c)) + Z2.c).is_subset(Z2, method="lp")


@PROPS
@given(seeds, dims, st.floats(0.2, 3.0))
def test_is_subset_polytope_and_ellipsoid_agree_with_sampling(seed, n, s):
    rng = np.random.default_rng(seed)
    P2 = rand_poly(rng, n)
    P1 = s * rand_poly(rng, n)
    V = P1.vertices_nd()
    margin = (V @ P2.H.T - P2.h).max()
    if abs(margin) > 1e-6:
        assert P1.is_subset(P2) == (margin <= 0)
    E = s * rand_ellipsoid(rng, n)
    u = rng.normal(size=(4000, n))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    L = np.linalg.cholesky(E.shape_matrix)
    boundary = E.c + u @ L.T
    viol = (boundary @ P2.H.T - P2.h).max()
    inside = E.is_subset(P2)
    if inside:
        assert viol <= 1e-9
    elif viol < -1e-2:  # sampled boundary well inside: the exact test must not say False
        pytest.fail("Ellipsoid.is_subset said False but dense boundary samples are inside")
    E2 = rand_ellipsoid(rng, n)
    q = np.einsum("ij,jk,ik->i", boundary - E2.c, E2.P, boundary - E2.c) - E2.alpha
    if E.is_subset(E2):
        assert q.max() <= 1e-7 * E2.alpha
    elif q.max() < -1e-2 * E2.alpha:
        pytest.fail("Ellipsoid ⊆ Ellipsoid said False but boundary samples are inside")
    # A zonotope inside an ellipsoid: exact by its corners.
    Z = rand_zono(rng, n, 3, scale=0.3 * s)
    qz = np.einsum("ij,jk,ik->i", corners(Z) - E2.c, E2.P, corners(Z) - E2.c).max()
    if abs(qz - E2.alpha) > 1e-7:
        assert Z.is_subset(E2) == (qz <= E2.alpha)


@PROPS
@given(seeds, dims)
def test_contains_vectorized_matches_single_and_support(seed, n):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-3, 3, (30, n))
    for S in (rand_zono(rng, n), rand_box(rng, n), rand_poly(rng, n), rand_ellipsoid(rng, n)):
        many = S.contains(x)
        assert many.shape == (30,)
        assert [S.contains(xi) for xi in x] == list(many)
        hull = S.interval_hull()
        assert np.all(hull.contains(x[many], tol=1e-9))


def test_zonotope_membership_by_lp_matches_facets():
    rng = np.random.default_rng(7)
    Z = Zonotope(rng.normal(size=4), rng.normal(size=(4, 30)))
    assert Z.n_facet_combinations() > EXACT_FACET_LIMIT  # contains() takes the LP path
    x = Z.c + rng.uniform(-25, 25, (150, 4))
    H = Zonotope(Z.c, Z.G).to_hpolytope()  # a copy: Z keeps no cached H-form
    assert getattr(Z, "_hrep", None) is None
    slack = (x @ H.H.T - H.h).max(axis=1)
    keep = np.abs(slack) > 1e-7
    assert 10 < np.sum(slack[keep] <= 0) < keep.sum() - 10
    assert np.array_equal(Z.contains(x[keep]), slack[keep] <= 0)


def test_zonotope_facets_match_support():
    rng = np.random.default_rng(3)
    for n, m in ((1, 3), (2, 5), (3, 6), (4, 6)):
        Z = rand_zono(rng, n, m)
        H = Z.to_hpolytope()
        np.testing.assert_allclose(H.h, Z.support(H.H), atol=1e-12)
        d = rng.normal(size=(20, n))
        np.testing.assert_allclose(H.support(d), Z.support(d), rtol=1e-7, atol=1e-7)
    flat = Zonotope(np.zeros(3), [[1.0, 0.5], [0.0, 1.0], [0.0, 0.0]])
    assert flat.contains([0.5, 0.2, 0.0]) and not flat.contains([0.5, 0.2, 1e-3])


# ---------------------------------------------------------------------- 2-D projections
@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(2, 4))
def test_vertices_are_exact_projections(seed, n):
    rng = np.random.default_rng(seed)
    dims_ = tuple(rng.choice(n, 2, replace=False))
    d2 = rng.normal(size=(30, 2))
    d = np.zeros((30, n))
    d[:, dims_[0]], d[:, dims_[1]] = d2[:, 0], d2[:, 1]
    for S in (rand_zono(rng, n), rand_box(rng, n), rand_poly(rng, n)):
        V = S.vertices(dims_)
        close((V @ d2.T).max(axis=0), S.support(d), 1e-7)
    E = rand_ellipsoid(rng, n)
    V = E.vertices(dims_, n_points=2000)
    h = E.support(d)
    assert np.all((V @ d2.T).max(axis=0) <= h + 1e-9)
    assert np.all((V @ d2.T).max(axis=0) >= h - 1e-4 * np.linalg.norm(d2, axis=1) * 10)


def test_plot_draws_every_kind():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    rng = np.random.default_rng(0)
    for S in (rand_zono(rng, 3, 4), rand_box(rng, 3), rand_poly(rng, 3), rand_ellipsoid(rng, 3),
              Zonotope.point([0.0, 1.0, 2.0]), Zonotope([0.0, 0, 0], [[1.0], [0], [0]])):
        artist = S.plot(ax, dims=(0, 2))
        xy = artist.get_xy() if hasattr(artist, "get_xy") else np.asarray(artist.get_xydata())
        # A closed polygon repeats its first vertex: compare the sets of points.
        assert {tuple(p) for p in np.round(xy, 12)} == \
            {tuple(p) for p in np.round(S.vertices((0, 2)), 12)}
    plt.close(fig)


# ---------------------------------------------------------------------- bad input
def test_dimension_mismatch_errors_name_both_dimensions():
    Z2, Z3 = Zonotope(np.zeros(2), np.eye(2)), Zonotope(np.zeros(3), np.eye(3))
    for op in (lambda: Z2 + Z3, lambda: Box.symmetric([1, 1]).to_hpolytope() - Z3,
               lambda: Z2.is_subset(Z3), lambda: is_subset(Box.symmetric([1, 1]), Z3)):
        with pytest.raises(ValueError, match=r"dimension 2.*dimension 3|dimension 3.*dimension 2"):
            op()
    with pytest.raises(ValueError, match="3 columns.*dimension 2"):
        np.eye(3) @ Z2
    with pytest.raises(ValueError, match="dimension 2.*dimension 3"):
        Z2 + np.ones(3)
    with pytest.raises(ValueError, match="columns"):
        Z2.support(np.ones(3))
    with pytest.raises(ValueError, match="columns"):
        Z2.contains(np.ones((4, 3)))
    with pytest.raises(ValueError, match="dimension mismatch"):
        Zonotope(np.zeros(2), np.ones((3, 2)))
    with pytest.raises(ValueError, match="dimension mismatch"):
        Ellipsoid(np.eye(2), 1.0, np.zeros(3))
    with pytest.raises(ValueError, match="dims"):
        Z2.vertices((0, 2))


def test_unbounded_or_empty_polytopes_where_bounded_required():
    half = HPolytope([[1.0, 0.0]], [1.0])
    for op in (half.interval_hull, half.vertices, half.vertices_nd):
        with pytest.raises(ValueError, match="bounded"):
            op()
    assert half.support([-1.0, 0]) == np.inf
    empty = HPolytope([[1.0, 0], [-1.0, 0]], [-1.0, -1.0])
    assert empty.is_empty()
    with pytest.raises(ValueError, match="non-empty"):
        empty.vertices()
    assert empty.is_subset(Box.symmetric([0.1, 0.1]))
    with pytest.raises(ValueError, match="bounded"):
        Box.symmetric([1, 1]) - half
    with pytest.raises(ValueError, match="definite"):
        Ellipsoid(-np.eye(2))
    with pytest.raises(ValueError, match="alpha"):
        Ellipsoid(np.eye(2), alpha=0.0)


def test_constructor_fast_paths_keep_the_checks():
    """Box / HPolytope / reachable_tube validate float64 arrays on a fast path; the
    errors (and the accepted inputs) are those of the checked path."""
    from lbnmpc.tubes import reachable_tube

    for lb, ub, match in [([0, np.inf], [1, 1], "lb must be finite"),
                          ([0, 0], [1, np.nan], "ub must be finite"),
                          ([0, 2.0], [1, 1], "coordinate 1"),
                          ([0, 0], [1, 1, 1], "length 2"),
                          (np.zeros((2, 1)) + [[0], [1]], [1, 2], None)]:
        if match is None:
            B = Box(np.asarray(lb, float), np.asarray(ub, float))
            assert B.lb.shape == (2,) and not B.lb.flags.writeable
            continue
        with pytest.raises(ValueError, match=match):
            Box(np.asarray(lb, float), np.asarray(ub, float))
    H = np.vstack([np.eye(2), -np.eye(2)])
    with pytest.raises(ValueError, match="row 2 of H is zero"):
        HPolytope(np.vstack([H[:2], np.zeros((1, 2)), H[2:]]), np.ones(5))
    with pytest.raises(ValueError, match="H must be finite"):
        HPolytope(np.where(H == 1, np.inf, H), np.ones(4))
    with pytest.raises(ValueError, match="h must be finite"):
        HPolytope(H, np.array([1, 1, np.nan, 1.0]))
    big = np.vstack([np.eye(20), np.zeros((1, 20)), -np.eye(20)])  # > 256 entries
    with pytest.raises(ValueError, match="row 20 of H is zero"):
        HPolytope(big, np.ones(41))
    P = HPolytope(1e-200 * H, np.ones(4))  # tiny rows are not zero rows
    assert P.n_facets == 4
    with pytest.raises(ValueError, match="A_K must be finite"):
        reachable_tube(np.array([[np.nan, 0], [0, 0.5]]), Box.symmetric([1, 1]), 3)
    with np.errstate(over="ignore"), pytest.raises(ValueError, match="finite"):
        reachable_tube(0.5 * np.eye(2), Box(np.array([-1e308, 0]), np.array([1e308, 1])), 3)


# ---------------------------------------------------------------------- API of a value type
def test_constructors_copy_their_inputs():
    """A set owns its arrays: the caller's stay writable, and later writes don't leak in."""
    lb, ub = np.zeros(3), np.ones(3)
    boxes = []
    for k in range(3):  # the loop of the issue: refill the same buffers, build a box
        lb[:] = -k - 1.0
        ub[:] = k + 1.0
        boxes.append(Box(lb, ub))
    assert lb.flags.writeable and ub.flags.writeable
    assert [float(B.ub[0]) for B in boxes] == [1.0, 2.0, 3.0]
    c, G = np.zeros(2), np.eye(2)
    Z = Zonotope(c, G)
    H, h = np.vstack([np.eye(2), -np.eye(2)]), np.ones(4)
    P = HPolytope(H, h)
    E = Ellipsoid(np.eye(2), 1.0, c)
    col = np.zeros((2, 1))  # as_vector reshapes a column to a view: still not shared
    Bc = Box(col, col + 1)
    for a in (c, G, H, h, col):
        assert a.flags.writeable
        a += 5.0
    assert not Z.c.any() and np.array_equal(Z.G, np.eye(2))
    assert np.array_equal(P.h, np.ones(4)) and not E.c.any() and not Bc.lb.any()
    for arr in (boxes[0].lb, Z.c, Z.G, P.H, P.h, E.c, E.P):
        assert not arr.flags.writeable  # the copies are frozen
        with pytest.raises(ValueError):
            arr[0] = 1.0


def test_minus_vector_is_a_translation_keeping_the_type():
    """``S - v`` translates (same type, no facet enumeration); ``S - T`` is ``S ⊖ T``."""
    v = np.array([0.5, -1.0])
    rng = np.random.default_rng(3)
    # 30 generators in R^2 are cheap to translate; their H-form would be 30 facet pairs,
    # and in R^6 with 60 generators (C(60, 5) > 5e6 subsets) facet enumeration raises.
    Z = Zonotope(rng.normal(size=2), rng.normal(size=(2, 30)))
    big = Zonotope(np.zeros(6), rng.normal(size=(6, 60)))
    B = Box(np.zeros(2), np.ones(2))
    E = Ellipsoid(np.diag([1.0, 4.0]), 2.0, np.ones(2))
    P = B.to_hpolytope()
    for S in (Z, B, E, P):
        T = S - v
        assert type(T) is type(S)
        D = rng.normal(size=(20, 2))
        assert np.allclose(T.support(D), S.support(D) - D @ v)
        assert np.allclose((S + (-v)).support(D), T.support(D))
    Tb = big - np.ones(6)
    assert type(Tb) is Zonotope and np.array_equal(Tb.c, -np.ones(6))
    with pytest.raises(ValueError, match="generator subsets"):
        pontryagin_difference(big, np.ones(6))  # the function itself keeps its H-form
    # With a set on the right it stays the Pontryagin difference (an H-polytope).
    small = Box(np.full(2, 0.25), np.full(2, 0.5))
    D = B - small
    assert type(D) is HPolytope
    assert np.allclose(D.interval_hull().lb, [-0.25, -0.25])
    assert np.allclose(D.interval_hull().ub, [0.5, 0.5])
    with pytest.raises(TypeError, match="cannot subtract a str"):
        B - "a"  # noqa: B018
    with pytest.raises(ValueError, match="dimension"):
        B - np.ones(3)  # noqa: B018


# ---------------------------------------------------------------------- the move from tubes
OLD_MODULES = ["box", "zonotope", "hpolytope", "ellipsoid", "operations", "serialize"]


@pytest.mark.parametrize("name", ["Box", "Zonotope", "HPolytope", "Ellipsoid", "as_set",
                                  "as_polytope", "linear_map", "minkowski_sum", "scale",
                                  "pontryagin_difference", "is_subset", "set_to_dict",
                                  "set_from_dict"])
def test_old_tubes_names_warn_and_are_the_sets_names(name):
    import lbnmpc.sets
    import lbnmpc.tubes

    with pytest.warns(DeprecationWarning, match=f"lbnmpc.sets.{name}"):
        old = getattr(lbnmpc.tubes, name)
    assert old is getattr(lbnmpc.sets, name)
    with pytest.raises(AttributeError):
        lbnmpc.tubes.no_such_name  # noqa: B018


@pytest.mark.parametrize("module", OLD_MODULES)
def test_old_tubes_modules_warn_and_alias_the_sets_modules(module):
    import importlib
    import sys

    sys.modules.pop(f"lbnmpc.tubes.{module}", None)  # warn on this import, not a cached one
    with pytest.warns(DeprecationWarning, match=f"lbnmpc.sets.{module}"):
        old = importlib.import_module(f"lbnmpc.tubes.{module}")
    new = importlib.import_module(f"lbnmpc.sets.{module}")
    for name in [n for n in vars(new) if not n.startswith("_")]:
        assert getattr(old, name) is getattr(new, name)


@pytest.mark.slow
def test_library_itself_triggers_no_deprecation_warning():
    """A fresh interpreter: import lbnmpc, design the arm, save/load; no lbnmpc warning."""
    import os
    import subprocess
    import sys

    code = """
import warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import numpy as np
    import lbnmpc
    from lbnmpc.plants import two_link_manipulator
    region = ([-np.pi / 2] * 2 + [-0.5] * 2, [np.pi / 2] * 2 + [0.5] * 2)
    from lbnmpc.design_options import TerminalOptions, WOptions
    d = lbnmpc.design(two_link_manipulator(), 3000 * np.eye(4), np.eye(2), 3,
                      terminal=TerminalOptions(tau=30.0),
                      W=WOptions(region_x=region, samples=2000), verification=False)
    d.summary()
    import lbnmpc.cli, lbnmpc.campaign, lbnmpc.reproduce, lbnmpc.display, lbnmpc.plotting
ours = [w for w in caught if issubclass(w.category, DeprecationWarning)
        and ("lbnmpc" in str(w.message) or "lbnmpc" in w.filename)]
assert not ours, [f"{w.filename}:{w.lineno}: {w.message}" for w in ours]
print("ok")
"""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]


def test_a_planar_zonotope_with_thousands_of_generators_is_tested_exactly_and_fast(
        monkeypatch):
    # 2m facets: the exact test is cheap where the LP (m1 x m2 unknowns) ran out of memory
    import lbnmpc.sets.operations as ops

    def no_lp(*a, **k):
        raise AssertionError("the LP was used for a planar zonotope")

    monkeypatch.setattr(ops, "_zonotope_in_zonotope_lp", no_lp)
    rng = np.random.default_rng(3)
    big = Zonotope(np.zeros(2), rng.normal(size=(2, 2500)))
    inner = Zonotope(np.zeros(2), 0.5 * big.G[:, :40])
    outside = Zonotope(np.zeros(2), 1.01 * big.G[:, :2500])
    assert big.n_facet_combinations() > 2000
    assert inner.is_subset(big)
    assert not outside.is_subset(big)
