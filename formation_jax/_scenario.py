r"""Scenarios: the equinox pytree that every simulation starts from, and its TOML loader.

Data flows one way: scenario file -> :class:`Scenario` -> vector field -> diffrax -> :class:`Trajectory`.
The file format is ``shared/spec/scenario.md``. Every structural and value check happens here, in Python,
before anything is traced, and each error names the file and the key. Floating-point leaves are JAX
arrays (differentiable, vmappable); counts and mode names are static fields.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from importlib import resources
from typing import Any

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float

from ._constants import R_EARTH
from ._flight.config import FRAMES, MODULATORS, FlightSoftware, Hardware, num_ticks
from ._io.oem import parse_epoch as parse_epoch  # the epoch of [orbit] is for CCSDS files
from ._perturbations.atmosphere import ATMOSPHERES


def _f64(x) -> Array:
    """A float64 array from numbers of the file: a transfer, no op-by-op program (``jnp.asarray(x, dtype=...)``
    compiles a conversion, about 0.1 s the first time in a process)."""
    return jax.device_put(np.asarray(x, dtype=np.float64))


ATTITUDE_MODES = ("free", "lvlh")
MODELS = ("relative", "absolute", "relative-eci")
"""``[simulation] model``: seed 002's relative model in LVLH (:mod:`formation_jax._models.relative.dynamics`), the
absolute formation equation of seed 000 (:mod:`formation_jax._models.absolute.engine`), or seed 002's ECI form
(:mod:`formation_jax._models.relative_eci.engine`)."""
DEFAULT_EPOCH = "2000-01-01T12:00:00Z"
"""``[orbit] epoch`` when absent: J2000.0 as a UTC label (conventions.md, "Epoch and inertial states")."""
FORMS = (1, 2, 3, 4)
"""``[simulation] form`` (model "absolute"): seed 000's forms 1 (eq. 17) to 4 (eq. 41)."""


class ScenarioError(ValueError):
    """A scenario file or dictionary that cannot be simulated; the message names the file and key."""


class Orbit(eqx.Module):
    """The leader's osculating orbit at t = 0 (SI units, radians; Keplerian unless ``perturbations.leader``).
    ``epoch``: the UTC instant of t = 0 as written in the file (ISO 8601), for files read by other tools."""

    semi_major_axis_m: Float[Array, ""]
    eccentricity: Float[Array, ""]
    inclination_rad: Float[Array, ""]
    raan_rad: Float[Array, ""]
    arg_perigee_rad: Float[Array, ""]
    true_anomaly_rad: Float[Array, ""]
    epoch: str = eqx.field(static=True, default=DEFAULT_EPOCH)


class Leader(eqx.Module):
    """The leader spacecraft. ``attitude`` is $q_{l,lb}$ and ``angular_velocity_rad_s`` is
    $\\omega^{lb}_{l,lb}$, both at t = 0. ``reference_point_body_m``: the position of the body point o
    relative to the centre of mass, body components ($r_{o/c} = -r_{c/o}$ of seed 000); used by
    ``model = "absolute"`` with forms 3 and 4. ``drag_area_m2``: its drag area, used when
    ``perturbations.leader`` and ``perturbations.drag`` are both on."""

    mass_kg: Float[Array, ""]
    inertia_kg_m2: Float[Array, "3 3"]
    attitude: Float[Array, 4]
    angular_velocity_rad_s: Float[Array, 3]
    reference_point_body_m: Float[Array, 3]
    drag_area_m2: Float[Array, ""]
    attitude_mode: str = eqx.field(static=True, default="free")


class Followers(eqx.Module):
    """All followers, stacked along a leading follower axis of length ``n``.

    ``position_m``, ``velocity_m_s``: $p$ and $\\dot p$ in LVLH; ``attitude``: $q_{lb,fb}$;
    ``angular_velocity_rad_s``: $\\omega^{fb}_{lb,fb}$ (all at t = 0). Open-loop inputs:
    ``constant_force_lvlh_N`` (LVLH components) and ``constant_torque_body_Nm`` (follower body).
    ``reference_point_body_m``: the body point o relative to the centre of mass, body components (as for
    :class:`Leader`).
    """

    mass_kg: Float[Array, " n"]
    inertia_kg_m2: Float[Array, "n 3 3"]
    drag_area_m2: Float[Array, " n"]
    constant_force_lvlh_N: Float[Array, "n 3"]
    constant_torque_body_Nm: Float[Array, "n 3"]
    position_m: Float[Array, "n 3"]
    velocity_m_s: Float[Array, "n 3"]
    attitude: Float[Array, "n 4"]
    angular_velocity_rad_s: Float[Array, "n 3"]
    reference_point_body_m: Float[Array, "n 3"]

    @property
    def count(self) -> int:
        return self.mass_kg.shape[-1]


class Perturbations(eqx.Module):
    """Perturbations on the followers, and on the leader too when ``leader`` is true (default false: the seed's
    Keplerian leader). ``gravity_gradient``: gravity-gradient torque on each follower (and on a "free" leader
    when ``leader``); default off."""

    drag_coefficient: Float[Array, ""]
    j2: bool = eqx.field(static=True, default=True)
    drag: bool = eqx.field(static=True, default=True)
    atmosphere: str = eqx.field(static=True, default="exponential")
    gravity_gradient: bool = eqx.field(static=True, default=False)
    leader: bool = eqx.field(static=True, default=False)

    @property
    def perturbs_leader(self) -> bool:
        """Whether the leader's orbit is perturbed: ``leader`` with at least one perturbation on (with all off,
        ``leader = true`` is the Keplerian case exactly, conventions.md, and takes its closed-form path)."""
        return self.leader and (self.j2 or self.drag or self.gravity_gradient)


