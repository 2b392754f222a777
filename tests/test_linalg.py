"""The small linear-algebra helpers: values equal to numpy's, and derivatives equal to the derivatives of the plain
formulas, in forward and reverse mode, broadcast shapes included: in the component form everything sees, and with the
multiply-and-sum tangent rules that reverse_mode_tangents() switches on for the package's own backward pass."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from formation_jax._math.linalg import cross, expm3, inv3, matvec, reverse_mode_tangents

RNG = np.random.default_rng(7)


def _plain_matvec(A, x):
    return jnp.sum(A * x[..., None, :], axis=-1)


SHAPES = [((3,), (3,)), ((4, 3), (4, 3)), ((3,), (5, 3)), ((2, 1, 3), (4, 3))]


@pytest.fixture(params=["component", "reverse"])
def mode(request):
    """Each test twice: as traced outside and inside reverse_mode_tangents() (the rules are chosen when traced)."""
    if request.param == "reverse":
        with reverse_mode_tangents():
            assert "pad" not in str(jax.make_jaxpr(jax.grad(lambda a: jnp.sum(cross(a, a[::-1]))))(jnp.ones(3)))
            yield request.param
    else:
        yield request.param


def test_the_switch_chooses_the_rules_when_traced():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    plain = str(jax.make_jaxpr(jax.grad(lambda a: jnp.sum(cross(a, b))))(a))
    with reverse_mode_tangents():
        reverse = str(jax.make_jaxpr(jax.grad(lambda a: jnp.sum(cross(a, b))))(a))
    # the component form's transpose pads each slice of the tangent; the reverse rules' does not
    assert "pad" in plain and "pad" not in reverse
    assert str(jax.make_jaxpr(jax.grad(lambda a: jnp.sum(cross(a, b))))(a)) == plain  # the switch is off again


@pytest.mark.parametrize("sa,sb", SHAPES)
def test_cross_value_and_derivatives(sa, sb, mode):
    a, b = RNG.normal(size=sa), RNG.normal(size=sb)
    np.testing.assert_array_equal(cross(a, b), jnp.cross(a, b))
    np.testing.assert_allclose(cross(a, b), np.cross(a, b), rtol=1e-14, atol=1e-14)
    da, db = RNG.normal(size=sa), RNG.normal(size=sb)
    for tangents in ((da, db), (da, jnp.zeros(sb)), (jnp.zeros(sa), db)):
        _, t = jax.jvp(cross, (a, b), tangents)
        _, t_ref = jax.jvp(jnp.cross, (a, b), tangents)
        np.testing.assert_allclose(t, t_ref, rtol=1e-13, atol=1e-14)
    ct = RNG.normal(size=np.broadcast_shapes(sa, sb))
    got = jax.vjp(cross, a, b)[1](ct)
    ref = jax.vjp(jnp.cross, a, b)[1](ct)
    for g, r in zip(got, ref, strict=True):
        assert g.shape == r.shape
        np.testing.assert_allclose(g, r, rtol=1e-13, atol=1e-14)
    # one argument differentiated, the other a constant (a symbolic-zero tangent)
    g_b = jax.grad(lambda b: jnp.sum(ct * cross(a, b)))(b)
    np.testing.assert_allclose(g_b, jax.grad(lambda b: jnp.sum(ct * jnp.cross(a, b)))(b), rtol=1e-13, atol=1e-14)
    check_grads(cross, (a, b), order=2 if sa == sb == (3,) else 1, modes=("fwd", "rev"))


@pytest.mark.parametrize("sA,sx", [((3, 3), (3,)), ((5, 3, 3), (5, 3)), ((3, 3), (4, 3)), ((6, 3, 3), (3,))])
def test_matvec_value_and_derivatives(sA, sx, mode):
    A, x = RNG.normal(size=sA), RNG.normal(size=sx)
    np.testing.assert_allclose(matvec(A, x), np.einsum("...ij,...j->...i", A, x), rtol=1e-14, atol=1e-14)
    dA, dx = RNG.normal(size=sA), RNG.normal(size=sx)
    for tangents in ((dA, dx), (dA, jnp.zeros(sx)), (jnp.zeros(sA), dx)):
        _, t = jax.jvp(matvec, (A, x), tangents)
        _, t_ref = jax.jvp(_plain_matvec, (A, x), tangents)
        np.testing.assert_allclose(t, t_ref, rtol=1e-13, atol=1e-14)
    ct = RNG.normal(size=jnp.broadcast_shapes(sA[:-1], sx))
    got = jax.vjp(matvec, A, x)[1](ct)
    ref = jax.vjp(_plain_matvec, A, x)[1](ct)
    for g, r in zip(got, ref, strict=True):
        assert g.shape == r.shape
        np.testing.assert_allclose(g, r, rtol=1e-13, atol=1e-14)
    check_grads(matvec, (A, x), order=2 if sx == (3,) and sA == (3, 3) else 1, modes=("fwd", "rev"))


def test_derivatives_under_jit_and_vmap(mode):
    a, b, ct = (RNG.normal(size=(8, 3)) for _ in range(3))
    f = jax.jit(jax.vmap(lambda a, b, ct: jax.vjp(cross, a, b)[1](ct)))
    ref = jax.vmap(lambda a, b, ct: jax.vjp(jnp.cross, a, b)[1](ct))(a, b, ct)
    for g, r in zip(f(a, b, ct), ref, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-13, atol=1e-14)


def test_mode_fixture_reaches_the_test(mode):
    a = jnp.ones(3)
    jaxpr = str(jax.make_jaxpr(jax.grad(lambda a: jnp.sum(cross(a, a[::-1]))))(a))
    assert ("pad" in jaxpr) == (mode == "component")


def test_inv3_is_the_inverse_and_differentiates_like_it():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(5, 3, 3))
    A = M @ np.swapaxes(M, -1, -2) + 0.05 * np.eye(3)  # symmetric positive definite, as inertias are
    A[0] = np.diag([100.0, 120.0, 80.0])
    Ainv = np.asarray(inv3(A))
    np.testing.assert_allclose(Ainv, np.linalg.inv(A), rtol=1e-12, atol=1e-15 * np.abs(Ainv).max())
    np.testing.assert_allclose(Ainv @ A, np.broadcast_to(np.eye(3), A.shape), atol=1e-12)
    A1 = rng.normal(size=(3, 3))  # a general (non-symmetric) matrix: d(A^-1) = -A^-1 dA A^-1
    dA = rng.normal(size=(3, 3))
    _, tangent = jax.jvp(inv3, (A1,), (dA,))
    inv1 = np.linalg.inv(A1)
    np.testing.assert_allclose(tangent, -inv1 @ dA @ inv1, rtol=1e-10, atol=1e-12)
    check_grads(inv3, (A1,), order=2, modes=("fwd", "rev"))
    text = jax.jit(inv3).lower(A1).as_text()
    assert "lapack" not in text and "custom_call" not in text  # plain arithmetic: no LAPACK kernel


@pytest.mark.parametrize("scale", [0.0, 1e-3, 0.05, 1.0, 6.0, 40.0])
def test_expm3_is_scipys_matrix_exponential(scale):
    import scipy.linalg

    rng = np.random.default_rng(7)
    A = scale * rng.normal(size=(4, 3, 3))
    A[1] = 0.5 * (A[1] + A[1].T)  # symmetric, as the inertia draws' generator is
    want = np.stack([scipy.linalg.expm(a) for a in A])
    got = np.asarray(jax.jit(expm3)(A))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
    if scale == 0.0:
        assert np.array_equal(got, np.broadcast_to(np.eye(3), A.shape))
    inverse = np.asarray(expm3(-A[1]))  # e^A e^-A = I, to the rounding of the product's size
    size = np.abs(got[1]).max() * np.abs(inverse).max()
    np.testing.assert_allclose(got[1] @ inverse, np.eye(3), atol=1e-13 * size)
    assert "lapack" not in jax.jit(expm3).lower(A).as_text()
