r"""What a scenario says of its flight software and hardware: :class:`FlightSoftware` and :class:`Hardware`, read
from ``[control]`` (``period_s``, ``latency_s``, ``modulator``, ``level_on``, ``level_off``) and the followers'
``propellant_kg``, ``[[followers.thrusters]]``, ``[[followers.wheels]]`` and ``[[followers.maneuvers]]``
(``shared/spec/conventions.md``, "Flight software").

The followers' hardware is stacked along the follower axis and padded to the largest count (thrusters $J$, wheels
$W$, manoeuvres $M$): a padding entry has ``present = 0`` (no force, no torque) and a manoeuvre time of $+\infty$.
Quantities a follower does not have are written as the value that makes them vanish: no ``propellant_kg``, an
infinite tank (its mass never runs out); a thruster or manoeuvre without ``isp_s``, an infinite specific impulse
(no mass flow).
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np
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


def read_flight(ctx, control_table: dict | None, given: set, followers_tables: list, followers, duration_s: float,
                has_controller: bool) -> FlightSoftware | None:
    """Build :class:`FlightSoftware` from the ``[control]`` table (after its generic reading; ``given``: the keys the
    file itself gives) and the ``[[followers]]`` tables, or None where the file has none of the flight-software
    keys (then every result is as without them, to the bit).

    Raises:
        ScenarioError: naming the file and the key (a thruster or wheel without ``period_s``, a period without a
            controller, a latency of a period or more, a direction or axis that is not unit, ...).
    """
    from .._scenario import _check_unit, _f64, _finite_number, _positive, _read_table

    c = control_table or {}
    per = [tuple(_read_list(ctx, f"followers[{i}]", ft, key) for key in ("thrusters", "wheels", "maneuvers"))
           for i, ft in enumerate(followers_tables)]
    props = [None if ft.get("propellant_kg") is None else
             _finite_number(ctx, f"followers[{i}].propellant_kg", ft["propellant_kg"])
             for i, ft in enumerate(followers_tables)]
    any_hw = any(len(t) + len(w) + len(m) for t, w, m in per) or any(p is not None for p in props)
    if c.get("period_s") is None and not any_hw:
        for key in ("latency_s", "modulator", "level_on", "level_off"):
            if key in given:
                raise ctx.fail(f"control.{key}", "only used with control.period_s (sampled control)")
        return None
    period = c.get("period_s")
    if period is not None:
        _positive(ctx, "control.period_s", period)
        if not has_controller:
            raise ctx.fail("control.period_s", 'sampled control needs a controller: control.kind = "pd" or '
                                               '"passivity"')
    latency = c.get("latency_s", 0.0)
    _positive(ctx, "control.latency_s", latency, strict=False)
    if period is not None and not latency < period:
        raise ctx.fail("control.latency_s", f"must be < control.period_s = {period!r}, got {latency!r}")
    modulator = c.get("modulator", "none")
    if modulator not in MODULATORS:
        raise ctx.fail("control.modulator", f"unknown modulator {modulator!r} (known: {', '.join(MODULATORS)})")
    l_on, l_off = c.get("level_on", 0.75), c.get("level_off", 0.25)
    if not 0.0 <= l_off <= l_on:
        raise ctx.fail("control.level_off", f"must satisfy 0 <= level_off <= level_on, got level_off = {l_off!r}, "
                                            f"level_on = {l_on!r}")

    n = len(followers_tables)
    J = max(len(p[0]) for p in per)
    W = max(len(p[1]) for p in per)
    M = max(len(p[2]) for p in per)
    a = {k: np.zeros(s) for k, s in (
        ("thruster_position_m", (n, J, 3)), ("thruster_direction", (n, J, 3)), ("max_thrust_N", (n, J)),
        ("isp_s", (n, J)), ("min_on_time_s", (n, J)), ("thruster_present", (n, J)), ("wheel_axis", (n, W, 3)),
        ("wheel_inertia_kg_m2", (n, W)), ("wheel_max_torque_Nm", (n, W)), ("wheel_max_speed_rad_s", (n, W)),
        ("wheel_speed_rad_s", (n, W)), ("wheel_present", (n, W)), ("maneuver_t_s", (n, M)),
        ("maneuver_dv_m_s", (n, M, 3)), ("maneuver_body", (n, M)), ("maneuver_isp_s", (n, M)),
        ("propellant_kg", (n,)), ("torque_weight", (n,)), ("ideal_force", (n,)), ("ideal_torque", (n,)))}
    a["isp_s"][:] = np.inf
    a["maneuver_isp_s"][:] = np.inf
    a["maneuver_t_s"][:] = np.inf
    a["wheel_inertia_kg_m2"][:] = 1.0  # padding: never divided into a torque (present = 0)
    a["wheel_max_speed_rad_s"][:] = 1.0
    mass = np.asarray(followers.mass_kg)
    for i, (thr, whl, man) in enumerate(per):
        pre = f"followers[{i}]"
        if (thr or whl) and period is None:
            raise ctx.fail(f"{pre}.{'thrusters' if thr else 'wheels'}",
                           "thrusters and wheels are commanded at the control ticks: give control.period_s")
        for j, t in enumerate(thr):
            key = f"{pre}.thrusters[{j}]"
            t = _read_table(ctx, key, t, "followers.thrusters")
            for req in ("direction", "max_thrust_N"):
                if t[req] is None:
                    raise ctx.fail(f"{key}.{req}", "missing")
            a["thruster_position_m"][i, j] = t["position_m"]
            a["thruster_direction"][i, j] = _check_unit(ctx, f"{key}.direction", t["direction"], what="direction")
            a["max_thrust_N"][i, j] = _positive(ctx, f"{key}.max_thrust_N", t["max_thrust_N"])
            if t["isp_s"] is not None:
                a["isp_s"][i, j] = _positive(ctx, f"{key}.isp_s", t["isp_s"])
            elif props[i] is not None:
                raise ctx.fail(f"{key}.isp_s", f"missing: {pre}.propellant_kg is given, so each thruster needs its "
                                               "specific impulse")
            a["min_on_time_s"][i, j] = _positive(ctx, f"{key}.min_on_time_s", t["min_on_time_s"], strict=False)
            a["thruster_present"][i, j] = 1.0
        for w, t in enumerate(whl):
            key = f"{pre}.wheels[{w}]"
            t = _read_table(ctx, key, t, "followers.wheels")
            for req in ("axis", "inertia_kg_m2", "max_torque_Nm", "max_speed_rad_s"):
                if t[req] is None:
                    raise ctx.fail(f"{key}.{req}", "missing")
            a["wheel_axis"][i, w] = _check_unit(ctx, f"{key}.axis", t["axis"], what="axis")
            for k in ("inertia_kg_m2", "max_torque_Nm", "max_speed_rad_s"):
                a[f"wheel_{k}"][i, w] = _positive(ctx, f"{key}.{k}", t[k])
            if abs(t["speed_rad_s"]) > t["max_speed_rad_s"]:
                raise ctx.fail(f"{key}.speed_rad_s", f"|speed| must be <= max_speed_rad_s = {t['max_speed_rad_s']!r}, "
                                                     f"got {t['speed_rad_s']!r}")
            a["wheel_speed_rad_s"][i, w] = t["speed_rad_s"]
            a["wheel_present"][i, w] = 1.0
        times = []
        for m, t in enumerate(man):
            key = f"{pre}.maneuvers[{m}]"
            t = _read_table(ctx, key, t, "followers.maneuvers")
            for req in ("t_s", "dv_m_s"):
                if t[req] is None:
                    raise ctx.fail(f"{key}.{req}", "missing")
            _positive(ctx, f"{key}.t_s", t["t_s"], strict=False)
            if not t["t_s"] <= duration_s:
                raise ctx.fail(f"{key}.t_s", f"after the end of the run (simulation.duration_s = {duration_s!r})")
            if t["frame"] not in FRAMES:
                raise ctx.fail(f"{key}.frame", f"unknown frame {t['frame']!r} (known: {', '.join(FRAMES)})")
            isp = t["isp_s"]
            if isp is not None:
                _positive(ctx, f"{key}.isp_s", isp)
            elif thr and a["isp_s"][i, 0] < np.inf:
                isp = float(a["isp_s"][i, 0])  # the follower's first thruster's (conventions.md)
            times.append((t["t_s"], m, t["dv_m_s"], 1.0 if t["frame"] == "body" else 0.0,
                          np.inf if isp is None else isp))
        for slot, (ts, _, dv, body, isp) in enumerate(sorted(times, key=lambda x: (x[0], x[1]))):
            a["maneuver_t_s"][i, slot] = ts
            a["maneuver_dv_m_s"][i, slot] = dv
            a["maneuver_body"][i, slot] = body
            a["maneuver_isp_s"][i, slot] = isp
        if props[i] is None:
            a["propellant_kg"][i] = np.inf
        else:
            p = _positive(ctx, f"{pre}.propellant_kg", props[i], strict=False)
            if not p < mass[i]:
                raise ctx.fail(f"{pre}.propellant_kg", f"must be < {pre}.mass_kg = {mass[i]!r} (the mass includes "
                                                       f"the propellant), got {p!r}")
            a["propellant_kg"][i] = p
        has_thr, has_whl = bool(thr), bool(whl)
        torque_capable = has_thr and np.any(np.abs(np.cross(a["thruster_position_m"][i, : len(thr)],
                                                            a["thruster_direction"][i, : len(thr)])) > 0.0)
        a["torque_weight"][i] = 1.0 if (torque_capable and not has_whl) else 0.0
        a["ideal_force"][i] = 0.0 if has_thr else 1.0
        a["ideal_torque"][i] = 0.0 if (has_whl or torque_capable) else 1.0
    a["fsw_max_thrust_N"], a["fsw_thruster_direction"] = a["max_thrust_N"].copy(), a["thruster_direction"].copy()
    hardware = Hardware(**{k: _f64(v) for k, v in a.items()})
    return FlightSoftware(
        hardware=hardware, period_s=None if period is None else _f64(period), latency_s=_f64(latency),
        level_on=_f64(l_on), level_off=_f64(l_off), modulator=modulator,
        num_ticks=0 if period is None else num_ticks(duration_s, period))


def _read_list(ctx, pre: str, table: dict, key: str) -> list:
    value = table.get(key) if isinstance(table, dict) else None
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ctx.fail(f"{pre}.{key}", f"expected an array of tables ([[followers.{key}]])")
    return value
