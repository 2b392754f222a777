"""The leader's Keplerian orbit: anomalies, radius and true-anomaly rates, ECI state and the LVLH frame.

Conventions (``shared/spec/conventions.md``): semi-latus rectum $p = a(1 - e^2)$,
$r_l = p / (1 + e\\cos\\nu)$, $\\dot\\nu = \\sqrt{\\mu p}/r_l^2$,
$R_i^l = R_z(\\omega + \\nu) R_x(i) R_z(\\Omega)$ with passive elementary rotations. The LVLH axes are
$e_r = r_l/|r_l|$, $e_h = h/|h|$, $e_\\theta = e_h \\times e_r$ (seed 002 Sec. 2.2 and 2.5.1); the rows of
$R_i^l$ are these axes in ECI components.
"""

import jax
import jax.numpy as jnp

from .._constants import MU_EARTH
from .._math.linalg import cross
from .._math.types import Mat3, Scalar, ScalarLike, Vec3


def semi_latus_rectum(a: ScalarLike, e: ScalarLike) -> Scalar:
    """$p = a (1 - e^2)$."""
    return a * (1.0 - e * e)


def mean_motion(a: ScalarLike, mu: float = MU_EARTH) -> Scalar:
    """$n = \\sqrt{\\mu / a^3}$."""
    return jnp.sqrt(mu / a**3)


@jax.custom_jvp
def solve_kepler(M: ScalarLike, e: ScalarLike) -> Scalar:
    r"""Eccentric anomaly E from the mean anomaly, $M = E - e \sin E$ (0 <= e < 1).

    Halley iterations from Danby's starter $E_0 = M + 0.85\,e\,\mathrm{sign}(\sin M)$, a fixed count so
    the function is jit/vmap friendly. Derivatives use the implicit function theorem:
    $\partial E/\partial M = 1/(1 - e\cos E)$, $\partial E/\partial e = \sin E/(1 - e\cos E)$.
    """
    M = jnp.asarray(M)
    e = jnp.asarray(e)
    # reduce to [-pi, pi) for the iteration, add the revolutions back at the end
    two_pi = 2.0 * jnp.pi
    k = jnp.floor((M + jnp.pi) / two_pi)
    Mr = M - k * two_pi
    E = Mr + 0.85 * e * jnp.sign(Mr)

    def body(_, E):
        f = E - e * jnp.sin(E) - Mr
        fp = 1.0 - e * jnp.cos(E)
        fpp = e * jnp.sin(E)
        # Halley step: cubic convergence, robust at high e
        return E - 2.0 * f * fp / (2.0 * fp * fp - f * fpp)

    E = jax.lax.fori_loop(0, 12, body, E)
    return E + k * two_pi


@solve_kepler.defjvp
def _solve_kepler_jvp(primals, tangents):
    M, e = primals
    dM, de = tangents
    E = solve_kepler(M, e)
    denom = 1.0 - e * jnp.cos(E)
    return E, (dM + jnp.sin(E) * de) / denom


def eccentric_to_true(E: ScalarLike, e: ScalarLike) -> Scalar:
    r"""True anomaly from the eccentric anomaly, continuous in E (it keeps counting revolutions):
    $\nu = E + 2\,\mathrm{atan2}(\beta\sin E, 1 - \beta\cos E)$, $\beta = e/(1 + \sqrt{1 - e^2})$."""
    beta = e / (1.0 + jnp.sqrt(1.0 - e * e))
    return E + 2.0 * jnp.arctan2(beta * jnp.sin(E), 1.0 - beta * jnp.cos(E))


def true_to_eccentric(nu: ScalarLike, e: ScalarLike) -> Scalar:
    r"""Inverse of :func:`eccentric_to_true`, continuous in nu:
    $E = \nu - 2\,\mathrm{atan2}(\beta\sin\nu, 1 + \beta\cos\nu)$."""
    beta = e / (1.0 + jnp.sqrt(1.0 - e * e))
    return nu - 2.0 * jnp.arctan2(beta * jnp.sin(nu), 1.0 + beta * jnp.cos(nu))


def eccentric_to_mean(E: ScalarLike, e: ScalarLike) -> Scalar:
    """Kepler's equation $M = E - e\\sin E$."""
    return E - e * jnp.sin(E)


def mean_to_true(M: ScalarLike, e: ScalarLike) -> Scalar:
    """True anomaly from the mean anomaly (through Kepler's equation)."""
    return eccentric_to_true(solve_kepler(M, e), e)


