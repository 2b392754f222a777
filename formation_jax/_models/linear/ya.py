r"""The Yamanaka-Ankersen state transition matrix: linear relative motion about a Keplerian leader of any
eccentricity $0 \le e < 1$.

Reference: K. Yamanaka and F. Ankersen (2002), "New state transition matrix for relative motion on an arbitrary
elliptical orbit", J. Guidance, Control, and Dynamics 25(1), 60-66 (below "YA").

The equations it solves are the Tschauner-Hempel equations: seed 002's relative translation (eq. 19) linearised in
$p$ for a Keplerian leader. In the package's LVLH axes (x radial, y along-track, z orbit normal;
``shared/spec/conventions.md``), with $\dot\nu = \sqrt{\mu p}/r_l^2$ and $\ddot\nu = -2\dot r_l\dot\nu/r_l$,

$$\begin{aligned}
\ddot x &= 2\dot\nu\dot y + \ddot\nu y + \dot\nu^2 x + 2\mu x/r_l^3, \\
\ddot y &= -2\dot\nu\dot x - \ddot\nu x + \dot\nu^2 y - \mu y/r_l^3, \\
\ddot z &= -\mu z/r_l^3
\end{aligned}$$

(from :func:`formation_jax.relative.n_t` and ``D_t``: $\mu/r_f^3 \approx \mu/r_l^3 (1 - 3x/r_l)$ and
$\mu(1/r_l^2 - r_l/r_f^3) \approx 3\mu x/r_l^3$).

YA's own LVLH has x along-track (V-bar), y = minus the orbit normal (H-bar) and z = radially down (R-bar):
$p_{YA} = T p$ with the rotation $T = [[0, 1, 0], [0, 0, -1], [-1, 0, 0]]$, the same for velocities (the frames
turn together). YA then scale by $\rho = 1 + e\cos\nu$ and take derivatives with respect to the true anomaly:
$\tilde r = \rho r$, $\tilde r' = -e\sin\nu\, r + \dot r/(k^2\rho)$ with $k^2 = \sqrt{\mu/p^3}$ (so that
$\dot\nu = k^2\rho^2$), in which the equations become $\tilde x'' = 2\tilde z'$, $\tilde z'' = 3\tilde z/\rho -
2\tilde x'$, $\tilde y'' = -\tilde y$. Their solution is the fundamental matrix $\Phi_\nu$ of the in-plane state
$[\tilde x, \tilde z, \tilde x', \tilde z']$, built on $s = \rho\sin\nu$, $c = \rho\cos\nu$ and the integral
$J = k^2 (t - t_0) = \int_{\nu_0}^{\nu} d\nu/\rho^2$, times its closed-form inverse at $\nu_0$ (YA's
"pseudo-initial values", free of $J$ since $J(\nu_0) = 0$); out of the plane, a rotation by $\nu - \nu_0$.
"""

import jax.numpy as jnp
import numpy as np

from ..._constants import MU_EARTH
from ..._math.types import Mat6, ScalarLike
from ..._orbit.kepler import semi_latus_rectum, true_anomaly_at

_T_YA_OURS = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
"""$T$: our LVLH components (radial, along-track, normal) to YA's (V-bar, H-bar, R-bar)."""

_IN_PLANE = np.array([0, 2, 3, 5])
"""Where YA's in-plane state $[\\tilde x, \\tilde z, \\tilde x', \\tilde z']$ sits in $[\\tilde r; \\tilde r']$."""
_OUT_OF_PLANE = np.array([1, 4])
"""Where $[\\tilde y, \\tilde y']$ sits in $[\\tilde r; \\tilde r']$."""


