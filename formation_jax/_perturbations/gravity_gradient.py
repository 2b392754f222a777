r"""Gravity-gradient torque on a rigid body: $\tau = 3\mu/r^5\, (r^b \times J r^b)$, $r^b$ the body's
geocentric position in body components (Sidi, Spacecraft Dynamics and Control, eq. 4.4.5)."""

import jax.numpy as jnp

from .._constants import MU_EARTH
from .._math.linalg import cross
from .._math.types import Mat3, Vec3


def gravity_gradient_torque(r_b: Vec3, J: Mat3, mu: float = MU_EARTH) -> Vec3:
    """Gravity-gradient torque in body components from the body-frame position vector r_b."""
    r2 = jnp.sum(r_b * r_b, axis=-1, keepdims=True)
    Jr = jnp.einsum("...ij,...j->...i", J, r_b)
    return 3.0 * mu / (r2 * r2 * jnp.sqrt(r2)) * cross(r_b, Jr)