def true_to_mean(nu: ScalarLike, e: ScalarLike) -> Scalar:
    """Mean anomaly from the true anomaly."""
    return eccentric_to_mean(true_to_eccentric(nu, e), e)


def true_anomaly_at(t: ScalarLike, a: ScalarLike, e: ScalarLike, nu0: ScalarLike,
                    mu: float = MU_EARTH) -> Scalar:
    """Closed-form true anomaly at time t of a Keplerian orbit with true anomaly nu0 at t = 0."""
    M = true_to_mean(nu0, e) + mean_motion(a, mu) * t
    return mean_to_true(M, e)


def orbit_radius(p: ScalarLike, e: ScalarLike, nu: ScalarLike) -> Scalar:
    """$r_l = p/(1 + e\\cos\\nu)$ (:func:`keplerian_rates`)."""
    return keplerian_rates(p, e, nu)[0]


def radius_rate(p: ScalarLike, e: ScalarLike, nu: ScalarLike, mu: float = MU_EARTH) -> Scalar:
    """$\\dot r_l = \\sqrt{\\mu/p}\\, e \\sin\\nu$ (:func:`keplerian_rates`)."""
    return keplerian_rates(p, e, nu, mu)[1]


def true_anomaly_rate(p: ScalarLike, e: ScalarLike, nu: ScalarLike, mu: float = MU_EARTH) -> Scalar:
    """$\\dot\\nu = \\sqrt{\\mu p}/r_l^2 = \\sqrt{\\mu/p^3}(1 + e\\cos\\nu)^2$ (:func:`keplerian_rates`)."""
    return keplerian_rates(p, e, nu, mu)[2]


def true_anomaly_accel(p: ScalarLike, e: ScalarLike, nu: ScalarLike, mu: float = MU_EARTH) -> Scalar:
    """$\\ddot\\nu = -2\\dot r_l\\dot\\nu/r_l = -2 (\\mu/p^3)\\, e\\sin\\nu\\,(1 + e\\cos\\nu)^3$
    (:func:`keplerian_rates`)."""
    return keplerian_rates(p, e, nu, mu)[3]


@jax.custom_jvp
def sincos(x: ScalarLike) -> tuple[Scalar, Scalar]:
    """$(\\sin x, \\cos x)$, each computed once.

    Why: XLA copies an elementwise operation into every fused kernel that reads it, so the cosine of the true anomaly,
    read by the radius, both rates and the frame, was evaluated several times per vector-field evaluation, each a
    call into libm. The optimization barrier keeps one value for all of them, and the tangent rule reuses the pair
    instead of evaluating the other function again."""
    x = jnp.asarray(x)
    return jax.lax.optimization_barrier((jnp.sin(x), jnp.cos(x)))


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def keplerian_rates(p: ScalarLike, e: ScalarLike, nu: ScalarLike, mu: float = MU_EARTH):
    """The one home of the Keplerian leader's radius and rates: $r_l = p/(1 + e\\cos\\nu)$,
    $\\dot r_l = \\sqrt{\\mu/p}\\, e\\sin\\nu$, $\\dot\\nu = \\sqrt{\\mu/p^3}(1 + e\\cos\\nu)^2$ and
    $\\ddot\\nu = -2(\\mu/p^3)\\, e\\sin\\nu\\,(1 + e\\cos\\nu)^3$ together, from one sine-cosine pair of $\\nu$
    (:func:`orbit_radius` and the others pick one each); also the pair $(\\sin\\nu, \\cos\\nu)$ for
    :func:`eci_z_in_lvlh`."""
    sn, cn = sincos(nu)
    g = 1.0 + e * cn
    mp3 = mu / p**3
    return p / g, jnp.sqrt(mu / p) * e * sn, jnp.sqrt(mp3) * g**2, -2.0 * mp3 * e * sn * g**3, (sn, cn)


def e_h_cross(x: Vec3) -> Vec3:
    r"""$e_h \times x = [-x_2, x_1, 0]$ in LVLH components (batched over leading axes of ``x``)."""
    return jnp.stack([-x[..., 1], x[..., 0], jnp.zeros_like(x[..., 0])], axis=-1)


def frame_transport(nu_dot: ScalarLike, p: Vec3) -> Vec3:
    r"""$\omega_{i,l} \times p = \dot\nu\, e_h \times p$ (LVLH components): the velocity that LVLH's rotation gives
    a point at ``p``, so that the inertial relative velocity is $v + \dot\nu e_h \times p$ with $v = dp/dt$ seen
    in LVLH (conventions.md). The one home of this term for every engine."""
    return nu_dot * e_h_cross(p)


