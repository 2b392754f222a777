r"""The perturbed leader (``[perturbations] leader = true``): its osculating LVLH frame, the frame's angular
velocity and angular acceleration, from the leader's ECI position and velocity (``shared/spec/conventions.md``,
"The perturbed leader").

LVLH is built from the actual $r_l$, $v_l$: $e_r = r_l/|r_l|$, $e_h = h/|h|$ with $h = r_l\times v_l$,
$e_\theta = e_h\times e_r$. Differentiating the axes along the motion,
$\dot e_r = (|h|/r^2)\, e_\theta$ and $\dot e_h = (r\times a_p)_\perp/|h| = -(|r| a_h/|h|)\, e_\theta$ with
$a_h = a_p\cdot e_h$ ($a_p$ the perturbing acceleration; the point-mass term is radial and gives nothing), so
the frame's angular velocity in LVLH components is

$$\omega_l = [\,|r_l| a_h/|h|,\ 0,\ |h|/|r_l|^2\,],$$

which is $\dot\nu e_h$ for a Keplerian leader. Its angular acceleration $\dot\omega_l$ (LVLH components; equal
to the derivative of the components, since $\omega\times\omega = 0$) is the derivative of that expression along
the motion, $(\dot r, \dot v) = (v, -\mu r/|r|^3 + a_p)$, computed exactly by forward-mode AD (``jax.jvp``): it
needs the rate of $a_h$, i.e. of J2 and drag along the orbit.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._math.linalg import cross
from .kepler import lvlh_matrix

E_Z = (0.0, 0.0, 1.0)
"""The Earth's spin axis in ECI components."""


class OsculatingFrame(eqx.Module):
    """The leader's osculating LVLH frame at one instant. ``R_i_l``: ECI -> LVLH components (rows $e_r$,
    $e_\\theta$, $e_h$); ``r``, ``r_dot``: $|r_l|$ and its rate; ``omega``, ``omega_dot``: the frame's angular
    velocity and acceleration (LVLH); ``a_pert``: the leader's perturbing acceleration (LVLH); ``accel``: its
    total acceleration (ECI), the rate of $v_l$."""

    R_i_l: Float[Array, "3 3"]
    r: Float[Array, ""]
    r_dot: Float[Array, ""]
    omega: Float[Array, "3"]
    omega_dot: Float[Array, "3"]
    a_pert: Float[Array, "3"]
    accel: Float[Array, "3"]


def frame_rate(r: Float[Array, "3"], v: Float[Array, "3"], a_pert: Float[Array, "3"]) -> Float[Array, "3"]:
    r"""$\omega_l = [|r| a_h/|h|, 0, |h|/|r|^2]$ (LVLH components) from ECI $r$, $v$ and the perturbing
    acceleration $a_p$ (ECI), $a_h = a_p\cdot e_h$."""
    h = cross(r, v)
    hn = jnp.sqrt(jnp.sum(h * h))
    rn2 = jnp.sum(r * r)
    rn = jnp.sqrt(rn2)
    return jnp.stack([rn * jnp.dot(a_pert, h) / (hn * hn), jnp.zeros_like(rn), hn / rn2])


def osculating_frame(r: Float[Array, "3"], v: Float[Array, "3"],
                     a_pert_fn: Callable[[Array, Array], Array], mu: float) -> OsculatingFrame:
    """The frame, its rate and angular acceleration at ECI $r$, $v$; ``a_pert_fn(r, v)`` is the leader's
    perturbing acceleration in ECI (J2 and drag, :func:`formation_jax._perturbations.acceleration.
    perturbing_acceleration`)."""
    a_p = a_pert_fn(r, v)
    accel = -mu * r / jnp.sum(r * r) ** 1.5 + a_p

    def rate(r, v):
        return frame_rate(r, v, a_pert_fn(r, v))

    omega, omega_dot = jax.jvp(rate, (r, v), (v, accel))
    R = lvlh_matrix(r, v)
    rn = jnp.sqrt(jnp.sum(r * r))
    return OsculatingFrame(R_i_l=R, r=rn, r_dot=jnp.dot(r, v) / rn, omega=omega, omega_dot=omega_dot,
                           a_pert=R @ a_p, accel=accel)
