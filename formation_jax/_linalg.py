"""Small linear-algebra helpers shared by the physics modules."""

import jax.numpy as jnp

from ._custom_types import Mat3, Scalar, Vec3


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


def safe_norm(x, axis=-1, keepdims=False) -> Scalar:
    """Euclidean norm with a defined (zero) gradient at the origin."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = sq == 0.0
    safe_sq = jnp.where(is_zero, 1.0, sq)
    return jnp.where(is_zero, 0.0, jnp.sqrt(safe_sq))
