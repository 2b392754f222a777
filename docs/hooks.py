"""mkdocs hooks: the parts of the documentation that are read from the code at build time, so they cannot drift.

A page asks for a generated block with a marker comment on a line of its own:

- ``<!-- formation-jax: scenario-reference -->``: every key of the scenario file, one table per section, rendered
  from the loader's own schema (``formation_jax._scenario.SCHEMA``: the key names, their kinds and defaults) and
  the allowed values the loader checks against (attitude modes, models, forms, atmospheres, controllers). Only
  the one-line meaning of each key is written here, in :data:`DESCRIPTIONS`; a key that has none still appears.
- ``<!-- formation-jax: layout -->``: the package's modules, each with the first line of its docstring (read
  with ``ast``, nothing imported).

It also turns the Sphinx roles of the package's docstrings (``:func:`x```, ``:class:`x```, ...), which
mkdocstrings leaves as text, into optional cross-references: a link where the name is documented, code otherwise.

Registered in ``mkdocs.yml`` under ``hooks:``. ``tests/test_docs.py`` builds the site with ``--strict`` and checks
that the scenario reference has every key of the schema with its default, and that its notes say where the
perturbations act (on the followers, and on the leader when ``perturbations.leader`` is on).
"""

from __future__ import annotations

import ast
import importlib
import logging
import re
from pathlib import Path
from typing import Any

log = logging.getLogger("mkdocs.hooks.formation_jax")

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "formation_jax"

SCENARIO_MARKER = "<!-- formation-jax: scenario-reference -->"
LAYOUT_MARKER = "<!-- formation-jax: layout -->"

# ----------------------------------------------------------------------------------------------
# Hand-written: what each section and key means. The keys, kinds and defaults come from the loader.

SECTION_TITLES = {"followers": "[[followers]]"}
"""How a section is written in a file where it is not ``[name]`` (``followers`` is an array of tables)."""

SECTION_ORDER = ("orbit", "leader", "followers", "followers.initial", "perturbations", "simulation", "control",
                 "tuning", "montecarlo", "montecarlo.dispersion")
"""The order of the sections on the page; sections of the schema not named here follow in the schema's order."""

SECTION_NOTES = {
    "orbit": "The leader's orbit at t = 0, as its Keplerian elements: the orbit it keeps by default, its osculating "
             "elements at t = 0 when `perturbations.leader` is on. Exactly one of `perigee_altitude_km` and "
             "`semi_major_axis_km` (when neither is given, the perigee altitude takes the seed's 250 km).",
    "leader": "The leader spacecraft. By default its orbit is Keplerian (the seed's case); with "
              "`perturbations.leader = true` the enabled perturbations act on it too, with its own `drag_area_m2` "
              "and `mass_kg` ([Concepts](concepts.md#the-perturbed-leader)).",
    "followers": "One table per follower, at least one; `follower` in the CSV is the 0-based index in the file's "
                 "order.",
    "followers.initial": "The follower's relative state at t = 0 (`shared/spec/conventions.md`): `position_m` and "
                         "`velocity_m_s`, or its relative orbital elements `roe_m`.",
    "perturbations": "Perturbations on the followers, and on the leader too when `leader = true` (differential J2 "
                     "and drag, LVLH the leader's osculating frame); by default (`leader = false`) the leader is "
                     "Keplerian, as in the seed.",
    "simulation": "Horizon, output grid, tolerances and the equations integrated.",
    "control": "Optional: a controller for the follower inputs (see [Tuning and control](tuning.md)). The "
               "desired state is the same for every follower.",
    "tuning": "Optional, needs `[control]`: gain tuning and the weights of the tracking cost J (see "
              "[Tuning and control](tuning.md)).",
    "montecarlo": "Optional: a batch Monte Carlo campaign (see [Monte Carlo](monte-carlo.md)). Without the "
                  "section's keys the defaults are 1000 samples, seed 0, no keep-out radius and no dispersion.",
    "montecarlo.dispersion": "1-sigma, independent Gaussian dispersions, drawn per follower; each >= 0, default 0 "
                             "(no dispersion).",
}

