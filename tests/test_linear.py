"""The linear references ``fj.linear``: Clohessy-Wiltshire and Yamanaka-Ankersen state transition matrices.

Checked against an independent numerical integration (scipy DOP853) of the linearised Tschauner-Hempel equations
written here in the package's LVLH frame, against each other at e = 0, for the invariants of a state transition
matrix (identity at 0, unit determinant, composition), for their gradients, and against the nonlinear model
(``fj.simulate`` without perturbations): the Yamanaka-Ankersen error shrinks with the square of the separation.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.integrate import solve_ivp

import formation_jax as fj

MU = 3.986004418e14

# the compiled functions every test shares: batched over (nu0, t)
_ya = jax.jit(jax.vmap(fj.linear.ya_stm, in_axes=(None, None, 0, 0)))
_ya_anomalies = jax.jit(jax.vmap(fj.linear.ya_stm_anomalies, in_axes=(None, None, 0, 0, 0)))
_cw = jax.jit(jax.vmap(fj.linear.cw_stm, in_axes=(None, 0)))
_true_anomaly = jax.jit(jax.vmap(fj.orbit.true_anomaly_at, in_axes=(0, None, None, 0)))

# (a [m], e): a low orbit, a moderately and a highly eccentric one (perigee above 5000 km altitude)
ORBITS = {0.0: 7.0e6, 0.2: 9.0e6, 0.7: 4.0e7}


def _period(a):
    return 2.0 * np.pi * np.sqrt(a**3 / MU)


def _dimensionless(Phi, a):
    """$S\\Phi S^{-1}$ with $S = diag(1, 1, 1, 1/n, 1/n, 1/n)$: velocities in units of n metres, so that every
    entry of the matrix has the same unit and one relative error is meaningful."""
    n = np.sqrt(MU / a**3)
    s = np.array([1.0, 1.0, 1.0, 1.0 / n, 1.0 / n, 1.0 / n])
    return np.asarray(Phi) * s[..., :, None] / s[..., None, :]


def _rel_err(Phi, Phi_ref, a):
    A, B = _dimensionless(Phi, a), _dimensionless(Phi_ref, a)
    return float(np.max(np.abs(A - B)) / np.max(np.abs(B)))


def _th_matrix(a, e, nu):
    """The linearised relative translation about a Keplerian leader in OUR LVLH axes (x radial, y along-track,
    z normal): $\\dot X = A X$, $X = [p; v]$, written independently of the package:
    x'' = 2 nu_d y' + nu_dd y + nu_d^2 x + 2 mu/r^3 x, y'' = -2 nu_d x' - nu_dd x + nu_d^2 y - mu/r^3 y,
    z'' = -mu/r^3 z (seed 002 eq. 19 with mu/r_f^3 ~ mu/r^3 (1 - 3x/r), mu(1/r^2 - r/r_f^3) ~ 3 mu x/r^3)."""
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * np.cos(nu))
    nu_d = np.sqrt(MU * p) / r**2
    r_d = np.sqrt(MU / p) * e * np.sin(nu)
    nu_dd = -2.0 * r_d * nu_d / r
    g = MU / r**3
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3, :] = [nu_d**2 + 2.0 * g, nu_dd, 0.0, 0.0, 2.0 * nu_d, 0.0]
    A[4, :] = [-nu_dd, nu_d**2 - g, 0.0, -2.0 * nu_d, 0.0, 0.0]
    A[5, :] = [0.0, 0.0, -g, 0.0, 0.0, 0.0]
    return A, nu_d


def _integrated_stm(a, e, nu0, ts):
    """The state transition matrix by DOP853 (rtol 1e-12) of $\\dot\\Phi = A(\\nu)\\Phi$, with $\\nu$ integrated
    alongside ($\\dot\\nu = \\sqrt{\\mu p}/r^2$), not taken from Kepler's equation."""

    def rhs(_, y):
        A, nu_d = _th_matrix(a, e, y[-1])
        return np.concatenate([(A @ y[:36].reshape(6, 6)).ravel(), [nu_d]])

    y0 = np.concatenate([np.eye(6).ravel(), [nu0]])
    sol = solve_ivp(rhs, (0.0, ts[-1]), y0, method="DOP853", t_eval=ts, rtol=1e-12, atol=1e-13)
    assert sol.success
    return sol.y[:36].T.reshape(-1, 6, 6), sol.y[-1]


