"""Small linear-algebra helpers shared by the physics modules."""

import contextlib
import contextvars
from functools import partial

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from .types import Mat3, Scalar, Vec3


def skew(a: Vec3) -> Mat3:
    """Skew-symmetric cross-product matrix, $S(a) b = a \\times b$."""
    a = jnp.asarray(a)
    zero = jnp.zeros_like(a[..., 0])
    return jnp.stack(
        [
            jnp.stack([zero, -a[..., 2], a[..., 1]], axis=-1),
            jnp.stack([a[..., 2], zero, -a[..., 0]], axis=-1),
            jnp.stack([-a[..., 1], a[..., 0], zero], axis=-1),
        ],
        axis=-2,
    )


def inv3(A: Mat3) -> Mat3:
    r"""Inverse of a 3 x 3 matrix (batched over leading axes) by its adjugate: with rows $a_0, a_1, a_2$, the
    columns of $A^{-1}$ are $a_1\times a_2$, $a_2\times a_0$, $a_0\times a_1$ over $\det A = a_0\cdot(a_1\times a_2)$.
    For the inertia matrices it is used on (symmetric positive definite, validated by the scenario) it agrees with
    an LU solve to rounding, and it is plain arithmetic: no LAPACK call in the program, so running a kept program
    imports no ``scipy.linalg`` (which JAX's CPU LAPACK kernels are taken from)."""
    A = jnp.asarray(A)
    a0, a1, a2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    c0, c1, c2 = cross(a1, a2), cross(a2, a0), cross(a0, a1)
    det = jnp.sum(a0 * c0, axis=-1)
    return jnp.stack([c0, c1, c2], axis=-1) / det[..., None, None]


# Higham (2005), "The scaling and squaring method for the matrix exponential revisited", Table 2.3 and eq. (2.4):
# the [13/13] Pade coefficients b_0..b_13 and the largest 1-norm theta_13 at which it is accurate to double rounding
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0, 129060195264000.0,
           10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152
_MAX_SQUARINGS = 32


def expm3(A: Mat3) -> Mat3:
    r"""Matrix exponential of a 3 x 3 matrix (batched over leading axes): Higham's scaling and squaring with the
    [13/13] Pade approximant (2005, Algorithm 2.3 at degree 13), $e^A = (r_{13}(A/2^s))^{2^s}$ with the smallest
    $s \ge 0$ for which $\|A/2^s\|_1 \le \theta_{13}$, the approximant's denominator inverted by :func:`inv3`.
    It agrees with ``jax.scipy.linalg.expm`` to rounding, with plain arithmetic only: no LAPACK call in the program
    (:func:`inv3`)."""
    A = jnp.asarray(A)
    b = _PADE13
    norm1 = jnp.max(jnp.sum(jnp.abs(A), axis=-2), axis=-1)
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm1, 1e-300) / _THETA13)), 0, _MAX_SQUARINGS)
    A = A * jnp.exp2(-s)[..., None, None]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=A.dtype), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = inv3((V - U) / b[0]) @ ((V + U) / b[0])  # scaled to about the identity (exactly it for A = 0)

    def square(k, R):
        return jnp.where((k < s)[..., None, None], R @ R, R)

    return jax.lax.fori_loop(0, _MAX_SQUARINGS, square, R)