DESCRIPTIONS = {
    # [orbit]
    "orbit.perigee_altitude_km": "perigee altitude above R_E; exactly one of this and `semi_major_axis_km`",
    "orbit.semi_major_axis_km": "semi-major axis a; exactly one of this and `perigee_altitude_km`",
    "orbit.eccentricity": "e, 0 <= e < 1; the perigee must be above the Earth's surface",
    "orbit.inclination_deg": "inclination i",
    "orbit.raan_deg": "right ascension of the ascending node",
    "orbit.arg_perigee_deg": "argument of perigee",
    "orbit.true_anomaly_deg": "true anomaly at t = 0",
    "orbit.epoch": "UTC instant of t = 0, ISO 8601 (e.g. `\"2026-06-01T00:00:00Z\"`); the epochs of `--oem` files",
    # [leader]
    "leader.mass_kg": "mass, > 0",
    "leader.inertia_kg_m2": "inertia about the centre of mass, body axes: symmetric positive definite, principal "
                            "moments obeying the triangle inequality",
    "leader.attitude": "q_{l,lb} at t = 0: the body relative to LVLH (unit, scalar first)",
    "leader.angular_velocity_rad_s": "omega^{lb}_{l,lb} at t = 0: body rate relative to LVLH, body axes (must be "
                                     "zero for `\"lvlh\"`)",
    "leader.attitude_mode": "`\"free\"`: torque-free rigid body; `\"lvlh\"`: held fixed relative to LVLH",
    "leader.reference_point_body_m": "r_{o/c}: the body point o relative to the centre of mass, body axes (seed "
                                     "000's r_{c/o} = -r_{o/c}); used by `model = \"absolute\"` forms 3 and 4 "
                                     "only ([Concepts](concepts.md#the-reference-point))",
    "leader.drag_area_m2": "drag reference area, >= 0; acts when `perturbations.leader` and `drag` are on",
    # [[followers]]
    "followers.mass_kg": "mass, > 0",
    "followers.inertia_kg_m2": "inertia about the centre of mass, body axes (as for the leader)",
    "followers.drag_area_m2": "drag reference area, >= 0",
    "followers.constant_force_lvlh_N": "open-loop force, LVLH components",
    "followers.constant_torque_body_Nm": "open-loop torque, follower body components",
    "followers.reference_point_body_m": "as for the leader",
    "followers.initial": "the `[followers.initial]` table below",
    # [followers.initial]
    "followers.initial.position_m": "p = r_f - r_l, LVLH components; the follower must start above the Earth's "
                                    "surface",
    "followers.initial.velocity_m_s": "v = dp/dt seen in LVLH",
    "followers.initial.roe_m": "instead of `position_m` and `velocity_m_s` (exactly one of the two forms): the "
                               "relative orbital elements [a da, a dlambda, a dex, a dey, a dix, a diy] in metres, "
                               "converted exactly to p, v at t = 0 with the leader's osculating frame "
                               "([Concepts](concepts.md#relative-orbital-elements-roe))",
    "followers.initial.attitude": "q_{lb,fb}: follower body relative to leader body (unit)",
    "followers.initial.angular_velocity_rad_s": "omega^{fb}_{lb,fb}, follower body axes",
    # [perturbations]
    "perturbations.j2": "J2 on the followers (and the leader when `leader = true`)",
    "perturbations.drag": "atmospheric drag on the followers (and the leader when `leader = true`; co-rotating "
                          "atmosphere)",
    "perturbations.drag_coefficient": "C_d, >= 0",
    "perturbations.atmosphere": "density model; `\"exponential\"`: Vallado's table, ln(rho) by PCHIP (C1 in "
                                "altitude)",
    "perturbations.gravity_gradient": "extension: gravity-gradient torque on each follower (and on a `\"free\"` "
                                      "leader when `leader = true`)",
    "perturbations.leader": "`true`: the same perturbations act on the leader too, LVLH is its osculating frame "
                            "([Concepts](concepts.md#the-perturbed-leader)); `false`: the seed's Keplerian leader",
    # [simulation]
    "simulation.duration_s": "horizon T, > 0",
    "simulation.output_step_s": "outputs at 0, dt, 2 dt, ... <= T",
    "simulation.rtol": "relative tolerance of the adaptive step control",
    "simulation.atol": "absolute tolerance",
    "simulation.max_steps": "extension: solver step limit (reaching it is an error)",
    "simulation.model": "the equations integrated ([Concepts](concepts.md#three-models-one-motion))",
    "simulation.form": "seed 000's form of the rigid-body equations; only with `model = \"absolute\"` (an error "
                       "otherwise)",
    # [control]
    "control.kind": "the controller; `\"none\"`: no controller",
    "control.position_m": "desired p (seed 002 Sec. 4), LVLH",
    "control.velocity_m_s": "desired dp/dt (constant)",
    "control.attitude": "desired q_{lb,fb} (unit)",
    "control.kp": "required with a controller, each > 0: translation x, y, z [N/m], rotation [N m]",
    "control.kd": "required with a controller, each > 0: [N s/m], [N m s]",
    "control.max_force_N": "optional smooth limit on |F| (tanh); no limit when absent",
    "control.max_torque_Nm": "optional smooth limit on |torque|; no limit when absent",
    # [tuning]
    "tuning.steps": "Adam steps, >= 0",
    "tuning.learning_rate": "Adam's learning rate, on log-gains",
    "tuning.horizon_s": "horizon T of the cost J (also used by `formation-jax cost`)",
    "tuning.weight_position": "w_p, >= 0",
    "tuning.weight_attitude": "w_q, >= 0",
    "tuning.weight_control": "w_u, >= 0",
    "tuning.samples": "dispersed scenarios averaged per step (with `[montecarlo]`; else the nominal one only)",
    # [montecarlo]
    "montecarlo.samples": "number of samples, >= 1",
    "montecarlo.seed": "integer in [0, 2**63); sample k draws from fold_in(key(seed), k)",
    "montecarlo.keep_out_radius_m": "optional, no default: count solved samples with a follower closer than this",
    "montecarlo.dispersion": "the `[montecarlo.dispersion]` table below",
    # [montecarlo.dispersion]
    "montecarlo.dispersion.position_m": "added to `followers.initial.position_m` (LVLH), per axis",
    "montecarlo.dispersion.velocity_m_s": "added to the initial velocity (LVLH), per axis",
    "montecarlo.dispersion.attitude_rad": "per axis: rotation vector phi, q' = q_{lb,fb} * q(phi) (follower body "
                                          "axes)",
    "montecarlo.dispersion.angular_velocity_rad_s": "per axis, added to omega^{fb}_{lb,fb}",
    "montecarlo.dispersion.drag_coefficient": "absolute; one draw per sample (C_d is one number), clipped at >= 0",
    "montecarlo.dispersion.mass_fraction": "relative: m' = m max(1 + sigma N, 1e-3)",
    "montecarlo.dispersion.inertia_fraction": "relative: J' = S J S, S = expm(sigma/2 (N + N^T)/2), symmetric "
                                              "positive definite",
    "montecarlo.dispersion.leader_drag_area_fraction": "relative: A_l' = A_l max(1 + sigma N, 0), once per sample",
    "montecarlo.dispersion.thrust_fraction": "relative, per thruster: F_max' = F_max max(1 + sigma N, 1e-3); needs "
                                             "`[[followers.thrusters]]` when > 0",
    "montecarlo.dispersion.thrust_direction_rad": "per thruster: d' = R(phi) d, phi = sigma (I - d d^T) N, a tilt of "
                                                  "1-sigma sigma about each axis perpendicular to d; needs "
                                                  "`[[followers.thrusters]]` when > 0",
    "montecarlo.dispersion.maneuver_fraction": "relative, per manoeuvre: dv' = max(1 + sigma N, 0) dv; needs "
                                               "`[[followers.maneuvers]]` when > 0",
    "montecarlo.dispersion.maneuver_pointing_rad": "per manoeuvre: dv tilted as a thruster's direction, "
                                                   "phi = sigma (I - u u^T) N, u = dv / |dv|, in the manoeuvre's "
                                                   "frame; needs `[[followers.maneuvers]]` when > 0",
}