def test_cw_equals_ya_at_zero_eccentricity():
    a = ORBITS[0.0]
    n = np.sqrt(MU / a**3)
    ts = jnp.array([1.0, 400.0, 2500.0, 6000.0, 20000.0, -3000.0])
    nu0 = jnp.array([0.0, 0.7, 2.0, -2.5, 4.0, 5.5])
    Phi_ya = _ya(a, 0.0, nu0, ts)
    Phi_cw = _cw(n, ts)
    assert max(_rel_err(Phi_ya[k], Phi_cw[k], a) for k in range(len(ts))) < 1e-10


@pytest.mark.parametrize("e", [0.0, 0.2, 0.7])
def test_ya_against_integrated_linear_equations(e):
    """Over 1.3 leader periods (the e = 0.7 case through a perigee passage), from an anomaly off the apsides."""
    a = ORBITS[e]
    nu0 = 0.4
    ts = np.linspace(0.0, 1.3 * _period(a), 7)[1:]
    Phi_ref, nu_ref = _integrated_stm(a, e, nu0, ts)
    Phi = _ya(a, e, jnp.full(ts.shape, nu0), jnp.asarray(ts))
    # the closed-form anomaly of Kepler's equation and the integrated one agree
    nu = _true_anomaly(jnp.asarray(ts), a, e, jnp.full(ts.shape, nu0))
    np.testing.assert_allclose(np.asarray(nu), nu_ref, rtol=0.0, atol=1e-9)
    errs = [_rel_err(Phi[k], Phi_ref[k], a) for k in range(len(ts))]
    assert max(errs) < 1e-8, errs
    if e == 0.0:
        Phi_cw = _cw(np.sqrt(MU / a**3), jnp.asarray(ts))
        assert max(_rel_err(Phi_cw[k], Phi_ref[k], a) for k in range(len(ts))) < 1e-8


@pytest.mark.parametrize("e", [0.0, 0.2, 0.7])
def test_stm_invariants(e):
    """$\\Phi(0) = I$; $\\det\\Phi = 1$ (Liouville: the trace of the system matrix is zero); the composition
    $\\Phi(t_2, t_1)\\Phi(t_1, 0) = \\Phi(t_2, 0)$, with $\\Phi(t_2, t_1)$ the matrix over $t_2 - t_1$ from the
    anomaly at $t_1$ (a Keplerian leader's motion depends on the time only through its anomaly)."""
    a = ORBITS[e]
    T = _period(a)
    nu0 = 1.1
    t1 = T * jnp.array([0.0, 0.3, 0.45, 0.8, 1.2, 0.6])
    t2 = T * jnp.array([0.2, 0.7, 1.6, 2.5, 1.25, 0.1])
    n = t1.shape[0]
    nu1 = _true_anomaly(t1, a, e, jnp.full((n,), nu0))
    Phi_10 = _ya(a, e, jnp.full((n,), nu0), t1)
    Phi_21 = _ya(a, e, nu1, t2 - t1)
    Phi_20 = _ya(a, e, jnp.full((n,), nu0), t2)
    assert _rel_err(Phi_10[0], np.eye(6), a) < 1e-13
    for k in range(n):
        assert _rel_err(Phi_21[k] @ Phi_10[k], Phi_20[k], a) < 1e-11
        assert abs(np.linalg.det(np.asarray(Phi_20[k])) - 1.0) < 1e-9
    # the same between two anomalies given explicitly
    nu2 = _true_anomaly(t2, a, e, jnp.full((n,), nu0))
    Phi_direct = _ya_anomalies(a, e, nu1, nu2, t2 - t1)
    assert max(_rel_err(Phi_direct[k], Phi_21[k], a) for k in range(n)) < 1e-12
    if e == 0.0:
        Phi_cw = _cw(np.sqrt(MU / a**3), t1)
        assert _rel_err(Phi_cw[0], np.eye(6), a) < 1e-13
        assert max(abs(np.linalg.det(np.asarray(P)) - 1.0) for P in Phi_cw) < 1e-9


def test_gradients():
    """Forward and reverse mode through Kepler's equation and the matrices, against finite differences."""
    a = 7.5e6

    @jax.jit
    def entries(e, nu0, t, n):
        # a few entries, in units that keep them of order one: position-position, position-velocity [1/n],
        # velocity-velocity
        ya = fj.linear.ya_stm(a, e, nu0, t)
        cw = fj.linear.cw_stm(n, t)
        return jnp.stack([ya[0, 1], ya[1, 3] * 1e-3, ya[4, 3], ya[2, 5] * 1e-3, cw[1, 4] * 1e-3, cw[3, 0] * 1e3])

    args = (jnp.asarray(0.3), jnp.asarray(0.9), jnp.asarray(2000.0), jnp.asarray(1.0e-3))
    check_grads(entries, args, order=1, modes=("fwd", "rev"), eps=1e-7, atol=1e-5, rtol=1e-5)


