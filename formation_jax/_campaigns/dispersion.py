r"""Monte Carlo dispersions: the ``[montecarlo]`` scenario section and the draw of one sample.

Sample $k$ draws from ``jax.random.fold_in(jax.random.key(seed), k)``, and each dispersed quantity from its own
``fold_in`` of that key (a fixed number per quantity), so sample 7 of 100 is sample 7 of $10^6$, and adding a
dispersed quantity later leaves the draws of the others unchanged. All sigmas are 1-sigma of independent
Gaussians, drawn independently for every follower (the drag coefficient, one number in a scenario, once per
sample):

- position $p' = p + \sigma_p \odot N$ and velocity $\dot p' = \dot p + \sigma_v \odot N$ (LVLH components);
- attitude $q' = q_{lb,fb} * q(\phi)$, $\phi = \sigma_q N$: a small rotation about the follower's own body axes
  (``quat_from_rotation_vector``), composed with the nominal attitude;
- angular velocity $\omega' = \omega + \sigma_\omega N$ (follower body components);
- drag coefficient $C_d' = \max(C_d + \sigma_{C_d} N, 0)$ (absolute);
- mass $m' = m \max(1 + \sigma_m N, 10^{-3})$ (relative; the floor only matters beyond $999/\sigma_m$ sigmas);
- inertia $J' = S J S$ with $S = \exp(\tfrac{\sigma_J}{2} H)$, $H = (N + N^T)/2$ for a 3 x 3 standard normal
  $N$: a congruence by a symmetric positive definite $S$, so $J'$ is symmetric positive definite whatever the
  draw; to first order $J' = J + \tfrac{\sigma_J}{2}(HJ + JH)$, so each principal moment of a diagonal $J$
  varies by the relative 1-sigma $\sigma_J$. (The triangle inequality of the principal moments, which the
  loader checks for nominal inertias, is not enforced on draws: the dynamics do not need it.)
- the leader's drag area $A_l' = A_l \max(1 + \sigma_{A_l} N, 0)$ (relative, once per sample; it acts when
  ``perturbations.leader`` and ``drag`` are on).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._math.linalg import expm3
from .._math.quaternion import quat_from_rotation_vector, quat_multiply
from .._scenario import SEED_MAX as SEED_MAX  # noqa: F401  (read from here before the types moved)
from .._scenario import Dispersion as Dispersion  # the [montecarlo] types are the scenario's; re-exported
from .._scenario import MonteCarlo as MonteCarlo
from .._scenario import Scenario

# the fold_in number of each dispersed quantity (never renumber: it would change every draw)
_POSITION, _VELOCITY, _ATTITUDE, _ANGULAR_VELOCITY, _DRAG_COEFFICIENT, _MASS, _INERTIA, _LEADER_DRAG_AREA = range(8)
_MASS_FLOOR = 1e-3


class DrawnInputs(eqx.Module):
    """The dispersed inputs of one sample (or, with a leading sample axis, of many)."""

    position_m: Float[Array, "n 3"]
    velocity_m_s: Float[Array, "n 3"]
    attitude: Float[Array, "n 4"]
    angular_velocity_rad_s: Float[Array, "n 3"]
    drag_coefficient: Float[Array, ""]
    mass_kg: Float[Array, " n"]
    inertia_kg_m2: Float[Array, "n 3 3"]
    leader_drag_area_m2: Float[Array, ""]


def sample_key(seed: Int[Array, ""] | int, k: Int[Array, ""] | int) -> jax.Array:
    """The key of sample ``k``: ``fold_in(key(seed), k)``."""
    return jax.random.fold_in(jax.random.key(seed), k)


def draw_inputs(scenario: Scenario, dispersion: Dispersion, key: jax.Array) -> DrawnInputs:
    """Draw the dispersed inputs of one sample around ``scenario``'s nominal values (module docstring).

    Args:
        scenario: the nominal scenario.
        dispersion: the 1-sigma dispersions.
        key: the sample's key, :func:`sample_key`.

    Returns:
        :class:`DrawnInputs`, one row per follower.
    """
    f = scenario.followers
    n = f.count
    dtype = f.position_m.dtype

    def normal(i, shape):
        return jax.random.normal(jax.random.fold_in(key, i), shape, dtype=dtype)

    d = dispersion
    p = f.position_m + d.position_m * normal(_POSITION, (n, 3))
    v = f.velocity_m_s + d.velocity_m_s * normal(_VELOCITY, (n, 3))
    q = quat_multiply(f.attitude, quat_from_rotation_vector(d.attitude_rad * normal(_ATTITUDE, (n, 3))))
    w = f.angular_velocity_rad_s + d.angular_velocity_rad_s * normal(_ANGULAR_VELOCITY, (n, 3))
    cd = jnp.maximum(scenario.perturbations.drag_coefficient + d.drag_coefficient * normal(_DRAG_COEFFICIENT, ()),
                     0.0)
    m = f.mass_kg * jnp.maximum(1.0 + d.mass_fraction * normal(_MASS, (n,)), _MASS_FLOOR)
    N = normal(_INERTIA, (n, 3, 3))
    H = 0.5 * (N + jnp.swapaxes(N, -1, -2))
    S = expm3(0.5 * d.inertia_fraction * H)  # batched over the followers
    J = S @ f.inertia_kg_m2 @ S
    J = 0.5 * (J + jnp.swapaxes(J, -1, -2))
    area_l = scenario.leader.drag_area_m2 * jnp.maximum(
        1.0 + d.leader_drag_area_fraction * normal(_LEADER_DRAG_AREA, ()), 0.0)
    return DrawnInputs(position_m=p, velocity_m_s=v, attitude=q, angular_velocity_rad_s=w, drag_coefficient=cd,
                       mass_kg=m, inertia_kg_m2=J, leader_drag_area_m2=area_l)


def with_inputs(scenario: Scenario, inputs: DrawnInputs) -> Scenario:
    """The scenario of one sample: ``scenario`` with its followers' initial state, mass, inertia, the drag
    coefficient and the leader's drag area replaced by ``inputs`` (an ordinary scenario: ``simulate`` it to re-run
    the sample)."""
    return eqx.tree_at(
        lambda s: (s.followers.position_m, s.followers.velocity_m_s, s.followers.attitude,
                   s.followers.angular_velocity_rad_s, s.followers.mass_kg, s.followers.inertia_kg_m2,
                   s.perturbations.drag_coefficient, s.leader.drag_area_m2),
        scenario,
        (inputs.position_m, inputs.velocity_m_s, inputs.attitude, inputs.angular_velocity_rad_s, inputs.mass_kg,
         inputs.inertia_kg_m2, inputs.drag_coefficient, inputs.leader_drag_area_m2),
    )