class Simulation(eqx.Module):
    """Horizon, output grid and tolerances. Outputs at $0, \\Delta t, 2\\Delta t, \\dots \\le$ duration;
    their count ``num_outputs`` is static (fixed when the scenario is built). ``model`` (one of
    :data:`MODELS`) and ``form`` (one of :data:`FORMS`, for ``model = "absolute"``) pick the equations."""

    duration_s: Float[Array, ""]
    output_step_s: Float[Array, ""]
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-10)
    num_outputs: int = eqx.field(static=True, default=0)
    max_steps: int = eqx.field(static=True, default=200_000)
    model: str = eqx.field(static=True, default="relative")
    form: int = eqx.field(static=True, default=1)


class Tuning(eqx.Module):
    """Gain-tuning setup and the weights of the tracking cost J (``[tuning]``)."""

    learning_rate: Float[Array, ""]
    horizon_s: Float[Array, ""]
    weight_position: Float[Array, ""]
    weight_attitude: Float[Array, ""]
    weight_control: Float[Array, ""]
    steps: int = eqx.field(static=True, default=100)
    samples: int = eqx.field(static=True, default=16)

    @classmethod
    def default(cls) -> Tuning:
        d = {k: v for k, (_, v) in SCHEMA["tuning"].items()}
        return cls(learning_rate=_f64(d["learning_rate"]), horizon_s=_f64(d["horizon_s"]),
                   weight_position=_f64(d["weight_position"]), weight_attitude=_f64(d["weight_attitude"]),
                   weight_control=_f64(d["weight_control"]), steps=d["steps"], samples=d["samples"])


SEED_MAX = 2**63
"""Monte Carlo seeds are integers in ``[0, SEED_MAX)``."""


class Dispersion(eqx.Module):
    """1-sigma dispersions of ``[montecarlo.dispersion]`` (zero: not dispersed); how they are drawn:
    :mod:`formation_jax._campaigns.dispersion`."""

    position_m: Float[Array, 3]
    velocity_m_s: Float[Array, 3]
    attitude_rad: Float[Array, ""]
    angular_velocity_rad_s: Float[Array, ""]
    drag_coefficient: Float[Array, ""]
    mass_fraction: Float[Array, ""]
    inertia_fraction: Float[Array, ""]
    leader_drag_area_fraction: Float[Array, ""]
    thrust_fraction: Float[Array, ""]
    thrust_direction_rad: Float[Array, ""]
    maneuver_fraction: Float[Array, ""]
    maneuver_pointing_rad: Float[Array, ""]


FLIGHT_DISPERSIONS = {  # a Dispersion field -> what it needs of Scenario.flight.hardware, to disperse anything
    "thrust_fraction": "thrusters",
    "thrust_direction_rad": "thrusters",
    "maneuver_fraction": "maneuvers",
    "maneuver_pointing_rad": "maneuvers",
}


def unused_dispersion(flight, dispersion: Dispersion) -> tuple[str, str] | None:
    """``(key, why)`` for a flight-hardware dispersion (:data:`FLIGHT_DISPERSIONS`) above zero where none of the
    followers has that hardware (``flight``: ``Scenario.flight``, or None), else None: the scenario loader's error
    and :func:`formation_jax.monte_carlo`'s."""
    for key, what in FLIGHT_DISPERSIONS.items():
        if np.any(np.asarray(getattr(dispersion, key)) > 0.0) and (flight is None or
                                                                  getattr(flight.hardware, what) == 0):
            return (f"montecarlo.dispersion.{key}",
                    f"disperses the followers' {what}, but none has [[followers.{what}]]")
    return None


class MonteCarlo(eqx.Module):
    """The ``[montecarlo]`` section: sample count and seed (static), keep-out radius, dispersions."""

    dispersion: Dispersion
    keep_out_radius_m: Float[Array, ""] | None = None
    samples: int = eqx.field(static=True, default=1000)
    seed: int = eqx.field(static=True, default=0)


class Scenario(eqx.Module):
    """A whole formation problem: one leader, its followers, perturbations and the simulation setup.

    Optional sections: ``control`` (a controller Module from :mod:`formation_jax._control`, or None),
    ``tuning`` (:class:`Tuning` or None), ``montecarlo`` (dispersions, or None) and ``flight``
    (:class:`formation_jax._flight.FlightSoftware`: sampled control and the followers' hardware, or None:
    continuous control).
    """

    orbit: Orbit
    leader: Leader
    followers: Followers
    perturbations: Perturbations
    simulation: Simulation
    control: Any = None
    tuning: Tuning | None = None
    montecarlo: MonteCarlo | None = None
    flight: Any = None


# ----------------------------------------------------------------------------------------------
# The file schema: every key, its default and its kind. Unknown keys are rejected.

_Q_ID = [1.0, 0.0, 0.0, 0.0]
_J_SEED = [[0.06, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.0, 0.003]]

SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    "orbit": {
        "perigee_altitude_km": ("number", None),
        "semi_major_axis_km": ("number", None),
        "eccentricity": ("number", 0.2),
        "inclination_deg": ("number", 10.0),
        "raan_deg": ("number", 0.0),
        "arg_perigee_deg": ("number", 0.0),
        "true_anomaly_deg": ("number", 0.0),
        "epoch": ("string", DEFAULT_EPOCH),
    },
    "leader": {
        "mass_kg": ("number", 100.0),
        "inertia_kg_m2": ("matrix3", _J_SEED),
        "attitude": ("vector4", _Q_ID),
        "angular_velocity_rad_s": ("vector3", [0.0, 0.0, 0.0]),
        "attitude_mode": ("string", "free"),
        "reference_point_body_m": ("vector3", [0.0, 0.0, 0.0]),
        "drag_area_m2": ("number", 1.0),
    },
    "followers": {
        "mass_kg": ("number", 100.0),
        "inertia_kg_m2": ("matrix3", _J_SEED),
        "drag_area_m2": ("number", 1.0),
        "constant_force_lvlh_N": ("vector3", [0.0, 0.0, 0.0]),
        "constant_torque_body_Nm": ("vector3", [0.0, 0.0, 0.0]),
        "reference_point_body_m": ("vector3", [0.0, 0.0, 0.0]),
        "initial": ("table", None),
        "propellant_kg": ("number", None),
        "thrusters": ("tables", None),
        "wheels": ("tables", None),
        "maneuvers": ("tables", None),
    },
    "followers.thrusters": {
        "position_m": ("vector3", [0.0, 0.0, 0.0]),
        "direction": ("vector3", None),
        "max_thrust_N": ("number", None),
        "isp_s": ("number", None),
        "min_on_time_s": ("number", 0.0),
    },
    "followers.wheels": {
        "axis": ("vector3", None),
        "inertia_kg_m2": ("number", None),
        "max_torque_Nm": ("number", None),
        "max_speed_rad_s": ("number", None),
        "speed_rad_s": ("number", 0.0),
    },
    "followers.maneuvers": {
        "t_s": ("number", None),
        "dv_m_s": ("vector3", None),
        "frame": ("string", "lvlh"),
        "isp_s": ("number", None),
    },
    "followers.initial": {
        "position_m": ("vector3", [0.0, -10.0, 0.0]),
        "velocity_m_s": ("vector3", [0.0, 0.0, 0.0]),
        "roe_m": ("vector6", None),
        "attitude": ("vector4", _Q_ID),
        "angular_velocity_rad_s": ("vector3", [0.0, 0.0, 0.0]),
    },
    "perturbations": {
        "j2": ("bool", True),
        "drag": ("bool", True),
        "drag_coefficient": ("number", 2.2),
        "atmosphere": ("string", "exponential"),
        "gravity_gradient": ("bool", False),
        "leader": ("bool", False),
    },
    "control": {
        "kind": ("string", "none"),
        "position_m": ("vector3", [100.0, 70.0, 50.0]),
        "velocity_m_s": ("vector3", [0.0, 0.0, 0.0]),
        "attitude": ("vector4", [0.0, 1.0, 0.0, 0.0]),
        "kp": ("vector6", None),
        "kd": ("vector6", None),
        "max_force_N": ("number", None),
        "max_torque_Nm": ("number", None),
        # flight software (_flight_software, formation_jax._flight.config): sampled control, the modulator
        "period_s": ("number", None),
        "latency_s": ("number", 0.0),
        "modulator": ("string", "none"),
        "level_on": ("number", 0.75),
        "level_off": ("number", 0.25),
    },
    "tuning": {
        "steps": ("integer", 100),
        "learning_rate": ("number", 0.05),
        "horizon_s": ("number", 3000.0),
        "weight_position": ("number", 1.0),
        "weight_attitude": ("number", 1.0),
        "weight_control": ("number", 1e-3),
        "samples": ("integer", 16),
    },
    # [montecarlo] (read by _read_montecarlo, drawn by formation_jax._campaigns.dispersion): sample count, seed,
    # keep-out radius and 1-sigma dispersions
    "montecarlo": {
        "samples": ("integer", 1000),
        "seed": ("integer", 0),
        "keep_out_radius_m": ("number", None),
        "dispersion": ("table", None),
    },
    "montecarlo.dispersion": {
        "position_m": ("vector3", [0.0, 0.0, 0.0]),
        "velocity_m_s": ("vector3", [0.0, 0.0, 0.0]),
        "attitude_rad": ("number", 0.0),
        "angular_velocity_rad_s": ("number", 0.0),
        "drag_coefficient": ("number", 0.0),
        "mass_fraction": ("number", 0.0),
        "inertia_fraction": ("number", 0.0),
        "leader_drag_area_fraction": ("number", 0.0),
        "thrust_fraction": ("number", 0.0),
        "thrust_direction_rad": ("number", 0.0),
        "maneuver_fraction": ("number", 0.0),
        "maneuver_pointing_rad": ("number", 0.0),
    },
    "simulation": {
        "duration_s": ("number", 7500.0),
        "output_step_s": ("number", 60.0),
        "rtol": ("number", 1e-10),
        "atol": ("number", 1e-10),
        "max_steps": ("integer", 200_000),
        "model": ("string", "relative"),
        "form": ("integer", 1),
    },
}
TOP_LEVEL = ("orbit", "leader", "followers", "perturbations", "simulation", "control", "tuning", "montecarlo")
"""Every top-level table of a scenario file: one static list (each read below, each key in :data:`SCHEMA`)."""

SEED_SCENARIO = "seed_scenario.toml"


INT_MIN, INT_MAX = -(2**63), 2**63 - 1
"""Integer values in a file must fit in int64 (they become static sizes, seeds and step limits)."""


class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: {msg}")


