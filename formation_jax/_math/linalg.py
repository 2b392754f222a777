"""Small linear-algebra helpers shared by the physics modules."""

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
    multiply (the tangent rules below use it, so reverse mode never transposes component slices)."""
    return jnp.sum(A * x[..., None, :], axis=-1)


@jax.custom_jvp
def matvec(A: Mat3, x: Vec3) -> Vec3:
    r"""$A x$ for 3 x 3 matrices, written as elementwise multiply-adds (batched over leading axes).

    The same number as ``A @ x`` up to rounding; XLA fuses it with its neighbours instead of emitting a dot
    kernel per product, which matters for the many tiny products of the vector fields (and more so for their
    tangents in forward mode). Its tangent $dA\,x + A\,dx$ is taken in multiply-and-sum form (see
    :func:`cross`: the transposed component slices of this form are what made reverse mode slow)."""
    return A[..., :, 0] * x[..., None, 0] + A[..., :, 1] * x[..., None, 1] + A[..., :, 2] * x[..., None, 2]


@partial(matvec.defjvp, symbolic_zeros=True)
def _matvec_jvp(primals, tangents):
    A, x = primals
    dA, dx = tangents
    out = matvec(A, x)
    terms = []
    if not isinstance(dA, SymbolicZero):
        terms.append(_matvec_sum(dA, x))
    if not isinstance(dx, SymbolicZero):
        terms.append(_matvec_sum(A, dx))
    return out, _sum_terms(terms, out)


@jax.custom_jvp
def cross(a: Vec3, b: Vec3) -> Vec3:
    r"""$a \times b$ over the last axis (``jnp.cross``, broadcast over leading axes), with its tangent
    $da \times b + a \times db = S(a)\,db - S(b)\,da$ in multiply-and-sum form.

    Why: reverse mode transposes the tangent. ``jnp.cross`` takes the tangent apart into its three components,
    and the transpose of each component slice is a zero-padded copy added to the others. The products with the
    skew matrices of the primal vectors transpose to a broadcast and a multiply instead: one vector-field VJP of
    the seed tuning scenario costs about a third less, a gradient of its tracking cost about a tenth
    (``benchmarks/README.md``). The value is ``jnp.cross``'s, unchanged."""
    return jnp.cross(a, b)


@partial(cross.defjvp, symbolic_zeros=True)
def _cross_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    out = cross(a, b)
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
