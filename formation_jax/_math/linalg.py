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