CHOICES = {
    # key -> (module, attribute, values to put first): the values the loader accepts, read from the code
    "leader.attitude_mode": ("formation_jax._scenario", "ATTITUDE_MODES", ()),
    "simulation.model": ("formation_jax._scenario", "MODELS", ()),
    "simulation.form": ("formation_jax._scenario", "FORMS", ()),
    "perturbations.atmosphere": ("formation_jax._perturbations.atmosphere", "ATMOSPHERES", ()),
    "control.kind": ("formation_jax._control", "CONTROLLERS", ("none",)),
}

KINDS = {
    "number": "number",
    "integer": "integer",
    "vector3": "3 numbers",
    "vector4": "4 numbers",
    "vector6": "6 numbers",
    "matrix3": "3 x 3 numbers",
    "bool": "boolean",
    "string": "string",
    "table": "table",
}


# ----------------------------------------------------------------------------------------------
# Reading the schema


def load_schema() -> dict[str, dict[str, tuple[str, Any]]]:
    """The loader's schema as ``{section: {key: (kind, default)}}``.

    Accepts the current form (``SCHEMA[section][key] = (kind, default)``) and entries that are objects or
    dictionaries with ``kind`` and ``default``, so that a declarative schema keeps rendering.
    """
    scenario = importlib.import_module("formation_jax._scenario")
    raw = scenario.SCHEMA
    out: dict[str, dict[str, tuple[str, Any]]] = {}
    for section, keys in raw.items():
        out[section] = {}
        for key, entry in keys.items():
            if isinstance(entry, (tuple, list)):
                kind, default = entry[0], entry[1]
            elif isinstance(entry, dict):
                kind, default = entry["kind"], entry.get("default")
            else:
                kind, default = entry.kind, getattr(entry, "default", None)
            out[section][key] = (str(kind), default)
    return out


