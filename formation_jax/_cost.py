r"""The tracking cost of a controlled formation, integrated as an extra state of the same ODE.

$J = \frac1T\int_0^T \sum_{followers} \left(w_p|p - p_d|^2 + w_q|\epsilon_e|^2 + w_u|U|^2\right) dt$

with $q_e = \bar q_d * q_a$ and $U = [F_a; \Upsilon_a]$ the (limited) controller output. Integrating it
with the state makes J exact to the solver tolerance and differentiable by the same adjoint.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._control.base import attitude_error
from ._dynamics import FormationState, ModelParams, formation_vector_field, initial_state, leader_kinematics
from ._scenario import Scenario, Tuning, _require_x64


class CostWeights(eqx.Module):
    position: jnp.ndarray
    attitude: jnp.ndarray
    control: jnp.ndarray
    horizon_s: jnp.ndarray


def cost_weights(sc: Scenario) -> CostWeights:
    t = sc.tuning if sc.tuning is not None else Tuning.default()
    return CostWeights(t.weight_position, t.weight_attitude, t.weight_control, t.horizon_s)


def running_cost(t, y: FormationState, prm: ModelParams, controller, w: CostWeights):
    """The integrand of J (already divided by the horizon)."""
    lk = leader_kinematics(y, prm)
    F, tau = controller(t, y, lk, prm)
    e_p = y.p - controller.position_m
    eps = attitude_error(y.q, controller.attitude)[..., 1:]
    per = (w.position * jnp.sum(e_p**2, axis=-1) + w.attitude * jnp.sum(eps**2, axis=-1)
           + w.control * (jnp.sum(F**2, axis=-1) + jnp.sum(tau**2, axis=-1)))
    return jnp.sum(per) / w.horizon_s


def cost_vector_field(t, yc, args):
    """$f$ of the state augmented with the running cost: ``yc = (FormationState, J)``."""
    prm, controller, w = args
    y, _ = yc
    return formation_vector_field(t, y, (prm, controller)), running_cost(t, y, prm, controller, w)


def tracking_cost(scenario: Scenario, *, solver=None, adjoint=None, max_steps=None, throw=True):
    """The tracking cost J of the scenario's controller over ``[tuning] horizon_s`` (a JAX scalar).

    Differentiable with respect to every floating-point leaf (gains included); weights and horizon from
    the scenario's ``[tuning]`` section (defaults when it has none).

    Raises:
        ValueError: the scenario has no controller (``[control] kind = "none"`` or no section).
    """
    from ._simulate import integrate

    _require_x64()
    if scenario.control is None:
        raise ValueError("tracking_cost needs a controller: the scenario has no [control] section (or kind = \"none\")")
    w = cost_weights(scenario)
    y0 = (initial_state(scenario), jnp.zeros_like(w.horizon_s))
    prm = ModelParams.from_scenario(scenario)
    sol = integrate(scenario, cost_vector_field, y0, (prm, scenario.control, w), t1=w.horizon_s, ts=None,
                    solver=solver, adjoint=adjoint, max_steps=max_steps, throw=throw)
    return sol.ys[1][-1]


def _gains(controller):
    return controller.kp, controller.kd


def _with_gains(controller, gains):
    return eqx.tree_at(_gains, controller, gains)


def cost_and_gain_gradient(scenario: Scenario, *, solver=None, max_steps=None, throw=True):
    r"""J and its gradient with respect to the controller gains, $(\partial J/\partial k_p, \partial J/\partial k_d)$,
    from **one** solve of the state augmented with its forward sensitivities.

    With $x = (y, J)$ and the gains $k$ (12 numbers), the sensitivity $S = \partial x/\partial k$ obeys the
    variational equation $\dot S = f_x S + f_k$, $S(0) = 0$; it is integrated with the state by the same solver
    on the same steps: the step controller's error norm is that of $x$ alone (the one
    :func:`tracking_cost` uses), so the steps are those of the forward simulation and $S(T)$ is the exact
    derivative of the discrete solution (as ``diffrax.ForwardMode`` gives; an explicit Runge-Kutta step
    commutes with linearisation). Each evaluation is one ``jax.linearize`` of the vector field (primal once)
    and its 12 tangents batched, so the gradient costs about 2 forward simulations instead of the ~25 of
    reverse mode through the solver (``benchmarks/gradients.py``).

    Returns:
        ``(J, (dJ_dkp, dJ_dkd))``, JAX arrays of the gains' shapes.
    """
    from ._simulate import integrate

    _require_x64()
    if scenario.control is None:
        raise ValueError("cost_and_gain_gradient needs a controller: the scenario has no [control] section")
    w = cost_weights(scenario)
    prm = ModelParams.from_scenario(scenario)
    controller = scenario.control
    gains = _gains(controller)
    sizes = [g.size for g in gains]
    m = sum(sizes)
    eye = jnp.eye(m, dtype=gains[0].dtype)
    dgains = tuple(eye[:, a:a + s].reshape((m,) + g.shape)
                   for a, s, g in zip((0, sizes[0]), sizes, gains, strict=True))  # the m unit directions, per gain array
    x0 = (initial_state(scenario), jnp.zeros_like(w.horizon_s))
    S0 = jax.tree.map(lambda x: jnp.zeros((m,) + jnp.shape(x), x.dtype), x0)

    def field(t, xs, args):
        prm, controller, w, dgains = args
        x, S = xs

        def f(x, gains):
            return cost_vector_field(t, x, (prm, _with_gains(controller, gains), w))

        dx, f_lin = jax.linearize(f, x, _gains(controller))
        return dx, jax.vmap(f_lin)(S, dgains)

    sol = integrate(scenario, field, (x0, S0), (prm, controller, w, dgains), t1=w.horizon_s, ts=None,
                    solver=solver, adjoint=diffrax.ForwardMode(), max_steps=max_steps, throw=throw,
                    norm=lambda err: optx.rms_norm(err[0]))
    (_, J), (_, S_J) = sol.ys
    g = S_J[-1]
    return J[-1], (g[: sizes[0]].reshape(gains[0].shape), g[sizes[0]:].reshape(gains[1].shape))
