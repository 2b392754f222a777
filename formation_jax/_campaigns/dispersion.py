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

With flight software (``Scenario.flight``: thrusters, manoeuvres; ``shared/spec/conventions.md``, "Flight
software"), per follower and per thruster or manoeuvre (padding entries stay zero):

- each thruster's maximum thrust $F' = F \max(1 + \sigma_F N, 10^{-3})$ (``thrust_fraction``; relative, positive
  like the mass);
- each thruster's direction $d' = R(\phi) d$, tilted by the rotation vector $\phi = \sigma_d (I - d d^T) N$ for a
  3-vector standard normal $N$ (``thrust_direction_rad``): a Gaussian tilt of 1-sigma $\sigma_d$ about each of the
  two axes perpendicular to $d$ (the tilt angle $|\phi|$ is Rayleigh-distributed, mean $\sigma_d \sqrt{\pi/2}$); a
  rotation, so $d'$ stays unit; no rotation about $d$ itself (it would not move $d$);
- each manoeuvre's $\Delta v' = \max(1 + \sigma_{\Delta v} N, 0)\, R(\phi) \Delta v$: its magnitude scaled
  (``maneuver_fraction``; clipped at 0, no burn, never a reversed one) and its pointing tilted as a thruster's
  direction, $\phi = \sigma_{\angle} (I - u u^T) N$ with $u = \Delta v / |\Delta v|$
  (``maneuver_pointing_rad``), in the manoeuvre's own frame (LVLH or body).

The flight software does not know the errors: its allocation and modulators read the nominal thrusters
(``Hardware.fsw_max_thrust_N``, ``fsw_thruster_direction``, which :func:`with_inputs` leaves as they are), and the
dispersed ones fire; which thrusters take a commanded torque stays as the nominal geometry decided it. The
manoeuvres' propellant follows the dispersed $|\Delta v|$ (the rocket equation).
Without flight software none of these is drawn, and :class:`DrawnInputs` has none of their fields; a sigma above
zero where no follower has the hardware it disperses is an error naming the key, at load and at the start of
:func:`formation_jax.monte_carlo` (:func:`formation_jax._scenario.unused_dispersion`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._math.linalg import expm3, safe_norm
from .._math.quaternion import quat_from_rotation_vector, quat_multiply, quat_rotate
from .._scenario import SEED_MAX as SEED_MAX  # noqa: F401  (read from here before the types moved)
from .._scenario import Dispersion as Dispersion  # the [montecarlo] types are the scenario's; re-exported
from .._scenario import MonteCarlo as MonteCarlo
from .._scenario import Scenario

# the fold_in number of each dispersed quantity (never renumber: it would change every draw)
_POSITION, _VELOCITY, _ATTITUDE, _ANGULAR_VELOCITY, _DRAG_COEFFICIENT, _MASS, _INERTIA, _LEADER_DRAG_AREA = range(8)
_THRUST, _THRUST_DIRECTION, _MANEUVER, _MANEUVER_POINTING = range(8, 12)
_MASS_FLOOR = 1e-3
_THRUST_FLOOR = 1e-3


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
    # with flight software only (None without): the followers' hardware as drawn (Scenario.flight.hardware's leaves)
    max_thrust_N: Float[Array, "n J"] | None = None
    thruster_direction: Float[Array, "n J 3"] | None = None
    maneuver_dv_m_s: Float[Array, "n M 3"] | None = None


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
    flight = {}
    if scenario.flight is not None:
        hw = scenario.flight.hardware
        F, dirs, dv = hw.max_thrust_N, hw.thruster_direction, hw.maneuver_dv_m_s
        flight = dict(
            max_thrust_N=F * jnp.maximum(1.0 + d.thrust_fraction * normal(_THRUST, F.shape), _THRUST_FLOOR),
            thruster_direction=_tilted(dirs, d.thrust_direction_rad * normal(_THRUST_DIRECTION, dirs.shape)),
            maneuver_dv_m_s=jnp.maximum(1.0 + d.maneuver_fraction * normal(_MANEUVER, dv.shape[:-1]), 0.0)[..., None]
            * _tilted(dv, d.maneuver_pointing_rad * normal(_MANEUVER_POINTING, dv.shape)))
    return DrawnInputs(position_m=p, velocity_m_s=v, attitude=q, angular_velocity_rad_s=w, drag_coefficient=cd,
                       mass_kg=m, inertia_kg_m2=J, leader_drag_area_m2=area_l, **flight)


def _tilted(x: Float[Array, "... 3"], phi: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """``x`` rotated by the part of the rotation vector ``phi`` perpendicular to it (module docstring); a zero
    ``x`` stays zero, and a zero ``phi`` gives ``x`` exactly."""
    norm = safe_norm(x, keepdims=True)
    u = x / jnp.where(norm > 0.0, norm, 1.0)
    phi = phi - jnp.sum(phi * u, axis=-1, keepdims=True) * u
    return quat_rotate(quat_from_rotation_vector(phi), x)


def with_inputs(scenario: Scenario, inputs: DrawnInputs) -> Scenario:
    """The scenario of one sample: ``scenario`` with its followers' initial state, mass, inertia, the drag
    coefficient, the leader's drag area and (with flight software) the thrusters' maximum thrusts and directions
    and the manoeuvres' $\\Delta v$ replaced by ``inputs`` (an ordinary scenario: ``simulate`` it to re-run the
    sample)."""
    if inputs.max_thrust_N is not None:
        scenario = eqx.tree_at(
            lambda s: (s.flight.hardware.max_thrust_N, s.flight.hardware.thruster_direction,
                       s.flight.hardware.maneuver_dv_m_s),
            scenario, (inputs.max_thrust_N, inputs.thruster_direction, inputs.maneuver_dv_m_s))
    return eqx.tree_at(
        lambda s: (s.followers.position_m, s.followers.velocity_m_s, s.followers.attitude,
                   s.followers.angular_velocity_rad_s, s.followers.mass_kg, s.followers.inertia_kg_m2,
                   s.perturbations.drag_coefficient, s.leader.drag_area_m2),
        scenario,
        (inputs.position_m, inputs.velocity_m_s, inputs.attitude, inputs.angular_velocity_rad_s, inputs.mass_kg,
         inputs.inertia_kg_m2, inputs.drag_coefficient, inputs.leader_drag_area_m2),
    )
