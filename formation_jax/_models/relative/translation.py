r"""Relative translation of the follower in the leader's LVLH frame, seed 002 eq. (19).

$m_f\ddot p + C_t(\dot\nu)\dot p + D_t(\dot\nu, \ddot\nu, r_f) p + n_t(r_l, r_f) = F_a + F_d$

with $p = [x, y, z]$ in LVLH components and $\dot p$ its rate as seen in LVLH. Derived from Newton's law
for both spacecraft (eq. 11) and the rotating-frame kinematics (eqs. 12-18, with the known typos of
eqs. (14) and (17) corrected: $\ddot e_\theta = -\ddot\nu e_r - \dot\nu^2 e_\theta$ and
$\ddot r_l = (\ddot r_l - \dot\nu^2 r_l) e_r + \dots$); the equation itself is exact for a Keplerian leader.
"""

import jax.numpy as jnp

from ..._constants import MU_EARTH
from ..._math.linalg import cross
from ..._math.types import Mat3, Scalar, ScalarLike, Vec3


def C_t(nu_dot: ScalarLike, m_f: ScalarLike) -> Mat3:
    r"""Skew-symmetric Coriolis-like matrix $C_t = 2 m_f\dot\nu\,[[0,-1,0],[1,0,0],[0,0,0]]$ (eq. 19)."""
    c = 2.0 * m_f * nu_dot
    z = jnp.zeros_like(c)
    return jnp.stack([jnp.stack([z, -c, z]), jnp.stack([c, z, z]), jnp.stack([z, z, z])])


def D_t(nu_dot: ScalarLike, nu_ddot: ScalarLike, r_f: ScalarLike, m_f: ScalarLike,
        mu: float = MU_EARTH) -> Mat3:
    r"""Time-varying potential matrix (eq. 19)

    $D_t = m_f [[\mu/r_f^3 - \dot\nu^2, -\ddot\nu, 0], [\ddot\nu, \mu/r_f^3 - \dot\nu^2, 0],
    [0, 0, \mu/r_f^3]]$.
    """
    g = mu / r_f**3
    d = g - nu_dot**2
    z = jnp.zeros_like(d)
    return m_f * jnp.stack(
        [jnp.stack([d, -nu_ddot, z]), jnp.stack([nu_ddot, d, z]), jnp.stack([z, z, g + z])]
    )


def _inv_rl2_minus_rl_over_rf3(r_l, p):
    r"""$1/r_l^2 - r_l/r_f^3$ without cancellation, $r_f = |r_l e_r + p|$.

    $= (r_f^3 - r_l^3)/(r_l^2 r_f^3)$ with $r_f - r_l = (2 r_l x + |p|^2)/(r_f + r_l)$.
    """
    x = p[..., 0]
    pp = jnp.sum(p * p, axis=-1)
    rf2 = (r_l + x) ** 2 + p[..., 1] ** 2 + p[..., 2] ** 2
    r_f = jnp.sqrt(rf2)
    dr = (2.0 * r_l * x + pp) / (r_f + r_l)
    rf3 = rf2 * r_f
    return dr * (rf2 + r_f * r_l + r_l * r_l) / (r_l * r_l * rf3), r_f


def follower_position(r_l: ScalarLike, p: Vec3) -> Vec3:
    r"""$r_f = r_l e_r + p$ in LVLH components: the follower's position from the Earth's centre."""
    return p + jnp.stack([r_l, 0.0 * r_l, 0.0 * r_l])


def follower_radius(r_l: ScalarLike, p: Vec3) -> Scalar:
    r"""$r_f = |r_l e_r + p|$."""
    return jnp.sqrt((r_l + p[..., 0]) ** 2 + p[..., 1] ** 2 + p[..., 2] ** 2)


def n_t(r_l: ScalarLike, p: Vec3, m_f: ScalarLike, mu: float = MU_EARTH) -> Vec3:
    r"""Nonlinear term $n_t = m_f\mu\,[r_l/r_f^3 - 1/r_l^2, 0, 0]$ (eq. 19), evaluated without cancellation."""
    k, _ = _inv_rl2_minus_rl_over_rf3(r_l, p)
    val = -m_f * mu * k
    z = jnp.zeros_like(val)
    return jnp.stack([val, z, z], axis=-1)


def relative_acceleration(p: Vec3, v: Vec3, r_l: ScalarLike, nu_dot: ScalarLike,
                          nu_ddot: ScalarLike, force_over_mass: Vec3,
                          mu: float = MU_EARTH) -> Vec3:
    r"""$\ddot p = (F_a + F_d)/m_f - (C_t\dot p + D_t p + n_t)/m_f$ of eq. (19), written with products only.

    ``force_over_mass`` is $(F_a + F_d)/m_f$ in LVLH components.
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    vx, vy = v[..., 0], v[..., 1]
    k, r_f = _inv_rl2_minus_rl_over_rf3(r_l, p)
    g = mu / r_f**3
    w2 = nu_dot * nu_dot
    ax = 2.0 * nu_dot * vy + nu_ddot * y + (w2 - g) * x + mu * k
    ay = -2.0 * nu_dot * vx - nu_ddot * x + (w2 - g) * y
    az = -g * z
    return jnp.stack([ax, ay, az], axis=-1) + force_over_mass


def relative_acceleration_rotating(p: Vec3, v: Vec3, r_l: ScalarLike, omega: Vec3, omega_dot: Vec3,
                                   force_over_mass: Vec3, mu: float = MU_EARTH) -> Vec3:
    r"""Eq. (19) in a leader frame that turns at a general $\omega_l$ (LVLH components): the perturbed leader's
    osculating LVLH (conventions.md, "The perturbed leader").

    $\ddot p = \Delta g - 2\omega_l\times\dot p - \dot\omega_l\times p - \omega_l\times(\omega_l\times p)
    + (F_a + F_d)/m_f$ with the point-mass gravity difference $\Delta g = -\mu p/r_f^3 + \mu(1/r_l^2 - r_l/r_f^3)
    e_r$ (no cancellation). With $\omega_l = \dot\nu e_h$ it is :func:`relative_acceleration` term by term:
    $C_t = 2 m_f S(\omega_l)$, $D_t = m_f(\mu/r_f^3 + S(\dot\omega_l) + S(\omega_l)^2)$. ``force_over_mass``
    holds $F_d/m_f$, here the *difference* of the follower's and the leader's perturbing accelerations, plus
    $F_a/m_f$."""
    k, r_f = _inv_rl2_minus_rl_over_rf3(r_l, p)
    g = (mu / r_f**3)[..., None]
    zero = jnp.zeros_like(k)
    gravity = -g * p + jnp.stack([mu * k, zero, zero], axis=-1)
    return (gravity - 2.0 * cross(omega, v) - cross(omega_dot, p) - cross(omega, cross(omega, p))
            + force_over_mass)