def rot_x(angle: ScalarLike) -> Mat3:
    """Passive elementary rotation $R_x(a) = [[1,0,0],[0,c,s],[0,-s,c]]$."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, s]), jnp.stack([z, -s, c])])


def rot_z(angle: ScalarLike) -> Mat3:
    """Passive elementary rotation $R_z(a) = [[c,s,0],[-s,c,0],[0,0,1]]$."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, s, z]), jnp.stack([-s, c, z]), jnp.stack([z, z, o])])


def R_i_l(raan: ScalarLike, inc: ScalarLike, argp: ScalarLike, nu: ScalarLike) -> Mat3:
    """$R_i^l = R_z(\\omega + \\nu) R_x(i) R_z(\\Omega)$: ECI components to LVLH components (seed 002 Sec. 2.5.1)."""
    return rot_z(argp + nu) @ rot_x(inc) @ rot_z(raan)


def eci_z_in_lvlh(inc: ScalarLike, argp: ScalarLike, nu: ScalarLike, trig=None) -> Vec3:
    """LVLH components of the ECI z axis (third column of $R_i^l$):
    $[\\sin i\\sin u, \\sin i\\cos u, \\cos i]$, $u = \\omega + \\nu$. ``trig``: $(\\sin\\nu, \\cos\\nu)$ if already
    computed (:func:`sincos`)."""
    # sin u and cos u by the angle-addition formulas, from the sine and cosine of nu the orbit rates take: one
    # sine-cosine pair per vector-field evaluation instead of two (argp's are loop-invariant), to rounding the same
    sn, cn = sincos(nu) if trig is None else trig
    sw, cw = jnp.sin(argp), jnp.cos(argp)
    si = jnp.sin(inc)
    return jnp.stack([si * (sw * cn + cw * sn), si * (cw * cn - sw * sn), jnp.cos(inc)])


def lvlh_basis(raan, inc, argp, nu) -> tuple[Vec3, Vec3, Vec3]:
    """The LVLH unit vectors $(e_r, e_\\theta, e_h)$ in ECI components (rows of $R_i^l$)."""
    R = R_i_l(raan, inc, argp, nu)
    return R[0], R[1], R[2]


def lvlh_matrix(r: Vec3, v: Vec3) -> Mat3:
    r"""$R_i^l$ of the osculating LVLH frame from an ECI position and velocity: rows $e_r = r/|r|$,
    $e_\theta = e_h\times e_r$, $e_h = h/|h|$, $h = r\times v$ (seed 002 Sec. 2.2; conventions.md)."""
    h = cross(r, v)
    e_r = r / jnp.sqrt(jnp.sum(r * r))
    e_h = h / jnp.sqrt(jnp.sum(h * h))
    return jnp.stack([e_r, cross(e_h, e_r), e_h])


def true_anomaly_from_eci(r: Vec3, v: Vec3, mu: float = MU_EARTH) -> Scalar:
    r"""Osculating true anomaly in $(-\pi, \pi]$ from an ECI state: $e\cos\nu = p/|r| - 1$,
    $e\sin\nu = \sqrt{p/\mu}\,(r\cdot v)/|r|$ with $p = |h|^2/\mu$ (ill-conditioned as $e \to 0$, where
    the perigee is undefined)."""
    h = cross(r, v)
    p = jnp.sum(h * h) / mu
    rn = jnp.sqrt(jnp.sum(r * r))
    return jnp.arctan2(jnp.sqrt(p / mu) * jnp.dot(r, v) / rn, p / rn - 1.0)


def elements_to_eci(a, e, inc, raan, argp, nu, mu: float = MU_EARTH) -> tuple[Vec3, Vec3]:
    """ECI position and velocity of a Keplerian orbit.

    $r = R_l^i [r_l, 0, 0]$, $v = R_l^i [\\dot r_l, r_l\\dot\\nu, 0]$.
    """
    p = semi_latus_rectum(a, e)
    r = orbit_radius(p, e, nu)
    R_l_i = R_i_l(raan, inc, argp, nu).T
    zero = jnp.zeros_like(r)
    r_eci = R_l_i @ jnp.stack([r, zero, zero])
    v_eci = R_l_i @ jnp.stack([radius_rate(p, e, nu, mu), r * true_anomaly_rate(p, e, nu, mu), zero])
    return r_eci, v_eci
