r"""Relative orbital elements (ROE): the quasi-nonsingular set of D'Amico (2010), exact in both directions.

From the osculating elements of the follower f and the leader l ($a, e, i, \Omega, \omega, M$; $u = \omega + M$
the mean argument of latitude), scaled by the leader's $a_l$ [m] (``shared/spec/conventions.md``, "Relative orbital
elements (ROE)"):

$$a_l\,\delta\alpha = a_l\,[\,\delta a,\ \delta\lambda,\ \delta e_x,\ \delta e_y,\ \delta i_x,\ \delta i_y\,]
= a_l\,[\,(a_f - a_l)/a_l,\ (u_f - u_l) + (\Omega_f - \Omega_l)\cos i_l,\
e_f\cos\omega_f - e_l\cos\omega_l,\ e_f\sin\omega_f - e_l\sin\omega_l,\ i_f - i_l,\
(\Omega_f - \Omega_l)\sin i_l\,],$$

angle differences wrapped to $(-\pi, \pi]$. The maps relative state <-> ROE go through the two osculating element
sets (no linearisation): ECI state -> elements (:func:`eci_to_elements`) and elements -> ECI state.

Internally the elements are carried in the form $(a, e_x, e_y, i, \Omega, u)$, $e_{x,y} = e(\cos\omega, \sin\omega)$,
which is what the ROE are made of: it stays regular (values and derivatives) at $e = 0$, where $\omega$ and $M$ are
undefined but $e_x$, $e_y$ and $u$ are not. The position follows from the eccentric argument of latitude
$F = E + \omega$ of the nonsingular Kepler equation $u = F - e_x\sin F + e_y\cos F$ (the equinoctial form, Battin,
An Introduction to the Mathematics and Methods of Astrodynamics, 1999, Sec. 10.6, with the node in place of the
equinox). Singular: $i = 0$ (the node, hence $\Omega$ and $u$, undefined; $\delta i_y/\sin i_l$ has no inverse)
and, like every element set, non-elliptic orbits ($e \ge 1$).

References:
    S. D'Amico, Autonomous Formation Flying in Low Earth Orbit, PhD thesis, TU Delft, 2010, Ch. 2 (the ROE and
    their linear map to the Hill frame).
    S. D'Amico and O. Montenbruck, Proximity operations of formation-flying spacecraft using an
    eccentricity/inclination vector separation, J. Guid. Control Dyn. 29(3), 2006 (the passive-safety margin).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._constants import MU_EARTH
from .._math.linalg import cross, safe_norm
from .._math.types import Scalar, ScalarLike, Vec3, Vec6
from .._perturbations.acceleration import perturbing_acceleration
from .._programs import cached_program
from .kepler import elements_to_eci, lvlh_matrix, mean_motion, rot_x, rot_z, solve_kepler
from .leader import E_Z, frame_rate

# The scenario's and the trajectory's types are not imported, not even for type checking: the scenario loader calls
# this module (roe_m), so an import back would be a cycle. Scenario, Orbit, Leader, Perturbations and Trajectory
# are those of formation_jax.

Elements = tuple[Scalar, Scalar, Scalar, Scalar, Scalar, Scalar]
"""Classical osculating elements $(a, e, i, \\Omega, \\omega, M)$ [m, -, rad, rad, rad, rad]."""


def wrap_angle(x: ScalarLike) -> Scalar:
    r"""An angle wrapped to $(-\pi, \pi]$: $x - 2\pi\lceil (x - \pi)/2\pi \rceil$ (derivative 1)."""
    return x - 2.0 * jnp.pi * jnp.ceil((x - jnp.pi) / (2.0 * jnp.pi))


# ----------------------------------------------------------------------------------------------
# The nonsingular element form (a, e_x, e_y, i, Omega, u)


@jax.custom_jvp
def _eccentric_latitude(u, ex, ey):
    r"""$F$ from $u = F - e_x\sin F + e_y\cos F$ (the nonsingular Kepler equation).

    The value goes through the package's Kepler solver, $F = E(u - \omega, e) + \omega$ (at $e = 0$,
    $\omega = \mathrm{atan2}(0, 0) = 0$ and $F = u$); the derivative is the implicit function theorem on the
    nonsingular equation, $dF = (du + \sin F\,de_x - \cos F\,de_y)/(1 - e_x\cos F - e_y\sin F)$, regular at
    $e = 0$ where the route through $\omega$ is not.
    """
    argp = jnp.arctan2(ey, ex)
    return solve_kepler(u - argp, jnp.sqrt(ex * ex + ey * ey)) + argp


@_eccentric_latitude.defjvp
def _eccentric_latitude_jvp(primals, tangents):
    u, ex, ey = primals
    du, dex, dey = tangents
    F = _eccentric_latitude(u, ex, ey)
    s, c = jnp.sin(F), jnp.cos(F)
    return F, (du + s * dex - c * dey) / (1.0 - ex * c - ey * s)


def _mean_minus_true(ecos_nu, esin_nu):
    r"""$M - \nu$ from $e\cos\nu$, $e\sin\nu$ (regular at $e = 0$, where it vanishes):
    $E - \nu = -2\,\mathrm{atan2}(e\sin\nu, 1 + \eta + e\cos\nu)$ (:func:`~formation_jax._orbit.kepler.
    true_to_eccentric` with $\beta = e/(1 + \eta)$, $\eta = \sqrt{1 - e^2}$) and $e\sin E = \eta\, e\sin\nu/(1 +
    e\cos\nu)$."""
    eta = jnp.sqrt(1.0 - ecos_nu * ecos_nu - esin_nu * esin_nu)
    e_minus_nu = -2.0 * jnp.arctan2(esin_nu, 1.0 + eta + ecos_nu)
    return e_minus_nu - eta * esin_nu / (1.0 + ecos_nu)


def _node_matrix(inc, raan):
    r"""$R_x(i) R_z(\Omega)$: ECI components to the node frame (x along the ascending node, z along $h$)."""
    return rot_x(inc) @ rot_z(raan)


def _eci_to_nonsingular(r, v, mu):
    r"""$(a, e_x, e_y, i, \Omega, u)$ from an ECI state: $i = \mathrm{atan2}(\sqrt{h_x^2 + h_y^2}, h_z)$,
    $\Omega = \mathrm{atan2}(h_x, -h_y)$; the eccentricity vector $e = ((v^2 - \mu/r) r - (r\cdot v) v)/\mu$ and the
    position in the node frame give $e_x$, $e_y$ and the true argument of latitude $\theta$, and
    $u = \theta + (M - \nu)$ with $e\cos\nu = e_x\cos\theta + e_y\sin\theta$, $e\sin\nu = e_x\sin\theta -
    e_y\cos\theta$ (Vallado, Fundamentals of Astrodynamics and Applications, 4th ed., Algorithm 9)."""
    h = cross(r, v)
    inc = jnp.arctan2(jnp.sqrt(h[0] * h[0] + h[1] * h[1]), h[2])
    raan = jnp.arctan2(h[0], -h[1])
    R = _node_matrix(inc, raan)
    r_n, v_n = R @ r, R @ v
    rn = jnp.sqrt(jnp.sum(r * r))
    v2 = jnp.sum(v * v)
    e_n = ((v2 - mu / rn) * r_n - jnp.dot(r, v) * v_n) / mu
    ex, ey = e_n[0], e_n[1]
    theta = jnp.arctan2(r_n[1], r_n[0])
    c, s = jnp.cos(theta), jnp.sin(theta)
    u = theta + _mean_minus_true(ex * c + ey * s, ex * s - ey * c)
    a = 1.0 / (2.0 / rn - v2 / mu)
    return a, ex, ey, inc, raan, u


def _nonsingular_to_eci(a, ex, ey, inc, raan, u, mu):
    r"""ECI state from $(a, e_x, e_y, i, \Omega, u)$. In the node frame, with $\beta = 1/(1 + \sqrt{1 - e^2})$ and
    $F$ from :func:`_eccentric_latitude` (Battin 1999, Sec. 10.6, equinoctial elements):
    $X = a[(1 - \beta e_y^2)\cos F + \beta e_x e_y\sin F - e_x]$,
    $Y = a[(1 - \beta e_x^2)\sin F + \beta e_x e_y\cos F - e_y]$,
    $\dot X = (n a^2/r)[\beta e_x e_y\cos F - (1 - \beta e_y^2)\sin F]$,
    $\dot Y = (n a^2/r)[(1 - \beta e_x^2)\cos F - \beta e_x e_y\sin F]$, $r = a(1 - e_x\cos F - e_y\sin F)$."""
    F = _eccentric_latitude(u, ex, ey)
    c, s = jnp.cos(F), jnp.sin(F)
    beta = 1.0 / (1.0 + jnp.sqrt(1.0 - ex * ex - ey * ey))
    kx, ky, kxy = 1.0 - beta * ey * ey, 1.0 - beta * ex * ex, beta * ex * ey
    r = a * (1.0 - ex * c - ey * s)
    w = mean_motion(a, mu) * a * a / r
    zero = jnp.zeros_like(r)
    R_n_i = _node_matrix(inc, raan).T
    r_eci = R_n_i @ jnp.stack([a * (kx * c + kxy * s - ex), a * (ky * s + kxy * c - ey), zero])
    v_eci = R_n_i @ jnp.stack([w * (kxy * c - kx * s), w * (ky * c - kxy * s), zero])
    return r_eci, v_eci


def _roe_from_nonsingular(ns_l, ns_f):
    a_l, ex_l, ey_l, i_l, raan_l, u_l = ns_l
    a_f, ex_f, ey_f, i_f, raan_f, u_f = ns_f
    d_raan = wrap_angle(raan_f - raan_l)
    d_lambda = wrap_angle(wrap_angle(u_f - u_l) + d_raan * jnp.cos(i_l))
    return a_l * jnp.stack([(a_f - a_l) / a_l, d_lambda, ex_f - ex_l, ey_f - ey_l, i_f - i_l,
                            d_raan * jnp.sin(i_l)])


def _nonsingular_from_roe(ns_l, roe):
    a_l, ex_l, ey_l, i_l, raan_l, u_l = ns_l
    d = roe / a_l
    # Omega_f - Omega_l = d_iy / sin(i_l): at i_l = 0 only d_iy = 0 has an inverse (taken as 0; NaN otherwise)
    s = jnp.sin(i_l)
    equatorial = s == 0.0
    d_raan = jnp.where(equatorial, jnp.where(d[5] == 0.0, 0.0, jnp.nan), d[5] / jnp.where(equatorial, 1.0, s))
    return (a_l * (1.0 + d[0]), ex_l + d[2], ey_l + d[3], i_l + d[4], raan_l + d_raan,
            u_l + d[1] - d_raan * jnp.cos(i_l))


def _to_nonsingular(el):
    a, e, inc, raan, argp, M = el
    return a, e * jnp.cos(argp), e * jnp.sin(argp), inc, raan, argp + M


def _to_classical(ns):
    a, ex, ey, inc, raan, u = ns
    argp = jnp.arctan2(ey, ex)
    return a, safe_norm(jnp.stack([ex, ey])), inc, raan, argp, wrap_angle(u - argp)


# ----------------------------------------------------------------------------------------------
# Public: elements, ROE, relative states


def eci_to_elements(r: Vec3, v: Vec3, mu: float = MU_EARTH) -> Elements:
    r"""Osculating classical elements $(a, e, i, \Omega, \omega, M)$ of an elliptic orbit from its ECI state.

    The inverse of :func:`~formation_jax._orbit.kepler.elements_to_eci` (which takes the true anomaly:
    $M$ = :func:`~formation_jax._orbit.kepler.true_to_mean` of it). $\Omega$, $\omega$ and $M$ are returned in
    $(-\pi, \pi]$, $i$ in $[0, \pi]$.

    Singularities: at $e = 0$ the perigee is undefined and $\omega = 0$, $M = u$ is returned (the combinations
    $e\cos\omega$, $e\sin\omega$ and $u = \omega + M$, which the ROE use, are regular); at $i = 0$ the node is
    undefined ($\Omega$ is then $\pi$ or $0$ by the sign of zero, and $\omega$, $M$ are measured from it).

    Args:
        r: ECI position [m].
        v: ECI velocity [m/s].
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        ``(a, e, i, raan, argp, M)`` [m, -, rad, rad, rad, rad].
    """
    return _to_classical(_eci_to_nonsingular(r, v, mu))


def roe_from_elements(el_l: Elements, el_f: Elements) -> Vec6:
    r"""The ROE $a_l\,\delta\alpha$ [m] of a follower from the two element sets (D'Amico 2010, Ch. 2).

    Args:
        el_l: the leader's $(a, e, i, \Omega, \omega, M)$.
        el_f: the follower's.

    Returns:
        ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m], angle differences wrapped to $(-\pi, \pi]$.
    """
    return _roe_from_nonsingular(_to_nonsingular(el_l), _to_nonsingular(el_f))


def elements_from_roe(el_l: Elements, roe: Vec6) -> Elements:
    r"""The follower's elements from the leader's and the ROE: the exact inverse of :func:`roe_from_elements`.

    $a_f = a_l(1 + \delta a)$, $i_f = i_l + \delta i_x$, $\Omega_f = \Omega_l + \delta i_y/\sin i_l$,
    $e_f(\cos\omega_f, \sin\omega_f) = e_l(\cos\omega_l, \sin\omega_l) + (\delta e_x, \delta e_y)$,
    $u_f = u_l + \delta\lambda - (\Omega_f - \Omega_l)\cos i_l$, $M_f = u_f - \omega_f$. At $i_l = 0$ only
    $\delta i_y = 0$ has an inverse ($\Omega_f = \Omega_l$); at $e_f = 0$, $\omega_f = 0$ (as
    :func:`eci_to_elements`).

    Args:
        el_l: the leader's $(a, e, i, \Omega, \omega, M)$.
        roe: ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m] ($a$ the leader's).

    Returns:
        The follower's ``(a, e, i, raan, argp, M)``, $\omega_f$ and $M_f$ in $(-\pi, \pi]$.
    """
    return _to_classical(_nonsingular_from_roe(_to_nonsingular(el_l), jnp.asarray(roe)))


def relative_state_from_roe(r_l: Vec3, v_l: Vec3, roe: Vec6, omega_l: Vec3,
                            mu: float = MU_EARTH) -> tuple[Vec3, Vec3]:
    r"""The follower's relative state (LVLH) from its ROE, exactly (through both osculating element sets).

    Leader elements from $(r_l, v_l)$, follower elements from the ROE (:func:`elements_from_roe`), the follower's
    ECI state $(r_f, v_f)$, then (conventions.md) $p = R_i^l (r_f - r_l)$ and
    $v = R_i^l (v_f - v_l) - \omega_l\times p$.

    Args:
        r_l: the leader's ECI position [m].
        v_l: its ECI velocity [m/s].
        roe: ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m].
        omega_l: LVLH's angular velocity, LVLH components [rad/s]: $[0, 0, |h|/r^2]$ for a Keplerian leader,
            :func:`formation_jax._orbit.leader.frame_rate` for a perturbed one (see :func:`leader_frame_rate`).
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        ``(p, v)``: the relative position [m] and its rate seen in LVLH [m/s], LVLH components.
    """
    ns_f = _nonsingular_from_roe(_eci_to_nonsingular(r_l, v_l, mu), jnp.asarray(roe))
    r_f, v_f = _nonsingular_to_eci(*ns_f, mu)
    R_i_l = lvlh_matrix(r_l, v_l)
    p = R_i_l @ (r_f - r_l)
    return p, R_i_l @ (v_f - v_l) - cross(omega_l, p)


def roe_from_relative_state(r_l: Vec3, v_l: Vec3, p: Vec3, v: Vec3, omega_l: Vec3,
                            mu: float = MU_EARTH) -> Vec6:
    r"""The ROE [m] of a follower at relative state $(p, v)$: the exact inverse of :func:`relative_state_from_roe`.

    $r_f = r_l + R_l^i p$, $v_f = v_l + R_l^i (v + \omega_l\times p)$, then both element sets.

    Args:
        r_l, v_l: the leader's ECI state [m, m/s].
        p, v: the relative position and its rate seen in LVLH [m, m/s], LVLH components.
        omega_l: LVLH's angular velocity, LVLH components [rad/s].
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m].
    """
    R_l_i = lvlh_matrix(r_l, v_l).T
    r_f = r_l + R_l_i @ p
    v_f = v_l + R_l_i @ (v + cross(omega_l, p))
    return _roe_from_nonsingular(_eci_to_nonsingular(r_l, v_l, mu), _eci_to_nonsingular(r_f, v_f, mu))


def leader_frame_rate(r_l: Vec3, v_l: Vec3, perturbations: Any = None,
                      ballistic_l: ScalarLike = 0.0) -> Vec3:
    r"""LVLH's angular velocity $\omega_l$ (LVLH components) at the leader's ECI state.

    $[0, 0, |h|/r^2]$ for a Keplerian leader; with a perturbed one (``perturbations.perturbs_leader``)
    :func:`formation_jax._orbit.leader.frame_rate` with the leader's J2 and drag acceleration
    (:func:`formation_jax._perturbations.acceleration.perturbing_acceleration`, as
    :meth:`formation_jax._models.relative.dynamics.ModelParams.leader_frame`).

    Args:
        r_l, v_l: the leader's ECI state [m, m/s].
        perturbations: the scenario's perturbations; ``None``: Keplerian.
        ballistic_l: the leader's $C_d A_l/m_l$ [m^2/kg].
    """
    a_pert = jnp.zeros_like(r_l)
    if perturbations is not None and perturbations.perturbs_leader:
        a_pert = perturbing_acceleration(r_l, v_l, jnp.asarray(E_Z, dtype=r_l.dtype), ballistic_l,
                                         j2=perturbations.j2, drag=perturbations.drag,
                                         atmosphere=perturbations.atmosphere)
    return frame_rate(r_l, v_l, a_pert)


def initial_relative_state(orbit: Any, leader: Any, perturbations: Any,
                           roe: Vec6) -> tuple[Vec3, Vec3]:
    r"""The relative state at t = 0 of a follower given by its ROE (the scenario key ``roe_m``).

    The leader's ECI state from ``[orbit]`` (:func:`~formation_jax._orbit.kepler.elements_to_eci`, as
    :func:`formation_jax._models.relative.dynamics.leader_eci_state`), LVLH's rate from
    :func:`leader_frame_rate` (the leader's ballistic coefficient $C_d A_l/m_l$), then
    :func:`relative_state_from_roe`.
    """
    o = orbit
    r_l, v_l = elements_to_eci(o.semi_major_axis_m, o.eccentricity, o.inclination_rad, o.raan_rad,
                               o.arg_perigee_rad, o.true_anomaly_rad)
    ballistic_l = perturbations.drag_coefficient * leader.drag_area_m2 / leader.mass_kg
    return relative_state_from_roe(r_l, v_l, roe, leader_frame_rate(r_l, v_l, perturbations, ballistic_l))


_roe_batch = cached_program(jax.jit(jax.vmap(jax.vmap(roe_from_relative_state, in_axes=(None, None, 0, 0, None)),
                                             in_axes=(0, 0, 0, 0, 0))), "roe")


def roe(scenario: Any, traj: Any) -> Float[Array, "T n 6"]:
    r"""The ROE of every follower at every output time of a simulation [m].

    From the trajectory's leader state (``traj.r_l``, ``traj.v_l``), the frame's rate ``traj.omega_l`` and the
    relative states ``traj.p``, ``traj.v`` (:func:`roe_from_relative_state`), so it holds for a Keplerian and a
    perturbed leader alike and stays differentiable.

    Args:
        scenario: the scenario simulated.
        traj: its :class:`~formation_jax.Trajectory` (``fj.simulate(scenario)``).

    Returns:
        (T, n, 6): ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m] per time and follower.

    Raises:
        ValueError: the trajectory has another follower count than the scenario.

    Example:
        >>> sc = fj.scenario_from_dict({"followers": [{"initial": {"roe_m": [0, -100, 50, 0, 50, 0]}}]})
        >>> fj.roe(sc, fj.simulate(sc))[0, 0]  # the scenario's roe_m, at t = 0
    """
    n = scenario.followers.count
    if traj.p.shape[-2] != n:
        raise ValueError(f"the trajectory has {traj.p.shape[-2]} followers, the scenario {n}")
    return _roe_batch(traj.r_l, traj.v_l, traj.p, traj.v, traj.omega_l)


# ----------------------------------------------------------------------------------------------
# The linear (near-circular) map and passive safety


def roe_to_lvlh_linear(roe: Vec6, a: ScalarLike, u: ScalarLike, mu: float = MU_EARTH) -> tuple[Vec3, Vec3]:
    r"""The first-order relative state (LVLH) of small ROE about a circular leader orbit.

    D'Amico (2010), Ch. 2 (the Hill-Clohessy-Wiltshire solution in ROE), at the instant itself (the drift
    $-\tfrac32\delta a\,(u - u_0)$ of the along-track is the change of $\delta\lambda$ since $u_0$):

    $x = a(\delta a - \delta e_x\cos u - \delta e_y\sin u)$,
    $y = a(\delta\lambda + 2\delta e_x\sin u - 2\delta e_y\cos u)$,
    $z = a(\delta i_x\sin u - \delta i_y\cos u)$,

    and, with $\dot u = n$ and $\dot{\delta\lambda} = -\tfrac32 n\,\delta a$,
    $\dot x = a n(\delta e_x\sin u - \delta e_y\cos u)$,
    $\dot y = a n(-\tfrac32\delta a + 2\delta e_x\cos u + 2\delta e_y\sin u)$,
    $\dot z = a n(\delta i_x\cos u + \delta i_y\sin u)$.

    Derivation: to first order in the ROE and $e$, $r = a(1 - e_x\cos u - e_y\sin u)$, the true argument of
    latitude is $\theta = u + 2(e_x\sin u - e_y\cos u)$, the along-track offset is $a(\delta\theta + \cos i\,
    \delta\Omega)$ and the normal one $a(\delta i\sin\theta - \sin i\,\delta\Omega\cos\theta)$. The error of
    the exact map (:func:`relative_state_from_roe`) about it is second order in the ROE (the tests check).

    Args:
        roe: ``[a da, a dlambda, a dex, a dey, a dix, a diy]`` [m].
        a: the leader's semi-major axis [m] (for $n = \sqrt{\mu/a^3}$).
        u: the leader's (mean) argument of latitude [rad].
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        ``(p, v)`` [m, m/s], LVLH components ($v = dp/dt$ seen in LVLH).
    """
    da, dl, dex, dey, dix, diy = (jnp.asarray(roe)[..., k] for k in range(6))
    c, s = jnp.cos(u), jnp.sin(u)
    n = mean_motion(a, mu)
    p = jnp.stack([da - dex * c - dey * s, dl + 2.0 * dex * s - 2.0 * dey * c, dix * s - diy * c], axis=-1)
    v = n * jnp.stack([dex * s - dey * c, -1.5 * da + 2.0 * dex * c + 2.0 * dey * s, dix * c + diy * s], axis=-1)
    return p, v


def passive_safety_margin(roe: Float[Array, "*batch 6"]) -> Float[Array, "*batch"]:
    r"""The minimum radial-normal separation [m] over one orbit of the linear model (D'Amico & Montenbruck 2006).

    With $\delta a = 0$, :func:`roe_to_lvlh_linear` gives $x = -A\cos(u - \varphi)$, $z = B\sin(u - \vartheta)$
    for $a\delta e = A(\cos\varphi, \sin\varphi)$, $a\delta i = B(\cos\vartheta, \sin\vartheta)$. So
    $x^2 + z^2 = w^T (a^2\delta e\,\delta e^T + m m^T) w$ with $w = (\cos u, \sin u)$ and
    $m = a(-\delta i_y, \delta i_x)$, and its minimum over $u$ is the matrix's smallest eigenvalue
    $\lambda_{min} = 2\det/(\mathrm{tr} + \sqrt{\mathrm{tr}^2 - 4\det})$ with $\det = a^4(\delta e\cdot\delta i)^2$,
    $\mathrm{tr}^2 - 4\det = a^4[(|\delta e|^2 - |\delta i|^2)^2 + 4(\delta e\times\delta i)^2]$:

    $$d_{min} = \sqrt{\lambda_{min}} = |a\delta e\cdot a\delta i|\,\sqrt{2/(A^2 + B^2 + \sqrt{(A^2 - B^2)^2 +
    4(a\delta e\times a\delta i)^2})},$$

    $\min(A, B)$ for parallel vectors, 0 for perpendicular ones. Written without angles and without the
    cancellation of the textbook form, so it is finite and differentiable at parallel vectors of equal length and
    at zero ROE (where it is 0). $\delta a$ and $\delta\lambda$ do not enter (a passively safe formation has
    $\delta a = 0$).

    Args:
        roe: ``[..., 6]`` ROE [m].

    Returns:
        ``[...]`` the margin [m].
    """
    roe = jnp.asarray(roe)
    de, di = roe[..., 2:4], roe[..., 4:6]
    dot = jnp.sum(de * di, axis=-1)
    cross = de[..., 0] * di[..., 1] - de[..., 1] * di[..., 0]
    A2, B2 = jnp.sum(de * de, axis=-1), jnp.sum(di * di, axis=-1)
    denom = A2 + B2 + safe_norm(jnp.stack([A2 - B2, 2.0 * cross], axis=-1))
    ok = denom > 0.0
    return jnp.where(ok, jnp.abs(dot) * jnp.sqrt(2.0 / jnp.where(ok, denom, 1.0)), 0.0)