def _stack2(rows):
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _in_plane_fundamental(e, nu, J):
    r"""YA's in-plane fundamental matrix $\Phi_\nu$ of $[\tilde x, \tilde z, \tilde x', \tilde z']$:

    $[[1, -c(1 + 1/\rho), s(1 + 1/\rho), 3\rho^2 J], [0, s, c, 2 - 3esJ], [0, 2s, 2c - e, 3(1 - 2esJ)],
    [0, s', c', -3e(s'J + s/\rho^2)]]$ with $s' = \cos\nu + e\cos 2\nu$, $c' = -(\sin\nu + e\sin 2\nu)$.
    Each column solves $\tilde x'' = 2\tilde z'$, $\tilde z'' = 3\tilde z/\rho - 2\tilde x'$ (with $J' = 1/\rho^2$).
    """
    rho = 1.0 + e * jnp.cos(nu)
    s, c = rho * jnp.sin(nu), rho * jnp.cos(nu)
    ds = jnp.cos(nu) + e * jnp.cos(2.0 * nu)
    dc = -(jnp.sin(nu) + e * jnp.sin(2.0 * nu))
    z, o = jnp.zeros_like(rho), jnp.ones_like(rho)
    return _stack2([
        [o, -c * (1.0 + 1.0 / rho), s * (1.0 + 1.0 / rho), 3.0 * rho**2 * J],
        [z, s, c, 2.0 - 3.0 * e * s * J],
        [z, 2.0 * s, 2.0 * c - e, 3.0 * (1.0 - 2.0 * e * s * J)],
        [z, ds, dc, -3.0 * e * (ds * J + s / rho**2)],
    ])


def _in_plane_fundamental_inverse(e, nu0):
    r"""YA's closed-form $\Phi_{\nu_0}^{-1}$ (at $J = 0$), the map to their pseudo-initial values:

    $\frac{1}{1 - e^2}[[1 - e^2, 3es(1/\rho + 1/\rho^2), -es(1 + 1/\rho), 2 - ec],
    [0, -3s(1/\rho + e^2/\rho^2), s(1 + 1/\rho), c - 2e], [0, -3(c/\rho + e), c(1 + 1/\rho) + e, -s],
    [0, 3\rho + e^2 - 1, -\rho^2, es]]$ at $\nu_0$.
    """
    rho = 1.0 + e * jnp.cos(nu0)
    s, c = rho * jnp.sin(nu0), rho * jnp.cos(nu0)
    eta2 = 1.0 - e * e
    z = jnp.zeros_like(rho)
    return _stack2([
        [eta2 + z, 3.0 * e * s * (1.0 / rho + 1.0 / rho**2), -e * s * (1.0 + 1.0 / rho), 2.0 - e * c],
        [z, -3.0 * s * (1.0 / rho + e * e / rho**2), s * (1.0 + 1.0 / rho), c - 2.0 * e],
        [z, -3.0 * (c / rho + e), c * (1.0 + 1.0 / rho) + e, -s],
        [z, 3.0 * rho + e * e - 1.0, -(rho**2), e * s],
    ]) / eta2


def _to_tilde(e, nu, k2):
    r"""$[\tilde r; \tilde r'] = L(\nu) [r; \dot r]$ per axis: $L = [[\rho, 0], [-e\sin\nu, 1/(k^2\rho)]]$, 6 x 6."""
    rho = 1.0 + e * jnp.cos(nu)
    eye = jnp.eye(3, dtype=rho.dtype)
    return jnp.block([[rho * eye, 0.0 * eye], [-e * jnp.sin(nu) * eye, eye / (k2 * rho)]])


def _from_tilde(e, nu, k2):
    r"""$L(\nu)^{-1} = [[1/\rho, 0], [k^2 e\sin\nu, k^2\rho]]$ per axis, 6 x 6."""
    rho = 1.0 + e * jnp.cos(nu)
    eye = jnp.eye(3, dtype=rho.dtype)
    return jnp.block([[eye / rho, 0.0 * eye], [k2 * e * jnp.sin(nu) * eye, k2 * rho * eye]])