SCALES = (1.0, 0.5, 0.25)
P0 = np.array([400.0, -800.0, 300.0])
V0 = np.array([0.15, -0.4, 0.25])


@pytest.fixture(scope="module")
def keplerian_case():
    """One e = 0.1 scenario without perturbations over half an orbit, three followers on the same initial state
    scaled by 1, 1/2, 1/4 (the followers do not interact: one solve gives all three)."""
    sc = fj.scenario_from_dict({
        "orbit": {"semi_major_axis_km": 7500.0, "eccentricity": 0.1, "inclination_deg": 30.0,
                  "true_anomaly_deg": 40.0},
        "followers": [{"initial": {"position_m": (s * P0).tolist(), "velocity_m_s": (s * V0).tolist()}}
                      for s in SCALES],
        "perturbations": {"j2": False, "drag": False},
        "simulation": {"duration_s": 3000.0, "output_step_s": 1000.0},
    })
    return sc, fj.simulate(sc)


def test_propagate_against_nonlinear_model(keplerian_case):
    sc, traj = keplerian_case
    t, p_ya, v_ya = fj.linear.propagate(sc)
    _, p_cw, _ = fj.linear.propagate(sc, "clohessy-wiltshire")
    assert p_ya.shape == traj.p.shape and v_ya.shape == traj.v.shape
    np.testing.assert_array_equal(np.asarray(t), np.asarray(traj.t))
    err_ya = np.linalg.norm(np.asarray(p_ya - traj.p), axis=-1)[1:]  # (T - 1, 3 followers)
    err_cw = np.linalg.norm(np.asarray(p_cw - traj.p), axis=-1)[1:]
    # second order in the separation: each halving divides the error by 4
    ratios = err_ya[:, :-1] / err_ya[:, 1:]
    assert np.all((ratios > 3.5) & (ratios < 4.5)), ratios
    # small against the separation (kilometres) at the largest scale; CW, which drops the eccentricity (a
    # first-order effect), far worse at every scale
    sep = np.linalg.norm(np.asarray(traj.p), axis=-1)[1:]
    assert np.max(err_ya[:, 0] / sep[:, 0]) < 1e-3
    assert np.all(err_cw > 100.0 * err_ya)


def test_scenario_matrices(keplerian_case):
    sc, _ = keplerian_case
    o = sc.orbit
    T = sc.simulation.duration_s
    Phi_ya = fj.linear.yamanaka_ankersen(sc)
    np.testing.assert_array_equal(np.asarray(Phi_ya), np.asarray(fj.linear.ya_stm(
        o.semi_major_axis_m, o.eccentricity, o.true_anomaly_rad, T)))
    Phi_cw = fj.linear.clohessy_wiltshire(sc)
    np.testing.assert_array_equal(np.asarray(Phi_cw), np.asarray(fj.linear.cw_stm(
        fj.orbit.mean_motion(o.semi_major_axis_m), T)))
    # the propagation's last output is the horizon's matrix times the initial states
    _, p, v = fj.linear.propagate(sc)
    X0 = np.concatenate([sc.followers.position_m, sc.followers.velocity_m_s], axis=-1)
    np.testing.assert_allclose(np.concatenate([p[-1], v[-1]], axis=-1), X0 @ np.asarray(Phi_ya).T, rtol=1e-13)


def test_propagate_gradient(keplerian_case):
    """Differentiable in the scenario: d(final along-track position)/d(eccentricity) by jax.grad against a
    central difference."""
    sc, _ = keplerian_case

    def final_y(e):
        return fj.linear.propagate(eqx.tree_at(lambda s: s.orbit.eccentricity, sc, e))[1][-1, 0, 1]

    e0 = sc.orbit.eccentricity
    g = jax.grad(final_y)(e0)
    h = 1e-6
    fd = (final_y(e0 + h) - final_y(e0 - h)) / (2.0 * h)
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


def test_bad_model_name(keplerian_case):
    sc, _ = keplerian_case
    with pytest.raises(ValueError, match="yamanaka-ankersen.*clohessy-wiltshire.*'hill'"):
        fj.linear.propagate(sc, "hill")