def _show(x: Any, limit: int = 80) -> str:
    """``repr(x)`` for an error message: one line, at most ``limit`` characters, never raising (Python refuses
    to print integers of more than 4300 digits, which TOML's hexadecimal integers can reach)."""
    try:
        s = repr(x)
    except ValueError:
        s = f"<an integer of {x.bit_length()} bits>" if isinstance(x, int) else f"<a {type(x).__name__}>"
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _key(k: Any) -> str:
    """A key as the file spells it: bare keys as they are, any other quoted (one line, escapes shown)."""
    k = str(k)
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _finite_number(ctx: _Ctx, key: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ctx.fail(key, f"expected a number, got {_show(x)}")
    try:
        x = float(x)
    except OverflowError:  # an integer beyond float64's range
        raise ctx.fail(key, f"too large for a float64 number, got {_show(x)}") from None
    if not math.isfinite(x):
        raise ctx.fail(key, f"must be finite, got {x!r}")
    return x


def _vector(ctx: _Ctx, key: str, x: Any, n: int) -> list[float]:
    if not isinstance(x, list):
        raise ctx.fail(key, f"expected a list of {n} numbers, got {_show(x)}")
    if len(x) != n:
        raise ctx.fail(key, f"expected {n} numbers, got {len(x)}")
    return [_finite_number(ctx, f"{key}[{i}]", xi) for i, xi in enumerate(x)]


def _convert(ctx: _Ctx, key: str, kind: str, x: Any):
    if kind == "number":
        return _finite_number(ctx, key, x)
    if kind == "integer":
        if isinstance(x, bool) or not isinstance(x, int):
            raise ctx.fail(key, f"expected an integer, got {_show(x)}")
        if not INT_MIN <= x <= INT_MAX:
            raise ctx.fail(key, f"integer out of the int64 range [-2**63, 2**63), got {_show(x)}")
        return x
    if kind == "vector3":
        return _vector(ctx, key, x, 3)
    if kind == "vector4":
        return _vector(ctx, key, x, 4)
    if kind == "vector6":
        return _vector(ctx, key, x, 6)
    if kind == "matrix3":
        if not isinstance(x, list) or len(x) != 3:
            raise ctx.fail(key, f"expected a 3 x 3 matrix (3 rows of 3 numbers), got {_show(x)}")
        return [_vector(ctx, f"{key}[{i}]", row, 3) for i, row in enumerate(x)]
    if kind == "bool":
        if not isinstance(x, bool):
            raise ctx.fail(key, f"expected true or false, got {_show(x)}")
        return x
    if kind == "string":
        if not isinstance(x, str):
            raise ctx.fail(key, f"expected a string, got {_show(x)}")
        return x
    if kind == "table":
        if not isinstance(x, dict):
            raise ctx.fail(key, f"expected a table, got {_show(x)}")
        return x
    if kind == "tables":
        if not isinstance(x, list) or not all(isinstance(t, dict) for t in x):
            raise ctx.fail(key, f"expected an array of tables ([[{key.split('[')[0]}.{key.rsplit('.', 1)[-1]}]]), "
                                f"got {_show(x)}")
        return x
    raise AssertionError(kind)


def _read_table(ctx: _Ctx, prefix: str, table: Any, schema_key: str) -> dict[str, Any]:
    """Apply defaults, reject unknown keys, convert and type-check every value."""
    if not isinstance(table, dict):
        raise ctx.fail(prefix, f"expected a table, got {_show(table)}")
    schema = SCHEMA[schema_key]
    unknown = [k for k in table if k not in schema]
    if unknown:
        raise ctx.fail(
            f"{prefix}.{_key(unknown[0])}",
            f"unknown key (known keys in [{prefix.split('[')[0]}]: {', '.join(schema)})",
        )
    out = {}
    for k, (kind, default) in schema.items():
        if k in table:
            out[k] = _convert(ctx, f"{prefix}.{k}", kind, table[k])
        else:
            out[k] = default
    return out


def _check_inertia(ctx: _Ctx, key: str, J: list[list[float]]) -> np.ndarray:
    J = np.asarray(J, dtype=np.float64)
    scale = float(np.max(np.abs(J)))
    with np.errstate(over="ignore", invalid="ignore"):  # entries near 1e308: work with J / scale
        if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(scale, 1e-300)):
            raise ctx.fail(key, "inertia matrix is not symmetric")
        eig_scaled = np.linalg.eigvalsh(J / scale) if scale > 0.0 else np.zeros(3)
        eig = eig_scaled * scale
    if eig_scaled[0] <= 0.0:
        raise ctx.fail(key, f"inertia matrix is not positive definite (eigenvalues {eig.tolist()})")
    j1, j2, j3 = eig_scaled
    if j1 + j2 < j3 * (1.0 - 1e-12):
        raise ctx.fail(
            key,
            "principal moments break the triangle inequality (J1 + J2 >= J3 and permutations): "
            f"{eig.tolist()}",
        )
    if not (np.all(np.isfinite(eig)) and math.isfinite(1.0 / float(eig[0]))):  # the model uses J and its inverse
        raise ctx.fail(key, f"principal moments {eig.tolist()} overflow float64 in J or its inverse")
    return J


def _check_unit(ctx: _Ctx, key: str, q: list[float], what: str = "attitude quaternion") -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    norm = math.hypot(*q)  # no overflow for entries near 1e308
    if abs(norm - 1.0) > 1e-6:
        raise ctx.fail(key, f"{what} is not unit (norm {norm:.9g}; |norm - 1| > 1e-6)")
    return q / norm


def _positive(ctx: _Ctx, key: str, x: float, *, strict: bool = True) -> float:
    if strict and not x > 0.0:
        raise ctx.fail(key, f"must be > 0, got {x!r}")
    if not strict and x < 0.0:
        raise ctx.fail(key, f"must be >= 0, got {x!r}")
    return x


def _mass(ctx: _Ctx, key: str, m: float) -> float:
    """A mass: > 0, and 1 / m finite (the dynamics divide by it)."""
    _positive(ctx, key, m)
    if not math.isfinite(1.0 / m):
        raise ctx.fail(key, f"too small: 1 / mass overflows float64, got {m!r}")
    return m


MAX_OUTPUTS = 10_000_000
"""The most output times a scenario may ask for (``simulation.duration_s / simulation.output_step_s``)."""