def ya_stm_anomalies(a: ScalarLike, e: ScalarLike, nu0: ScalarLike, nu: ScalarLike, dt: ScalarLike,
                     mu: float = MU_EARTH) -> Mat6:
    r"""The Yamanaka-Ankersen matrix between two given true anomalies $\nu_0$ and $\nu$, $dt$ seconds apart.

    The same as :func:`ya_stm` when ``nu`` is the anomaly Kepler's equation gives after ``dt``; it leaves the
    caller to supply both (for a grid already solved, or to chain steps $\nu_0 \to \nu_1 \to \nu_2$). ``dt``
    enters only through $J = k^2\,dt$, and ``nu`` must be consistent with it.

    Args:
        a: the leader's semi-major axis [m].
        e: its eccentricity, $0 \le e < 1$.
        nu0: the true anomaly at the start [rad].
        nu: the true anomaly at the end [rad] (unwrapped or not: only its sine and cosine are used).
        dt: the time between them [s].
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        The (6, 6) matrix mapping $[p; v]$ at $\nu_0$ to $[p; v]$ at $\nu$, LVLH axes (x radial, y along-track,
        z normal), $v = dp/dt$ seen in LVLH.
    """
    a, e, nu0, nu, dt = (jnp.asarray(x) for x in (a, e, nu0, nu, dt))
    p = semi_latus_rectum(a, e)
    k2 = jnp.sqrt(mu / p**3)
    J = k2 * dt
    Phi_ip = _in_plane_fundamental(e, nu, J) @ _in_plane_fundamental_inverse(e, nu0)
    dnu = nu - nu0
    Phi_oop = _stack2([[jnp.cos(dnu), jnp.sin(dnu)], [-jnp.sin(dnu), jnp.cos(dnu)]])
    Phi_tilde = jnp.zeros((6, 6), dtype=Phi_ip.dtype)
    Phi_tilde = Phi_tilde.at[np.ix_(_IN_PLANE, _IN_PLANE)].set(Phi_ip)
    Phi_tilde = Phi_tilde.at[np.ix_(_OUT_OF_PLANE, _OUT_OF_PLANE)].set(Phi_oop)
    T = jnp.asarray(_T_YA_OURS, dtype=Phi_ip.dtype)
    zero = jnp.zeros_like(T)
    G = jnp.block([[T, zero], [zero, T]])  # ours -> YA's axes, positions and velocities alike
    # ours at nu0 -> YA axes -> tilde at nu0 -> YA's 6 x 6 -> time-velocity at nu -> ours
    return G.T @ _from_tilde(e, nu, k2) @ Phi_tilde @ _to_tilde(e, nu0, k2) @ G


def ya_stm(a: ScalarLike, e: ScalarLike, nu0: ScalarLike, t: ScalarLike, mu: float = MU_EARTH) -> Mat6:
    r"""Yamanaka-Ankersen state transition matrix $\Phi(t)$, $[p(t); v(t)] = \Phi(t)\,[p(0); v(0)]$.

    The closed-form solution of the Tschauner-Hempel equations (the linearised relative motion about a Keplerian
    leader of any eccentricity $0 \le e < 1$; YA 2002), in the package's LVLH axes:

    $\Phi(t) = G^T L(\nu)^{-1}\,\tilde\Phi(\nu, \nu_0)\,L(\nu_0)\,G$

    where $G$ turns our axes into YA's, $L$ maps $[r; \dot r]$ to their variables $[\rho r;
    (\rho r)']$ (derivative in $\nu$), and $\tilde\Phi$ holds $\Phi_\nu \Phi_{\nu_0}^{-1}$ in the plane
    ($J = k^2 t$) and the rotation by $\nu - \nu_0$ out of it. The true anomaly at ``t`` comes from Kepler's
    equation (:func:`formation_jax.orbit.true_anomaly_at`). At $e = 0$ it equals :func:`cw_stm`.

    A linear reference for the Keplerian case: J2, drag and any perturbation of the leader are ignored, and the
    error against the nonlinear model grows with the square of the separation. jit-able, vmappable and
    differentiable in every argument but ``mu``.

    Args:
        a: the leader's semi-major axis [m].
        e: its eccentricity, $0 \le e < 1$.
        nu0: its true anomaly at time 0 [rad].
        t: elapsed time [s].
        mu: the gravitational parameter [m^3/s^2].

    Returns:
        The (6, 6) matrix mapping $[x, y, z, \dot x, \dot y, \dot z]$ at 0 to the same at ``t`` (x radial,
        y along-track, z normal; $v = dp/dt$ seen in LVLH).

    Example:
        >>> import formation_jax as fj
        >>> Phi = fj.linear.ya_stm(7.0e6, 0.1, 0.0, 600.0)
        >>> Phi.shape
        (6, 6)
    """
    nu = true_anomaly_at(t, a, e, nu0, mu)
    return ya_stm_anomalies(a, e, nu0, nu, t, mu)
