r"""What a scenario says of its flight software and hardware: :class:`FlightSoftware` and :class:`Hardware`, which
:mod:`formation_jax._scenario` reads from ``[control]`` (``period_s``, ``latency_s``, ``modulator``, ``level_on``,
``level_off``) and the followers' ``propellant_kg``, ``[[followers.thrusters]]``, ``[[followers.wheels]]`` and
``[[followers.maneuvers]]`` (``shared/spec/conventions.md``, "Flight software").

The followers' hardware is stacked along the follower axis and padded to the largest count (thrusters $J$, wheels
$W$, manoeuvres $M$): a padding entry has ``present = 0`` (no force, no torque) and a manoeuvre time of $+\infty$.
Quantities a follower does not have are written as the value that makes them vanish: no ``propellant_kg``, an
infinite tank (its mass never runs out); a thruster or manoeuvre without ``isp_s``, an infinite specific impulse
(no mass flow).
"""

from __future__ import annotations

import math

import equinox as eqx
from jaxtyping import Array, Float

G0 = 9.80665
"""Standard gravity [m/s^2] of the mass flow $F/(I_{sp} g_0)$ and the rocket equation (conventions.md)."""

MODULATORS = ("none", "schmitt", "remainder")
"""``[control] modulator``: ideal on-times, Basilisk's ``thrFiringSchmitt`` or ``thrFiringRemainder``
(:mod:`formation_jax.actuators`)."""

FRAMES = ("lvlh", "body")
"""``[[followers.maneuvers]] frame``: the frame of ``dv_m_s``."""


class Hardware(eqx.Module):
    """The followers' actuators, manoeuvres and propellant, (n, ...) and padded (module docstring).

    Thrusters (n, J): ``thruster_position_m``, ``thruster_direction`` (n, J, 3, body), ``max_thrust_N``, ``isp_s``,
    ``min_on_time_s``, ``thruster_present``; ``fsw_max_thrust_N``, ``fsw_thruster_direction``: what the flight
    software believes they are (the allocation and the modulators use these; the nominal values, which a Monte
    Carlo campaign's thrust errors leave as they are while it disperses the thrusters themselves). Wheels (n, W):
    ``wheel_axis`` (n, W, 3), ``wheel_inertia_kg_m2``,
    ``wheel_max_torque_Nm``, ``wheel_max_speed_rad_s``, ``wheel_speed_rad_s`` (initial), ``wheel_present``.
    Manoeuvres (n, M): ``maneuver_t_s`` (sorted; $+\\infty$ padding), ``maneuver_dv_m_s`` (n, M, 3),
    ``maneuver_body`` (1: ``dv`` in the body frame, 0: LVLH), ``maneuver_isp_s``. ``propellant_kg`` (n,), part of
    ``followers.mass_kg``. ``torque_weight`` (n,): 1 where the thrusters take the commanded torque (no wheels, and
    thrusters that can make one); ``ideal_force`` / ``ideal_torque`` (n,): 1 where the commanded force / torque
    is applied as it is (held), no actuator taking it."""

    thruster_position_m: Float[Array, "n J 3"]
    thruster_direction: Float[Array, "n J 3"]
    max_thrust_N: Float[Array, "n J"]
    isp_s: Float[Array, "n J"]
    min_on_time_s: Float[Array, "n J"]
    thruster_present: Float[Array, "n J"]
    fsw_max_thrust_N: Float[Array, "n J"]
    fsw_thruster_direction: Float[Array, "n J 3"]
    wheel_axis: Float[Array, "n W 3"]
    wheel_inertia_kg_m2: Float[Array, "n W"]
    wheel_max_torque_Nm: Float[Array, "n W"]
    wheel_max_speed_rad_s: Float[Array, "n W"]
    wheel_speed_rad_s: Float[Array, "n W"]
    wheel_present: Float[Array, "n W"]
    maneuver_t_s: Float[Array, "n M"]
    maneuver_dv_m_s: Float[Array, "n M 3"]
    maneuver_body: Float[Array, "n M"]
    maneuver_isp_s: Float[Array, "n M"]
    propellant_kg: Float[Array, " n"]
    torque_weight: Float[Array, " n"]
    ideal_force: Float[Array, " n"]
    ideal_torque: Float[Array, " n"]

    @property
    def thrusters(self) -> int:
        return self.max_thrust_N.shape[-1]

    @property
    def wheels(self) -> int:
        return self.wheel_inertia_kg_m2.shape[-1]

    @property
    def maneuvers(self) -> int:
        return self.maneuver_t_s.shape[-1]


class FlightSoftware(eqx.Module):
    """The sampled loop and the hardware it commands (``Scenario.flight``; None: continuous control, as before).

    ``period_s``: the control period (None: no ticks, the controller stays continuous; manoeuvres only);
    ``latency_s``: from a tick to its command, 0 <= latency < period; ``modulator`` (one of :data:`MODULATORS`) with
    ``level_on``, ``level_off``; ``num_ticks``: the ticks $t_k = k\\,$``period_s`` $<$ ``duration_s`` (static, fixed
    when the scenario is built, as ``num_outputs``)."""

    hardware: Hardware
    period_s: Float[Array, ""] | None
    latency_s: Float[Array, ""]
    level_on: Float[Array, ""]
    level_off: Float[Array, ""]
    modulator: str = eqx.field(static=True, default="none")
    num_ticks: int = eqx.field(static=True, default=0)

    @property
    def sampled(self) -> bool:
        return self.period_s is not None


def num_ticks(duration_s: float, period_s: float) -> int:
    """The count of ticks $k\\,\\Delta t < T$ (a tick within 1e-9 of a period of T is T's and not counted)."""
    return max(1, int(math.ceil(duration_s / period_s * (1.0 - 1e-12) - 1e-9)))