def _matvec_sum(A: Mat3, x: Vec3) -> Vec3:
    """$A x$ as one multiply and one sum over the last axis: the form whose transpose is a broadcast and a
    multiply (the reverse-mode tangent rules below use it, so a VJP never transposes component slices)."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def _matvec_elementwise(A: Mat3, x: Vec3) -> Vec3:
    return A[..., :, 0] * x[..., None, 0] + A[..., :, 1] * x[..., None, 1] + A[..., :, 2] * x[..., None, 2]


_REVERSE_TANGENTS = contextvars.ContextVar("formation_jax_reverse_tangents", default=False)


@contextlib.contextmanager
def reverse_mode_tangents():
    """While a function is *traced* inside this block, :func:`cross` and :func:`matvec` carry tangent rules written
    for reverse mode (see :func:`cross`); the values are the same.

    Why a switch, and at trace time: the component form of a cross product is the fast one to push tangents
    through (forward mode: ``diffrax.ForwardMode``, :func:`formation_jax.state_transition_matrix`), and the slow
    one to transpose, since reverse mode turns each component slice of a tangent into a zero-padded copy; the
    multiply-and-sum form is the other way round (on the seed tuning vector field: a VJP about a third cheaper,
    a JVP about a quarter dearer, ``benchmarks/README.md``). The package's own backward pass
    (:class:`formation_jax.DiscreteAdjoint`) traces its vector-field VJPs here; everything else sees the component
    form. Either rule gives the same derivative to rounding."""
    token = _REVERSE_TANGENTS.set(True)
    try:
        yield
    finally:
        _REVERSE_TANGENTS.reset(token)


def matvec(A: Mat3, x: Vec3) -> Vec3:
    r"""$A x$ for 3 x 3 matrices, written as elementwise multiply-adds (batched over leading axes).

    The same number as ``A @ x`` up to rounding; XLA fuses it with its neighbours instead of emitting a dot
    kernel per product, which matters for the many tiny products of the vector fields (and more so for their
    tangents in forward mode). Traced under :func:`reverse_mode_tangents`, its tangent $dA\,x + A\,dx$ is taken
    in multiply-and-sum form."""
    return _matvec_reverse(A, x) if _REVERSE_TANGENTS.get() else _matvec_elementwise(A, x)


@jax.custom_jvp
def _matvec_reverse(A: Mat3, x: Vec3) -> Vec3:
    return _matvec_elementwise(A, x)


@partial(_matvec_reverse.defjvp, symbolic_zeros=True)
def _matvec_jvp(primals, tangents):
    A, x = primals
    dA, dx = tangents
    out = _matvec_elementwise(A, x)
    terms = []
    if not isinstance(dA, SymbolicZero):
        terms.append(_matvec_sum(dA, x))
    if not isinstance(dx, SymbolicZero):
        terms.append(_matvec_sum(A, dx))
    return out, _sum_terms(terms, out)


def cross(a: Vec3, b: Vec3) -> Vec3:
    r"""$a \times b$ over the last axis (``jnp.cross``, broadcast over leading axes).

    Traced under :func:`reverse_mode_tangents`, its tangent $da \times b + a \times db = S(a)\,db - S(b)\,da$ is
    taken in multiply-and-sum form with the skew matrices of the primal vectors: reverse mode transposes that into
    a broadcast and a multiply, where ``jnp.cross``'s component slices of the tangent would each become a
    zero-padded copy added to the others (204 ``pad`` operations in one VJP of the seed tuning vector field,
    54 with these rules). The value is ``jnp.cross``'s either way."""
    return _cross_reverse(a, b) if _REVERSE_TANGENTS.get() else jnp.cross(a, b)


@jax.custom_jvp
def _cross_reverse(a: Vec3, b: Vec3) -> Vec3:
    return jnp.cross(a, b)


@partial(_cross_reverse.defjvp, symbolic_zeros=True)
def _cross_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    out = jnp.cross(a, b)
    terms = []
    if not isinstance(db, SymbolicZero):  # a x db = S(a) db
        terms.append(_matvec_sum(skew(a), db))
    if not isinstance(da, SymbolicZero):  # da x b = -(b x da) = -S(b) da
        terms.append(-_matvec_sum(skew(b), da))
    return out, _sum_terms(terms, out)


def _sum_terms(terms, out):
    """The sum of the tangent terms, broadcast to the output's shape (zeros when every input's tangent is zero)."""
    if not terms:
        return jnp.zeros_like(out)
    acc = terms[0]
    for t in terms[1:]:
        acc = acc + t
    return jnp.broadcast_to(acc, out.shape).astype(out.dtype)


def safe_norm(x, axis=-1, keepdims=False) -> Scalar:
    """Euclidean norm with a defined (zero) gradient at the origin."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = sq == 0.0
    safe_sq = jnp.where(is_zero, 1.0, sq)
    return jnp.where(is_zero, 0.0, jnp.sqrt(safe_sq))