def _check_epoch(ctx: _Ctx, text: str) -> str:
    try:
        parse_epoch(text)
    except ValueError:
        raise ctx.fail("orbit.epoch", f"expected a UTC date and time in ISO 8601 such as "
                                      f"\"2026-06-01T00:00:00Z\", got {_show(text)}") from None
    return text


def num_outputs(duration_s: float, output_step_s: float) -> int:
    """Number of output times $0, \\Delta t, \\dots \\le T$ (a step that lands on T within 1e-9 counts)."""
    return int(math.floor(duration_s / output_step_s * (1.0 + 1e-12) + 1e-9)) + 1


def scenario_from_dict(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario file (a dict as ``tomllib`` gives) and build the :class:`Scenario`.

    Raises:
        ScenarioError: naming ``source`` and the offending key.
    """
    ctx = _Ctx(source)
    if not isinstance(data, dict):
        raise ctx.fail("<top>", "expected a table")
    known = set(TOP_LEVEL)
    for k in data:
        if k not in known:
            raise ctx.fail(_key(k), f"unknown section (known sections: {', '.join(sorted(known))})")

    # ---- orbit
    o = _read_table(ctx, "orbit", data.get("orbit", {}), "orbit")
    e = o["eccentricity"]
    if not 0.0 <= e < 1.0:
        raise ctx.fail("orbit.eccentricity", f"must satisfy 0 <= e < 1, got {e!r}")
    if o["perigee_altitude_km"] is not None and o["semi_major_axis_km"] is not None:
        raise ctx.fail("orbit", "give exactly one of perigee_altitude_km and semi_major_axis_km")
    if o["semi_major_axis_km"] is not None:
        a = o["semi_major_axis_km"] * 1e3
        if not a > 0.0:
            raise ctx.fail("orbit.semi_major_axis_km", f"must be > 0, got {o['semi_major_axis_km']!r}")
        rp = a * (1.0 - e)
        perigee_key = "orbit.semi_major_axis_km"
    else:
        hp = 250.0 if o["perigee_altitude_km"] is None else o["perigee_altitude_km"]
        rp = R_EARTH + hp * 1e3
        a = rp / (1.0 - e)
        perigee_key = "orbit.perigee_altitude_km"
    if not rp > R_EARTH:
        via_e = "" if o["semi_major_axis_km"] is None else f" = a (1 - e) - R_E with orbit.eccentricity = {e!r}"
        raise ctx.fail(
            perigee_key,
            f"perigee is below the Earth's surface (perigee altitude {(rp - R_EARTH) / 1e3:.3f} km{via_e})",
        )
    if not math.isfinite(a * (1.0 + e)):
        raise ctx.fail(perigee_key, f"too large: the orbit's apogee radius overflows float64 (a = {a:.6g} m)")
    deg = math.pi / 180.0
    orbit = Orbit(
        semi_major_axis_m=_f64(a),
        eccentricity=_f64(e),
        inclination_rad=_f64(o["inclination_deg"] * deg),
        raan_rad=_f64(o["raan_deg"] * deg),
        arg_perigee_rad=_f64(o["arg_perigee_deg"] * deg),
        true_anomaly_rad=_f64(o["true_anomaly_deg"] * deg),
        epoch=_check_epoch(ctx, o["epoch"]),
    )

    # ---- leader
    lt = _read_table(ctx, "leader", data.get("leader", {}), "leader")
    mode = lt["attitude_mode"]
    if mode not in ATTITUDE_MODES:
        raise ctx.fail("leader.attitude_mode", f"unknown mode {_show(mode)} (known: {', '.join(ATTITUDE_MODES)})")
    if mode == "lvlh" and any(w != 0.0 for w in lt["angular_velocity_rad_s"]):
        raise ctx.fail(
            "leader.angular_velocity_rad_s",
            'must be zero with attitude_mode = "lvlh" (the leader is held fixed relative to LVLH)',
        )
    leader = Leader(
        mass_kg=_f64(_mass(ctx, "leader.mass_kg", lt["mass_kg"])),
        inertia_kg_m2=_f64(_check_inertia(ctx, "leader.inertia_kg_m2", lt["inertia_kg_m2"])),
        attitude=_f64(_check_unit(ctx, "leader.attitude", lt["attitude"])),
        angular_velocity_rad_s=_f64(lt["angular_velocity_rad_s"]),
        reference_point_body_m=_f64(lt["reference_point_body_m"]),
        drag_area_m2=_f64(_positive(ctx, "leader.drag_area_m2", lt["drag_area_m2"], strict=False)),
        attitude_mode=mode,
    )

    # ---- perturbations
    pt = _read_table(ctx, "perturbations", data.get("perturbations", {}), "perturbations")
    if pt["atmosphere"] not in ATMOSPHERES:
        raise ctx.fail(
            "perturbations.atmosphere",
            f"unknown atmosphere {_show(pt['atmosphere'])} (known: {', '.join(ATMOSPHERES)})",
        )
    perturbations = Perturbations(
        drag_coefficient=_f64(
            _positive(ctx, "perturbations.drag_coefficient", pt["drag_coefficient"], strict=False)),
        j2=pt["j2"],
        drag=pt["drag"],
        atmosphere=pt["atmosphere"],
        gravity_gradient=pt["gravity_gradient"],
        leader=pt["leader"],
    )
    cd, area, m = pt["drag_coefficient"], lt["drag_area_m2"], lt["mass_kg"]
    if pt["leader"] and not math.isfinite(cd * area / m):
        raise ctx.fail("leader.drag_area_m2", f"too large: the leader's ballistic coefficient "
                       f"perturbations.drag_coefficient * leader.drag_area_m2 / leader.mass_kg = {cd!r} * {area!r} / "
                       f"{m!r} overflows float64")

    # ---- followers
    r_l0 = a * (1.0 - e**2) / (1.0 + e * math.cos(o["true_anomaly_deg"] * deg))  # leader radius at t = 0
    fl = data.get("followers")
    if fl is None or (isinstance(fl, list) and len(fl) == 0):
        raise ctx.fail("followers", "at least one [[followers]] table is required")
    if not isinstance(fl, list):
        raise ctx.fail("followers", "expected an array of tables ([[followers]])")
    cols: dict[str, list] = {k: [] for k in Followers.__dataclass_fields__}
    for i, ft in enumerate(fl):
        pre = f"followers[{i}]"
        f = _read_table(ctx, pre, ft, "followers")
        raw_init = f["initial"] or {}
        init = _read_table(ctx, f"{pre}.initial", raw_init, "followers.initial")
        cols["mass_kg"].append(_mass(ctx, f"{pre}.mass_kg", f["mass_kg"]))
        cols["inertia_kg_m2"].append(_check_inertia(ctx, f"{pre}.inertia_kg_m2", f["inertia_kg_m2"]))
        cols["drag_area_m2"].append(
            _positive(ctx, f"{pre}.drag_area_m2", f["drag_area_m2"], strict=False))
        cols["constant_force_lvlh_N"].append(f["constant_force_lvlh_N"])
        cols["constant_torque_body_Nm"].append(f["constant_torque_body_Nm"])
        position_key = f"{pre}.initial.position_m"
        if init["roe_m"] is not None:  # the alternative form: ROE -> relative state at t = 0
            position_key = f"{pre}.initial.roe_m"
            given = [k for k in ("position_m", "velocity_m_s") if k in raw_init]
            if given:
                raise ctx.fail(position_key, f"give either roe_m or position_m and velocity_m_s, not both "
                                             f"({pre}.initial.{given[0]} is given too)")
            init["position_m"], init["velocity_m_s"] = _relative_state_from_roe_m(
                ctx, position_key, init["roe_m"], orbit, leader, perturbations)
        x, y, z = init["position_m"]
        r_f = math.hypot(r_l0 + x, y, z)  # |r_f| at t = 0: LVLH x is radial from the leader at r_l0
        if not r_f > R_EARTH:
            raise ctx.fail(
                position_key,
                f"puts the follower below the Earth's surface at t = 0: |r_f| = {r_f / 1e3:.3f} km < R_E = "
                f"{R_EARTH / 1e3:.3f} km (the leader is at radius {r_l0 / 1e3:.3f} km, LVLH x points up)",
            )
        cols["position_m"].append(init["position_m"])
        cols["velocity_m_s"].append(init["velocity_m_s"])
        cols["attitude"].append(_check_unit(ctx, f"{pre}.initial.attitude", init["attitude"]))
        cols["angular_velocity_rad_s"].append(init["angular_velocity_rad_s"])
        cols["reference_point_body_m"].append(f["reference_point_body_m"])
    followers = Followers(**{k: _f64(np.asarray(v, dtype=np.float64)) for k, v in cols.items()})

    for i in range(followers.count):  # the ballistic coefficient C_d A / m of the drag model must be finite
        cd, area, m = pt["drag_coefficient"], cols["drag_area_m2"][i], cols["mass_kg"][i]
        if not math.isfinite(cd * area / m):
            raise ctx.fail(
                f"followers[{i}].drag_area_m2",
                f"too large: the ballistic coefficient perturbations.drag_coefficient * followers[{i}].drag_area_m2 "
                f"/ followers[{i}].mass_kg = {cd!r} * {area!r} / {m!r} overflows float64",
            )

    # ---- simulation
    st = _read_table(ctx, "simulation", data.get("simulation", {}), "simulation")
    T = _positive(ctx, "simulation.duration_s", st["duration_s"])
    dt = _positive(ctx, "simulation.output_step_s", st["output_step_s"])
    rtol = _positive(ctx, "simulation.rtol", st["rtol"])
    atol = _positive(ctx, "simulation.atol", st["atol"])
    if st["max_steps"] <= 0:
        raise ctx.fail("simulation.max_steps", f"must be > 0, got {st['max_steps']!r}")
    if st["model"] not in MODELS:
        raise ctx.fail("simulation.model", f"unknown model {_show(st['model'])} (known: {', '.join(MODELS)})")
    if st["form"] not in FORMS:
        raise ctx.fail("simulation.form", f"must be one of 1, 2, 3, 4, got {st['form']!r}")
    if st["model"] != "absolute" and "form" in data.get("simulation", {}):
        raise ctx.fail("simulation.form", f'only used with model = "absolute" (model is {st["model"]!r})')
    ratio = T / dt
    if not ratio < MAX_OUTPUTS:
        raise ctx.fail(
            "simulation.output_step_s",
            f"gives {ratio:.4g} output times over simulation.duration_s = {T!r} (at most {MAX_OUTPUTS}); "
            "use a larger step",
        )
    n_out = num_outputs(T, dt)
    simulation = Simulation(
        duration_s=_f64(T), output_step_s=_f64(dt), rtol=rtol, atol=atol, num_outputs=n_out,
        max_steps=st["max_steps"], model=st["model"], form=st["form"],
    )
    control = _read_control(ctx, data) if "control" in data else None
    flight = _read_flight(ctx, data, fl, followers, T, control is not None)
    tuning = _read_tuning(ctx, data["tuning"]) if "tuning" in data else None
    if tuning is not None and control is None:
        raise ctx.fail("tuning", 'a [tuning] section needs a [control] section with control.kind = "pd" or '
                                 '"passivity" (the default kind is "none")')
    montecarlo = _read_montecarlo(ctx, data["montecarlo"], flight) if "montecarlo" in data else None
    return Scenario(orbit, leader, followers, perturbations, simulation, control=control, tuning=tuning,
                    montecarlo=montecarlo, flight=flight)


def _read_flight(ctx: _Ctx, data: dict, followers_tables: list, followers: Followers, duration_s: float,
                 has_controller: bool) -> FlightSoftware | None:
    """``Scenario.flight`` (:func:`_flight_software`), or None without its keys."""
    raw = data.get("control")
    c = _read_table(ctx, "control", raw, "control") if raw is not None else None
    return _flight_software(ctx, c, set(raw or ()), followers_tables, followers, duration_s, has_controller)


def _flight_software(ctx: _Ctx, control_table: dict | None, given: set, followers_tables: list,
                     followers: Followers, duration_s: float, has_controller: bool) -> FlightSoftware | None:
    """Build :class:`FlightSoftware` from the ``[control]`` table (after its generic reading; ``given``: the keys the
    file itself gives) and the ``[[followers]]`` tables, or None where the file has none of the flight-software
    keys (then every result is as without them, to the bit).

    Raises:
        ScenarioError: naming the file and the key (a thruster or wheel without ``period_s``, a period without a
            controller, a latency of a period or more, a direction or axis that is not unit, ...).
    """
    c = control_table or {}
    # the followers' tables as the file gives them, their kinds already checked (_read_table of each [[followers]])
    per = [tuple(ft.get(key) or [] for key in ("thrusters", "wheels", "maneuvers")) for ft in followers_tables]
    props = [None if ft.get("propellant_kg") is None else float(ft["propellant_kg"]) for ft in followers_tables]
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
            _require(ctx, key, t, ("direction", "max_thrust_N"))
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
            _require(ctx, key, t, ("axis", "inertia_kg_m2", "max_torque_Nm", "max_speed_rad_s"))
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
            _require(ctx, key, t, ("t_s", "dv_m_s"))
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


def _require(ctx: _Ctx, key: str, table: dict, names: tuple[str, ...]) -> None:
    """Refuse a table of the file (read by :func:`_read_table`) without one of the keys ``names``."""
    for name in names:
        if table[name] is None:
            raise ctx.fail(f"{key}.{name}", "missing")



def _read_montecarlo(ctx: _Ctx, table, flight=None) -> MonteCarlo:
    """Build :class:`MonteCarlo` from the ``[montecarlo]`` table (``flight``: the scenario's flight software, or
    None).

    Raises:
        ScenarioError: an unknown key, a wrong type, ``samples < 1``, a seed outside ``[0, 2**63)``, a negative
            sigma or keep-out radius, a thruster or manoeuvre dispersion above zero where no follower has one; the
            message names the file and the key.
    """
    m = _read_table(ctx, "montecarlo", table, "montecarlo")
    if m["samples"] < 1:
        raise ctx.fail("montecarlo.samples", f"must be >= 1, got {m['samples']}")
    if not 0 <= m["seed"] < SEED_MAX:
        raise ctx.fail("montecarlo.seed", f"must be an integer in [0, 2**63), got {m['seed']}")
    keep_out = m["keep_out_radius_m"]
    if keep_out is not None:
        keep_out = _positive(ctx, "montecarlo.keep_out_radius_m", keep_out, strict=False)
    dt = _read_table(ctx, "montecarlo.dispersion", m["dispersion"] or {}, "montecarlo.dispersion")
    for key, value in dt.items():
        for i, x in enumerate(value if isinstance(value, list) else [value]):
            name = f"montecarlo.dispersion.{key}" + (f"[{i}]" if isinstance(value, list) else "")
            _positive(ctx, name, x, strict=False)
    dispersion = Dispersion(**{k: _f64(v) for k, v in dt.items()})
    unused = unused_dispersion(flight, dispersion)
    if unused is not None:
        raise ctx.fail(*unused)
    return MonteCarlo(dispersion=dispersion, keep_out_radius_m=None if keep_out is None else _f64(keep_out),
                      samples=m["samples"], seed=m["seed"])


def _relative_state_from_roe_m(ctx: _Ctx, key: str, roe_m: list[float], orbit: Orbit, leader: Leader,
                               perturbations: Perturbations) -> tuple[list[float], list[float]]:
    """``followers.initial.roe_m`` as the relative state at t = 0 (:func:`formation_jax._orbit.roe.
    initial_relative_state`: the leader's ECI state from ``[orbit]``, its osculating frame rate when perturbed),
    after checking that the ROE give an elliptic follower orbit."""
    from ._orbit.roe import initial_relative_state

    _require_x64()  # the conversion differences numbers of order |r_l|: it needs float64
    a, e = float(orbit.semi_major_axis_m), float(orbit.eccentricity)
    w, inc = float(orbit.arg_perigee_rad), float(orbit.inclination_rad)
    da, _, dex, dey, _, diy = (c / a for c in roe_m)
    if not 1.0 + da > 0.0:
        raise ctx.fail(key, f"gives the follower a semi-major axis a (1 + da) <= 0 (a da = {roe_m[0]!r} m, "
                            f"a = {a:.6g} m)")
    e_f = math.hypot(e * math.cos(w) + dex, e * math.sin(w) + dey)
    if not e_f < 1.0:
        raise ctx.fail(key, f"gives the follower an eccentricity {e_f:.6g} >= 1 (the ROE need elliptic orbits)")
    if math.sin(inc) == 0.0 and diy != 0.0:
        raise ctx.fail(key, "a diy must be 0 for an equatorial leader (orbit.inclination_deg = 0: the node is "
                            "undefined)")
    p, v = initial_relative_state(orbit, leader, perturbations, _f64(roe_m))
    p, v = np.asarray(p).tolist(), np.asarray(v).tolist()
    if not all(math.isfinite(c) for c in p + v):
        raise ctx.fail(key, f"gives a non-finite relative state at t = 0 (position {p}, velocity {v})")
    return p, v


def _read_control(ctx: _Ctx, data: dict):
    from ._control import CONTROLLERS

    c = _read_table(ctx, "control", data["control"], "control")
    kind = c["kind"]
    if kind == "none":
        return None
    if kind not in CONTROLLERS:
        raise ctx.fail("control.kind", f"unknown controller {_show(kind)} (known: none, {', '.join(CONTROLLERS)})")
    gains = {}
    for key in ("kp", "kd"):
        if c[key] is None:
            raise ctx.fail(f"control.{key}", "missing: 6 gains (translation x, y, z then rotation x, y, z)")
        if any(g <= 0.0 for g in c[key]):
            raise ctx.fail(f"control.{key}", f"gains must be > 0, got {c[key]}")
        gains[key] = _f64(c[key])
    limits = {}
    for key in ("max_force_N", "max_torque_Nm"):
        limits[key] = None if c[key] is None else _f64(_positive(ctx, f"control.{key}", c[key]))
    return CONTROLLERS[kind](
        position_m=_f64(c["position_m"]), velocity_m_s=_f64(c["velocity_m_s"]),
        attitude=_f64(_check_unit(ctx, "control.attitude", c["attitude"])), **gains, **limits)


def _read_tuning(ctx: _Ctx, table) -> Tuning:
    t = _read_table(ctx, "tuning", table, "tuning")
    for key in ("steps", "samples"):
        if t[key] < (0 if key == "steps" else 1):
            raise ctx.fail(f"tuning.{key}", f"must be >= {0 if key == 'steps' else 1}, got {t[key]}")
    for key in ("weight_position", "weight_attitude", "weight_control"):
        _positive(ctx, f"tuning.{key}", t[key], strict=False)
    _positive(ctx, "tuning.learning_rate", t["learning_rate"])
    _positive(ctx, "tuning.horizon_s", t["horizon_s"])
    return Tuning(learning_rate=_f64(t["learning_rate"]), horizon_s=_f64(t["horizon_s"]),
                  weight_position=_f64(t["weight_position"]), weight_attitude=_f64(t["weight_attitude"]),
                  weight_control=_f64(t["weight_control"]), steps=t["steps"], samples=t["samples"])


def _require_x64() -> None:
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "formation_jax needs float64 and JAX is in its default float32 mode. Enable it before "
            "creating arrays: `jax.config.update('jax_enable_x64', True)` (or set the environment "
            "variable JAX_ENABLE_X64=1). The `formation-jax` command does this itself."
        )


def load_scenario(path: str | os.PathLike | None = None) -> Scenario:
    """Read and validate a scenario TOML file (``shared/spec/scenario.md``).

    Args:
        path: the file; ``None`` loads the built-in seed scenario (seed 002 Sec. 4).

    Returns:
        The :class:`Scenario` pytree, floating-point leaves as float64 JAX arrays.

    Raises:
        ScenarioError: the file is missing, not valid TOML (with its line), or breaks the schema
            (with the key).
        RuntimeError: JAX is not in float64 mode.
    """
    _require_x64()
    if path is None:
        text = resources.files("formation_jax").joinpath("data", SEED_SCENARIO).read_text()
        source = f"<built-in {SEED_SCENARIO}>"
    else:
        source = os.fspath(path)
        if not os.path.exists(source):
            raise ScenarioError(f"{source}: file does not exist")
        if os.path.isdir(source):
            raise ScenarioError(f"{source}: is a directory, not a scenario file")
        with open(source, "rb") as fh:
            raw = fh.read()
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise ScenarioError(f"{source}: not a UTF-8 text file ({err})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{source}: not valid TOML: {err}{_toml_error_line(text, str(err))}") from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise ScenarioError(f"{source}: not valid TOML: arrays or inline tables nested too deeply") from None
    except ValueError as err:  # tomllib lets Python's int() limit through (integers of more than 4300 digits)
        raise ScenarioError(f"{source}: not valid TOML: {' '.join(str(err).split())}") from None
    return scenario_from_dict(data, source)


def _toml_error_line(text: str, message: str) -> str:
    """The statement that a ``tomllib`` error points at, so the message shows the key (a key given twice is
    reported as "Cannot overwrite a value" at the end of its statement, which may be the last line of a
    multi-line array): ``'; line N in [table]: <text>'``, or ``''`` when the line is unknown."""
    lines = text.split("\n")  # tomllib counts lines by "\n" alone
    m = re.search(r"\(at line (\d+), column \d+\)", message)
    if m:
        n = int(m.group(1))
    elif "(at end of document)" in message:
        n = max((i + 1 for i, line in enumerate(lines) if line.strip()), default=0)
    else:
        return ""
    if not 1 <= n <= len(lines):
        return ""
    start = n
    if message.startswith("Cannot overwrite a value"):  # back up to the line where the statement's key is
        while start > 1 and not re.match(r"\s*[A-Za-z0-9_\-\"'.]+(\s*\.\s*[A-Za-z0-9_\-\"']+)*\s*=",
                                          lines[start - 1]):
            start -= 1
    header = re.compile(r"\s*\[\[?[A-Za-z0-9_\-\"'. ]+\]\]?\s*(#.*)?$")
    line = lines[start - 1]
    table = None if header.match(line) else next((t.split("#")[0].strip() for t in reversed(lines[: start - 1])
                                                  if header.match(t)), None)
    where = f" in {table}" if table else ""
    return f"; line {start}{where}: {_show(line.strip())}"
