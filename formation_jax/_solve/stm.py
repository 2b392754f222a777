r"""The state transition matrix of the nonlinear model: :func:`state_transition_matrix`.

$\Phi_f = \partial [p_f(T); v_f(T)] / \partial [p_f(0); v_f(0)]$ for every follower $f$, $T$ the scenario's duration,
in the package's LVLH convention ($p$ in LVLH, $v = dp/dt$ seen in LVLH, conventions.md). It is the derivative of the
solve itself, by forward-mode AD through diffrax (``diffrax.ForwardMode``): whatever the scenario's model, its
perturbations (J2, drag, gravity gradient), a perturbed leader and a controller (then the closed-loop STM). For a
Keplerian leader and small separations it tends to the Yamanaka-Ankersen STM (``fj.linear.yamanaka_ankersen``),
which the tests check; unlike it, it holds at any separation and eccentricity, and with the perturbations on.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._scenario import Scenario, _require_x64
from .simulate import simulate


@eqx.filter_jit
def _stm(sc: Scenario, solver):
    n = sc.followers.count
    # outputs at 0 and T only: the STM is over the whole duration, whatever the output grid
    sim = dataclasses.replace(sc.simulation, output_step_s=sc.simulation.duration_s, num_outputs=2)
    sc = eqx.tree_at(lambda s: s.simulation, sc, sim)
    x0 = jnp.concatenate([sc.followers.position_m, sc.followers.velocity_m_s], axis=-1)  # (n, 6)

    def final(x):
        s = eqx.tree_at(lambda s: (s.followers.position_m, s.followers.velocity_m_s), sc, (x[:, :3], x[:, 3:]))
        tr = simulate(s, solver=solver, adjoint=diffrax.ForwardMode())
        return jnp.concatenate([tr.p[-1], tr.v[-1]], axis=-1)

    # the whole (n, 6, n, 6) Jacobian: the followers do not act on each other in the models, but a user's
    # controller might couple them, so nothing is assumed; each follower's own block is its STM
    J = jax.jacfwd(final)(x0)
    i = jnp.arange(n)
    return J[i, :, i, :]


def state_transition_matrix(scenario: Scenario, *, solver: diffrax.AbstractSolver | None = None
                            ) -> Float[Array, "n 6 6"]:
    r"""The STM of every follower over the scenario's duration $T$ (module docstring):
    $\Phi_f = \partial [p_f(T); v_f(T)] / \partial [p_f(0); v_f(0)]$ (n, 6, 6), LVLH, SI units.

    Forward-mode AD through the nonlinear solve (``diffrax.ForwardMode``), 6 n tangents: every model, perturbation
    and controller of the scenario is in it; jit-compiled once per scenario structure.

    Args:
        scenario: the formation; its followers' initial ``position_m``, ``velocity_m_s`` are the expansion point.
        solver: a diffrax solver; default ``diffrax.Tsit5()``.

    Returns:
        (n, 6, 6): rows $[p(T); v(T)]$, columns $[p(0); v(0)]$.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import formation_jax as fj
        >>> fj.state_transition_matrix(fj.load_scenario()).shape
        (1, 6, 6)
    """
    _require_x64()
    return _stm(scenario, solver)