def schema_keys(schema: dict[str, dict[str, Any]] | None = None) -> list[str]:
    """Every key of the schema, dotted: ``orbit.eccentricity``, ``followers.initial.position_m``, ..."""
    schema = load_schema() if schema is None else schema
    return [f"{section}.{key}" for section, keys in schema.items() for key in keys]


def anchor(dotted_key: str) -> str:
    """The HTML id of a key's row on the scenario page: ``key-orbit-eccentricity``."""
    return "key-" + dotted_key.replace(".", "-")


def _choices(dotted_key: str) -> list[str] | None:
    spec = CHOICES.get(dotted_key)
    if spec is None:
        return None
    module, attr, first = spec
    try:
        values = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        log.info("scenario reference: no %s.%s for the values of %s", module, attr, dotted_key)
        return None
    return [*first, *[v for v in values if v not in first]]


def _toml(x: Any) -> str:
    """A default as it is written in a TOML file."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in x) + "]"
    if isinstance(x, float):
        return repr(x)
    return str(x)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_scenario_reference(schema: dict[str, dict[str, tuple[str, Any]]] | None = None) -> str:
    """The scenario reference in Markdown: one table per section of the loader's schema."""
    schema = load_schema() if schema is None else schema
    order = [s for s in SECTION_ORDER if s in schema] + [s for s in schema if s not in SECTION_ORDER]
    lines: list[str] = []
    for section in order:
        title = SECTION_TITLES.get(section, f"[{section}]")
        lines += [f"### `{title}`", ""]
        if section in SECTION_NOTES:
            lines += [SECTION_NOTES[section], ""]
        lines += ["| key | kind | default | meaning |", "| --- | --- | --- | --- |"]
        for key, (kind, default) in schema[section].items():
            dotted = f"{section}.{key}"
            text = DESCRIPTIONS.get(dotted)
            if text is None:
                log.info("scenario reference: no description for %s", dotted)
                text = ""
            values = _choices(dotted)
            if values is not None:
                text += ("; " if text else "") + "one of " + ", ".join(f"`{_toml(v)}`" for v in values)
            shown = "-" if kind == "table" else "no default" if default is None else f"`{_cell(_toml(default))}`"
            lines.append(f'| <a id="{anchor(dotted)}"></a>`{key}` | {KINDS.get(kind, kind)} | {shown} | '
                         f"{_cell(text)} |")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# The package layout


def _summary(path: Path) -> str:
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    if not doc:
        return ""
    first = doc.strip().split("\n\n")[0].replace("\n", " ")
    first = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", first)  # Sphinx roles -> code
    first = first.replace("``", "`")
    return re.sub(r"\$([^$]+)\$", r"`\1`", first)  # inline math -> code (the site renders no TeX)


def render_layout(package: Path = PACKAGE) -> str:
    """The package's modules as a nested Markdown list, each with its docstring's summary."""
    lines: list[str] = []

    def walk(folder: Path, depth: int) -> None:
        pad = "    " * depth
        for path in sorted(folder.iterdir()):
            if path.name.startswith(".") or path.name == "__pycache__":
                continue
            if path.is_dir():
                init = path / "__init__.py"
                if init.exists():
                    lines.append(f"{pad}- `{path.name}/`: {_summary(init)}")
                    walk(path, depth + 1)
                else:
                    files = ", ".join(f"`{p.name}`" for p in sorted(path.iterdir()) if p.is_file())
                    lines.append(f"{pad}- `{path.name}/`: {files}")
            elif path.suffix == ".py" and path.name != "__init__.py":
                summary = _summary(path)
                lines.append(f"{pad}- `{path.name}`" + (f": {summary}" if summary else ""))

    lines.append(f"- `formation_jax/`: {_summary(package / '__init__.py')}")
    walk(package, 1)
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# The mkdocs event


_SPHINX_ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|exc|obj):<code>~?([^<]+)</code>")


def _role_to_autoref(match: re.Match) -> str:
    """A docstring's Sphinx role (``:func:`simulate```), which mkdocstrings leaves as text, as an optional link."""
    name = match.group(1).strip().removesuffix("()")
    identifier = name if "." in name else f"formation_jax.{name}"
    return f'<code><autoref identifier="{identifier}" optional>{name}</autoref></code>'


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if SCENARIO_MARKER in markdown:
        markdown = markdown.replace(SCENARIO_MARKER, render_scenario_reference())
    if LAYOUT_MARKER in markdown:
        markdown = markdown.replace(LAYOUT_MARKER, render_layout())
    return markdown


def on_page_content(html: str, page: Any, config: Any, files: Any) -> str:
    return _SPHINX_ROLE.sub(_role_to_autoref, html)
