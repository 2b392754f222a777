r"""``formation_jax.linear``: linear relative-motion models, the closed-form references for the Keplerian case.

Two state transition matrices of the linearised relative translation, in the package's LVLH axes (x radial,
y along-track, z orbit normal; $p = r_f - r_l$, $v = dp/dt$ seen in LVLH, ``shared/spec/conventions.md``):

- :func:`cw_stm`: Clohessy-Wiltshire (1960), a circular leader orbit;
- :func:`ya_stm`: Yamanaka-Ankersen (2002), a Keplerian leader of any eccentricity $0 \le e < 1$ (equal to
  Clohessy-Wiltshire at $e = 0$);

and their scenario-level forms (:func:`clohessy_wiltshire`, :func:`yamanaka_ankersen`, :func:`propagate`).

They are references, not models of the simulated formation: they are first order in the separation (the error
against :func:`formation_jax.simulate` grows with its square), and they ignore J2, drag, the perturbed leader
(``[perturbations] leader``), constant inputs and controllers. Compare them with ``fj.simulate`` of a scenario with
``[perturbations] j2 = false, drag = false``. Everything here is jnp only: jit-able, vmappable, differentiable.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._constants import MU_EARTH
from ..._math.types import Mat6
from ..._orbit.kepler import mean_motion
from ..._scenario import Scenario
from ..._solve.ode import output_times
from .cw import cw_stm as cw_stm
from .ya import ya_stm as ya_stm
from .ya import ya_stm_anomalies as ya_stm_anomalies

MODELS = ("yamanaka-ankersen", "clohessy-wiltshire")
"""The ``model`` names :func:`propagate` accepts."""


def clohessy_wiltshire(scenario: Scenario) -> Mat6:
    r"""The Clohessy-Wiltshire matrix of a scenario, over its whole horizon.

    $\Phi_{CW}(T)$ of :func:`cw_stm` with $T$ = ``scenario.simulation.duration_s`` and the mean motion
    $n = \sqrt{\mu/a^3}$ of the leader's ``scenario.orbit.semi_major_axis_m``. It treats the orbit as circular
    (the eccentricity is not used) and ignores J2, drag and the perturbed leader.

    Args:
        scenario: from :func:`formation_jax.load_scenario` or :func:`formation_jax.scenario_from_dict`.

    Returns:
        The (6, 6) matrix mapping $[p; v]$ at 0 to $[p; v]$ at the end of the horizon (LVLH axes).
    """
    n = mean_motion(scenario.orbit.semi_major_axis_m, MU_EARTH)
    return cw_stm(n, scenario.simulation.duration_s)


def yamanaka_ankersen(scenario: Scenario) -> Mat6:
    r"""The Yamanaka-Ankersen matrix of a scenario, over its whole horizon.

    $\Phi_{YA}(T)$ of :func:`ya_stm` with $T$ = ``scenario.simulation.duration_s``, from the leader's initial
    true anomaly ``scenario.orbit.true_anomaly_rad``, with its ``semi_major_axis_m`` and ``eccentricity``. Exact
    for the linearised motion about a Keplerian leader; J2, drag and the perturbed leader are ignored.

    Args:
        scenario: from :func:`formation_jax.load_scenario` or :func:`formation_jax.scenario_from_dict`.

    Returns:
        The (6, 6) matrix mapping $[p; v]$ at 0 to $[p; v]$ at the end of the horizon (LVLH axes).
    """
    orbit = scenario.orbit
    return ya_stm(orbit.semi_major_axis_m, orbit.eccentricity, orbit.true_anomaly_rad,
                  scenario.simulation.duration_s, MU_EARTH)


def _stms(scenario: Scenario, model: str, ts):
    orbit = scenario.orbit
    if model == "clohessy-wiltshire":
        n = mean_motion(orbit.semi_major_axis_m, MU_EARTH)
        return jax.vmap(lambda t: cw_stm(n, t))(ts)
    return jax.vmap(lambda t: ya_stm(orbit.semi_major_axis_m, orbit.eccentricity, orbit.true_anomaly_rad, t,
                                     MU_EARTH))(ts)


@eqx.filter_jit
def _propagate(scenario: Scenario, model: str):
    ts = output_times(scenario)
    Phi = _stms(scenario, model, ts)  # (T, 6, 6)
    f = scenario.followers
    X0 = jnp.concatenate([f.position_m, f.velocity_m_s], axis=-1)  # (n, 6)
    X = jnp.einsum("tij,nj->tni", Phi, X0)
    return ts, X[..., :3], X[..., 3:]


def propagate(scenario: Scenario, model: str = "yamanaka-ankersen"
              ) -> tuple[Float[Array, " T"], Float[Array, "T n 3"], Float[Array, "T n 3"]]:
    r"""Propagate every follower's initial relative state with a linear model to the scenario's output times.

    $[p(t_k); v(t_k)] = \Phi(t_k)\,[p(0); v(0)]$ for each follower, from ``scenario.followers.position_m`` and
    ``velocity_m_s``, at the output times of :func:`formation_jax.simulate` ($0, \Delta t, \dots \le$
    duration). The result has the axes of :class:`formation_jax.Trajectory` (time first, then follower), so it
    compares directly with ``traj.p`` and ``traj.v``. Only the Keplerian leader's orbit and the followers'
    initial states enter: J2, drag, the perturbed leader, constant inputs and controllers are ignored.
    jit-compiled (one compilation per scenario structure and model) and differentiable in the scenario's
    floating-point leaves.

    Args:
        scenario: from :func:`formation_jax.load_scenario` or :func:`formation_jax.scenario_from_dict`.
        model: ``"yamanaka-ankersen"`` (default; any eccentricity, :func:`ya_stm`) or ``"clohessy-wiltshire"``
            (circular orbit of the same semi-major axis, :func:`cw_stm`).

    Returns:
        ``(t, p, v)``: ``t`` (T,) [s], ``p`` (T, n, 3) [m] and ``v`` (T, n, 3) [m/s] in LVLH.

    Raises:
        ValueError: ``model`` is not one of :data:`MODELS`.

    Example:
        >>> import formation_jax as fj
        >>> sc = fj.load_scenario("scenario.toml")  # doctest: +SKIP
        >>> t, p, v = fj.linear.propagate(sc, "clohessy-wiltshire")  # doctest: +SKIP
    """
    if model not in MODELS:
        raise ValueError(f"model: expected one of {', '.join(repr(m) for m in MODELS)}, got {model!r}")
    return _propagate(scenario, model)


__all__ = ["cw_stm", "ya_stm", "ya_stm_anomalies", "clohessy_wiltshire", "yamanaka_ankersen", "propagate",
           "MODELS"]
