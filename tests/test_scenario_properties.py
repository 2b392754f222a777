"""Property-based tests of the scenario loader and the `simulate` command (hypothesis).

Start from valid scenario files (the built-in seed, ``examples/seed_tuning.toml``, one with ``[montecarlo]``)
and damage them at random: wrong types, NaN and infinities, huge and negative values, wrong list lengths,
missing, unknown and duplicated keys, broken TOML, random bytes, invalid UTF-8, an empty file. Whatever the
damage, :func:`formation_jax.load_scenario` gives a :class:`~formation_jax.Scenario` whose every float is
finite, or a :class:`~formation_jax.ScenarioError` in one line that starts with the file and names the key
(where the damage has one); never another exception or a hang. The command turns such errors into exit
status 2 and one line on stderr, and refuses to write a CSV for a trajectory that is not finite or goes below
the Earth's surface.

Only a few scenarios are simulated (all with the seed's structure, so one compilation serves them all): the
loader tests parse and validate only.
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import io
import json
import math
import os
import re
import signal
import tempfile
import tomllib
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import formation_jax as fj
import formation_jax._solve.simulate as fj_simulate
from formation_jax._cli.main import main
from formation_jax._constants import R_EARTH
from formation_jax._models.params import model_params

SEED_TEXT = resources.files("formation_jax").joinpath("data", "seed_scenario.toml").read_text()
TUNING_TEXT = (Path(__file__).parent.parent / "examples" / "seed_tuning.toml").read_text()
MONTECARLO_TEXT = """
[orbit]
semi_major_axis_km = 7000.0
eccentricity = 0.01
inclination_deg = 97.8
raan_deg = 30.0
arg_perigee_deg = 90.0
true_anomaly_deg = 45.0

[leader]
mass_kg = 150.0
inertia_kg_m2 = [[2.0, 0.1, 0.0], [0.1, 2.5, 0.0], [0.0, 0.0, 3.0]]
attitude = [0.0, 0.0, 0.0, 1.0]
attitude_mode = "lvlh"
reference_point_body_m = [0.1, 0.0, 0.0]

[[followers]]
mass_kg = 50.0
drag_area_m2 = 0.5
[followers.initial]
position_m = [0.0, 100.0, 10.0]
velocity_m_s = [0.05, 0.0, 0.0]

[[followers]]
mass_kg = 75.0
inertia_kg_m2 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.5]]
constant_force_lvlh_N = [0.0, 1e-3, 0.0]
[followers.initial]
position_m = [20.0, -50.0, 0.0]
attitude = [0.0, 1.0, 0.0, 0.0]
angular_velocity_rad_s = [0.0, 0.0, 0.001]

[perturbations]
j2 = true
drag = false
gravity_gradient = true

[simulation]
duration_s = 6000.0
output_step_s = 100.0
rtol = 1e-9
atol = 1e-9
max_steps = 50000

[montecarlo]
samples = 64
seed = 7
keep_out_radius_m = 5.0
[montecarlo.dispersion]
position_m = [1.0, 1.0, 0.5]
velocity_m_s = [1e-3, 1e-3, 1e-3]
attitude_rad = 0.01
angular_velocity_rad_s = 1e-4
drag_coefficient = 0.1
mass_fraction = 0.01
inertia_fraction = 0.02
"""
BASES = {"seed": tomllib.loads(SEED_TEXT), "tuning": tomllib.loads(TUNING_TEXT),
         "montecarlo": tomllib.loads(MONTECARLO_TEXT)}

LOADER = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
"""Pure loader tests: cheap (a few ms an example). ``deadline=None`` because a hang is caught by
:func:`time_limit` instead (and the first example pays for JAX's start-up)."""
COMMAND = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])

NAN, INF = float("nan"), float("inf")


# ----------------------------------------------------------------------------------------------
# A TOML writer of its own (the package's writer refuses the damaged values this file needs).

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(k: str) -> str:
    return k if _BARE.fullmatch(k) else toml_string(k)


def toml_string(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def toml_inline(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf") if math.isinf(x) else repr(x)
    if isinstance(x, str):
        return toml_string(x)
    if isinstance(x, (datetime.date, datetime.datetime)):
        return x.isoformat()
    if isinstance(x, list):
        return "[" + ", ".join(toml_inline(v) for v in x) + "]"
    if isinstance(x, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_inline(v)}" for k, v in x.items()) + "}"
    raise TypeError(type(x))


def _is_array_of_tables(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(t, dict) for t in v)


def toml_dumps(data: dict) -> str:
    lines: list[str] = []

    def table(prefix: list[str], t: dict) -> None:
        for k, v in t.items():
            if not isinstance(v, dict) and not _is_array_of_tables(v):
                lines.append(f"{toml_key(k)} = {toml_inline(v)}")
        for k, v in t.items():
            name = ".".join(toml_key(p) for p in prefix + [k])
            if isinstance(v, dict):
                lines.append(f"[{name}]")
                table(prefix + [k], v)
            elif _is_array_of_tables(v):
                for item in v:
                    lines.append(f"[[{name}]]")
                    table(prefix + [k], item)

    table([], data)
    return "\n".join(lines) + "\n"


def test_writer_round_trips_the_bases():
    for name, base in BASES.items():
        assert tomllib.loads(toml_dumps(base)) == base, name
        fj.scenario_from_dict(base, name)  # every base is a valid scenario
    odd = {"a": [1, "x", [2.5, True], {"b": datetime.date(2000, 1, 2)}], "t": {"k\n\"": -(2**70), "e": {}},
           "f": [{"g": 1e-300}, {}]}
    assert tomllib.loads(toml_dumps(odd)) == odd


# ----------------------------------------------------------------------------------------------
# Loading, and what every outcome must satisfy


@contextlib.contextmanager
def time_limit(seconds: int):
    """Turn a hang into a test failure."""

    def handler(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, handler)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def check_error_message(msg: str, path: str) -> None:
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg and "\r" not in msg, msg
    assert "Traceback" not in msg, msg


def load(path: str):
    """Load ``path``: a Scenario whose floats are all finite (and so are the model's parameters built from
    it), or the ScenarioError's message after checking its form. Any other exception fails the test."""
    try:
        with time_limit(30):
            sc = fj.load_scenario(path)
    except fj.ScenarioError as err:
        check_error_message(str(err), path)
        return str(err)
    assert isinstance(sc, fj.Scenario)
    for leaf in jax.tree.leaves(sc):
        assert np.all(np.isfinite(np.asarray(leaf))), (path, sc)
    assert sc.simulation.num_outputs >= 1
    for leaf in jax.tree.leaves(model_params(sc)):  # 1/J, C_d A / m, ...: no overflow
        assert np.all(np.isfinite(np.asarray(leaf))), (path, sc)
    return sc


def write(directory: str, content: str | bytes, name: str = "damaged.toml") -> str:
    path = os.path.join(directory, name)
    with open(path, "wb") as fh:
        fh.write(content.encode("utf-8") if isinstance(content, str) else content)
    return path


def load_text(content: str | bytes):
    with tempfile.TemporaryDirectory() as d:
        return load(write(d, content))


def dotted(path: tuple) -> str:
    """The loader's name of a key: ``followers[0].initial.position_m[1]``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def names_the_key(msg: str, path: tuple) -> bool:
    """The message names the damaged key, or a deeper one inside it, or the container the loader checks as a
    whole (``leader.attitude`` for damage to ``leader.attitude[2]``); at least down to the last table key."""
    last = max(i for i, p in enumerate(path) if isinstance(p, str))
    return any(dotted(path[:k]) in msg for k in range(last + 1, len(path) + 1))


# ----------------------------------------------------------------------------------------------
# Damage to the parsed file


def all_paths(node, prefix=()) -> list[tuple]:
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(all_paths(v, prefix + (k,)))
    return out


def tables(node, prefix=()) -> list[tuple]:
    """Paths of every table (the root is ``()``)."""
    out = [prefix] if isinstance(node, dict) else []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.extend(tables(v, prefix + (k,)))
    return out


def get(node, path):
    for p in path:
        node = node[p]
    return node


HUGE_OR_BAD_NUMBERS = st.sampled_from([
    NAN, INF, -INF, 1e308, -1e308, 1e300, -1e300, 1.7976931348623157e308, 5e-324, -5e-324, 1e-310, 0.0, -0.0,
    -1.0, 2**63, 2**64, 2**70, -(2**70), -(2**63) - 1, 10**400, -(10**400), 0, -1, 1,
])
WRONG_TYPES = st.one_of(
    st.text(max_size=8),
    st.booleans(),
    st.lists(st.floats(), max_size=4),
    st.lists(st.text(max_size=3), min_size=1, max_size=3),
    st.dictionaries(st.from_regex(_BARE, fullmatch=True), st.integers(), max_size=2),
    st.dates(),
    st.integers(),
    st.floats(),
    st.just([]),
    st.just({}),
    st.just([[]]),
    st.just([{}]),
)


@st.composite
def replacement(draw, original):
    """A damaged value for ``original``: of another type, non-finite, huge, negative, or (for a list) of the
    wrong length or with one element damaged."""
    options = [HUGE_OR_BAD_NUMBERS, HUGE_OR_BAD_NUMBERS, WRONG_TYPES]
    if isinstance(original, (int, float)) and not isinstance(original, bool):
        options.append(st.just(-original))
        options.append(st.just(original * 1e300))
    if isinstance(original, list) and original:
        options.append(st.just(original[:-1]))
        options.append(st.just(original + [original[-1]]))
        options.append(st.just([original]))
        i = draw(st.integers(0, len(original) - 1))
        options.append(st.builds(lambda v: original[:i] + [v] + original[i + 1:],
                                 st.one_of(HUGE_OR_BAD_NUMBERS, WRONG_TYPES)))
    return draw(st.one_of(*options))


@st.composite
def damaged(draw):
    """(base name, damaged dict, damaged path or None, kind)."""
    name = draw(st.sampled_from(sorted(BASES)))
    data = copy.deepcopy(BASES[name])
    kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "unknown"]))
    if kind == "unknown":
        at = draw(st.sampled_from(tables(data)))
        key = "x_" + draw(st.from_regex(_BARE, fullmatch=True))
        get(data, at)[key] = draw(st.one_of(HUGE_OR_BAD_NUMBERS, WRONG_TYPES))
        return name, data, at + (key,), kind
    paths = all_paths(data)
    leaves = [p for p in paths if not isinstance(get(data, p), (dict, list))]
    path = draw(st.sampled_from(leaves) if draw(st.booleans()) else st.sampled_from(paths))
    parent, last = get(data, path[:-1]), path[-1]
    if kind == "delete":
        del parent[last]
    else:
        parent[last] = draw(replacement(parent[last]))
    return name, data, path, kind


@LOADER
@given(damaged())
def test_damaged_values_give_a_scenario_or_an_error_naming_the_key(case):
    name, data, path, kind = case
    out = load_text(toml_dumps(data))
    event(f"{kind}: {'error' if isinstance(out, str) else 'scenario'}")
    if isinstance(out, str):
        assert names_the_key(out, path), (out, dotted(path))
    elif kind == "unknown":
        pytest.fail(f"unknown key {dotted(path)} accepted")


NUMBER_LEAVES = {name: [p for p in all_paths(base) if type(get(base, p)) in (int, float)]
                 for name, base in BASES.items()}


@LOADER
@given(st.sampled_from(sorted(BASES)), st.data())
def test_any_number_anywhere_gives_a_scenario_or_an_error_naming_the_key(name, data):
    """Every number of a valid file in turn, replaced by a non-finite, huge, tiny, negative or far-off value
    (``x * 10**k`` walks each number towards overflow and underflow)."""
    path = data.draw(st.sampled_from(NUMBER_LEAVES[name]))
    original = get(BASES[name], path)
    value = data.draw(st.one_of(
        HUGE_OR_BAD_NUMBERS,
        st.integers(-330, 330).map(lambda k: original * float(f"1e{k}")),
        st.integers(-330, 330).map(lambda k: -original * float(f"1e{k}")),
        st.floats(),
        st.integers(),
    ))
    damaged_data = copy.deepcopy(BASES[name])
    get(damaged_data, path[:-1])[path[-1]] = value
    out = load_text(toml_dumps(damaged_data))
    event("error" if isinstance(out, str) else "scenario")
    if isinstance(out, str):
        assert names_the_key(out, path), (out, dotted(path))


def test_values_that_overflow_are_refused_with_the_key():
    """Defects the properties above found: each of these raised a bare OverflowError or gave a Scenario with
    an infinite leaf (a, C_d A / m, J^-1) before the loader checked them."""
    cases = [
        (("leader", "mass_kg"), 10**400),  # float(int) overflows
        (("followers", 0, "initial", "position_m"), [0.0, -(10**400), 0.0]),
        (("orbit", "perigee_altitude_km"), 1e306),  # a = inf
        (("simulation", "output_step_s"), 5e-324),  # duration / step = inf
        (("simulation", "max_steps"), 2**70),  # not an int64
        (("followers", 0, "mass_kg"), 1e-308),  # C_d A / m = inf
        (("followers", 0, "drag_area_m2"), 1e308),
        (("leader", "inertia_kg_m2"), [[1e-320, 0, 0], [0, 1e-320, 0], [0, 0, 1e-320]]),  # J^-1 = inf
        (("followers", 0, "inertia_kg_m2"), [[1e308, 1e308, 0], [1e308, 1e308, 0], [0, 0, 1.0]]),  # eig = inf
    ]
    for path, value in cases:
        data = copy.deepcopy(BASES["seed"])
        get(data, path[:-1])[path[-1]] = value
        out = load_text(toml_dumps(data))
        assert isinstance(out, str), (path, value)
        assert names_the_key(out, path), out


def test_integers_too_long_to_print_are_reported():
    """A 20000-bit hexadecimal integer: Python refuses to print it in decimal (the error message must not)."""
    text = SEED_TEXT.replace("[simulation]", "[simulation]\nmax_steps = 0x" + "f" * 5000)
    assert "simulation.max_steps" in load_text(text)
    text = SEED_TEXT.replace("mass_kg = 100.0", "mass_kg = 0x" + "f" * 5000, 1)
    assert "leader.mass_kg" in load_text(text)
    assert "not valid TOML" in load_text(SEED_TEXT.replace("mass_kg = 100.0", "mass_kg = 1" + "0" * 5000, 1))


def test_odd_key_names_stay_on_one_line():
    for key in ('"a\\nb"', "'x\ty'", '"\\u0000"', '"kéy"'):
        out = load_text(SEED_TEXT.replace("[orbit]", f"[orbit]\n{key} = 1"))
        assert isinstance(out, str) and "unknown key" in out


# ----------------------------------------------------------------------------------------------
# Damage to the text


KEY_LINE = re.compile(r"^([A-Za-z0-9_-]+) = ")


@LOADER
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_duplicated_key_or_table_names_it(name, data):
    text = toml_dumps(BASES[name])
    lines = text.splitlines()
    candidates = [i for i, line in enumerate(lines) if KEY_LINE.match(line)
                  or (line.startswith("[") and not line.startswith("[["))]
    i = data.draw(st.sampled_from(candidates))
    line = lines[i]
    if KEY_LINE.match(line) and data.draw(st.booleans()):  # the same key with another value
        line = KEY_LINE.match(line).group(0) + toml_inline(data.draw(st.one_of(HUGE_OR_BAD_NUMBERS, WRONG_TYPES)))
    out = load_text("\n".join(lines[: i + 1] + [line] + lines[i + 1:]) + "\n")
    assert isinstance(out, str) and "not valid TOML" in out, out
    key = KEY_LINE.match(lines[i]).group(1) if KEY_LINE.match(lines[i]) else lines[i].strip("[]").split(".")[-1]
    assert key in out, out


def test_a_key_given_twice_with_a_multi_line_value_is_named():
    """tomllib reports the end of the statement (here the array's last line): the message shows its key."""
    out = load_text(SEED_TEXT + "rtol = [\n  1e-9,\n  2e-9]\n")
    assert "(at line 45, column 8); line 43 in [simulation]: 'rtol = ['" in out, out
    out = load_text(SEED_TEXT.replace("[simulation]", "[simulation]\nduration_s = 1.0  # twice"))
    assert "line 40 in [simulation]: 'duration_s = 7500.0'" in out, out  # the second one is the duplicate


@LOADER
@given(st.sampled_from(sorted(BASES)), st.data())
def test_broken_text_gives_a_scenario_or_a_one_line_error(name, data):
    text = toml_dumps(BASES[name])
    how = data.draw(st.sampled_from(["truncate", "insert", "replace", "delete-line", "invalid-utf8"]))
    pos = data.draw(st.integers(0, len(text)))
    if how == "truncate":
        out = text[:pos]
    elif how == "insert":
        out = text[:pos] + data.draw(st.text(min_size=1, max_size=5)) + text[pos:]
    elif how == "replace":
        out = text[:pos] + data.draw(st.sampled_from(list("[]{}=,\"'#\n.-+ 0e"))) + text[pos + 1:]
    elif how == "delete-line":
        lines = text.splitlines()
        k = data.draw(st.integers(0, len(lines) - 1))
        out = "\n".join(lines[:k] + lines[k + 1:])
    else:
        raw = text.encode()
        bad = data.draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80", b"\xf4\x90\x80\x80"]))
        out = raw[:pos] + bad + raw[pos:]
        assert "not a UTF-8 text file" in load_text(out)
        return
    load_text(out)


@LOADER
@given(st.binary(max_size=300))
def test_random_bytes_give_a_one_line_error(raw):
    out = load_text(raw)
    assert isinstance(out, str)  # no [[followers]] in random bytes


def test_empty_file_and_deep_nesting():
    assert "followers" in load_text("")
    assert "followers" in load_text("\n\n# only a comment\n")
    for text in ("a = " + "[" * 5000, "a = " + "[" * 5000 + "]" * 5000, "a = " + "{b = " * 3000 + "1" + "}" * 3000):
        assert "nested too deeply" in load_text(text)  # was a RecursionError from tomllib


# ----------------------------------------------------------------------------------------------
# Impossible motion that passes every type check


def r_leader_at_t0(sc: fj.Scenario) -> float:
    o = sc.orbit
    a, e, nu = float(o.semi_major_axis_m), float(o.eccentricity), float(o.true_anomaly_rad)
    return a * (1.0 - e**2) / (1.0 + e * math.cos(nu))


R_LEADER_AT_T0 = {name: r_leader_at_t0(fj.scenario_from_dict(base)) for name, base in BASES.items()}


@LOADER
@given(st.sampled_from(sorted(BASES)), st.integers(0, 1),
       st.tuples(*[st.floats(-2e7, 2e7, allow_subnormal=False)] * 3))
def test_a_follower_below_the_surface_at_t0_is_refused(name, which, position):
    data = copy.deepcopy(BASES[name])
    i = which % len(data["followers"])
    data["followers"][i].setdefault("initial", {})["position_m"] = list(position)
    x, y, z = position
    r_f = math.hypot(R_LEADER_AT_T0[name] + x, y, z)
    assume(abs(r_f - R_EARTH) > 1e-6)
    inside = r_f < R_EARTH
    out = load_text(toml_dumps(data))
    if inside:
        assert isinstance(out, str) and f"followers[{i}].initial.position_m" in out, out
        assert "below the Earth's surface" in out
    else:
        assert isinstance(out, fj.Scenario), out


@LOADER
@given(st.floats(-7000.0, 500.0), st.floats(0.0, 0.999), st.booleans())
def test_a_leader_perigee_below_the_surface_is_refused(altitude_km, e, by_axis):
    data = copy.deepcopy(BASES["seed"])
    rp = R_EARTH + altitude_km * 1e3
    if by_axis:
        del data["orbit"]["perigee_altitude_km"]
        assume(rp > 0.0)
        data["orbit"]["semi_major_axis_km"] = rp / (1.0 - e) / 1e3
    else:
        data["orbit"]["perigee_altitude_km"] = altitude_km
    data["orbit"]["eccentricity"] = e
    assume(abs(rp - R_EARTH) > 1e-3)  # rp is what the loader computes up to rounding: not the surface itself
    out = load_text(toml_dumps(data))
    if rp < R_EARTH:
        key = "orbit.semi_major_axis_km" if by_axis else "orbit.perigee_altitude_km"
        assert isinstance(out, str) and key in out and "below the Earth's surface" in out, out
        if by_axis:
            assert "orbit.eccentricity" in out
    else:
        assert isinstance(out, fj.Scenario), out


def test_a_follower_inside_the_earth_is_refused():
    data = copy.deepcopy(BASES["seed"])
    data["followers"].append({"initial": {"position_m": [-7e6, 0.0, 0.0]}})
    out = load_text(toml_dumps(data))
    assert isinstance(out, str) and "followers[1].initial.position_m" in out and "below the Earth" in out, out


def test_too_many_output_times_name_both_keys():
    data = copy.deepcopy(BASES["seed"])
    data["simulation"]["duration_s"] = 1e300
    out = load_text(toml_dumps(data))
    assert "simulation.output_step_s" in out and "simulation.duration_s" in out, out


# ----------------------------------------------------------------------------------------------
# The command


def run_simulate(path: str, out_csv: str, *extra: str) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["simulate", path, "--out", out_csv, "--no-plots", "--no-progress", *extra])
    return rc, err.getvalue()


def check_refused(rc: int, err: str, out_csv: str, needle: str | None = None, status: int = 2) -> None:
    assert rc == status, (rc, err)
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("formation-jax: error: ") and "Traceback" not in err, err
    if needle is not None:
        assert needle in err, err
    assert not os.path.exists(out_csv)


ALWAYS_REFUSED = st.one_of(st.text(max_size=5), st.booleans(), st.just([1.0]), st.just({"a": 1}),
                           st.just(NAN), st.just(INF), st.just(-INF), st.just(10**400))


@COMMAND
@given(st.sampled_from(["seed", "montecarlo"]), st.data())
def test_command_refuses_damaged_files_in_one_line(name, data):
    base = BASES[name]
    numbers = [p for p in all_paths(base) if isinstance(get(base, p), float)]
    path = data.draw(st.sampled_from(numbers))
    damaged_data = copy.deepcopy(base)
    get(damaged_data, path[:-1])[path[-1]] = data.draw(ALWAYS_REFUSED)
    with tempfile.TemporaryDirectory() as d:
        scenario = write(d, toml_dumps(damaged_data))
        out_csv = os.path.join(d, "out.csv")
        rc, err = run_simulate(scenario, out_csv)
        check_refused(rc, err, out_csv, f"error: {scenario}: ")
        assert names_the_key(err, path), err


@COMMAND
@given(st.one_of(st.binary(max_size=100), st.just(b""), st.just(b"\xff\xfe[orbit]"),
                 st.just(SEED_TEXT.replace("eccentricity = 0.2", "eccentricity = 0.2\neccentricity = 0.3").encode())))
def test_command_refuses_broken_files_in_one_line(raw):
    with tempfile.TemporaryDirectory() as d:
        scenario = write(d, raw)
        out_csv = os.path.join(d, "out.csv")
        rc, err = run_simulate(scenario, out_csv)
        check_refused(rc, err, out_csv, f"error: {scenario}: ")


def seed_with(**changes) -> str:
    """The seed scenario's text with ``section__key = value`` changes (same structure: the compiled program
    of the seed serves all of them; only float values change)."""
    data = copy.deepcopy(BASES["seed"])
    for name, value in changes.items():
        *where, key = name.split("__")
        node = data
        for w in where:
            node = node[int(w)] if w.isdigit() else node[w]
        node[key] = value
    return toml_dumps(data)


def test_command_writes_the_seed_and_it_is_finite(tmp_path):
    scenario = write(str(tmp_path), seed_with())
    out_csv = str(tmp_path / "seed.csv")
    rc, err = run_simulate(scenario, out_csv)
    assert rc == 0, err
    data = fj.read_csv(out_csv)
    assert all(np.all(np.isfinite(v)) for v in data.values())


def test_command_refuses_a_follower_inside_the_earth(tmp_path):
    scenario = write(str(tmp_path), seed_with(followers__0__initial__position_m=[-7e6, 0.0, 0.0]))
    out_csv = str(tmp_path / "x.csv")
    check_refused(*run_simulate(scenario, out_csv), out_csv, "followers[0].initial.position_m")


def test_command_refuses_a_leader_perigee_below_the_surface(tmp_path):
    scenario = write(str(tmp_path), seed_with(orbit__perigee_altitude_km=-50.0))
    out_csv = str(tmp_path / "x.csv")
    check_refused(*run_simulate(scenario, out_csv), out_csv, "orbit.perigee_altitude_km")


def test_command_refuses_a_follower_that_falls_below_the_surface(tmp_path):
    """Thrown down at 2 km/s with no drag: the relative model has no ground, so the solve succeeds with the
    follower inside the Earth; the command must refuse to write that."""
    scenario = write(str(tmp_path), seed_with(followers__0__initial__velocity_m_s=[-2000.0, 0.0, 0.0],
                                             followers__0__drag_area_m2=0.0))
    out_csv = str(tmp_path / "x.csv")
    check_refused(*run_simulate(scenario, out_csv), out_csv, "followers[0] is below the Earth's surface")


def test_command_refuses_a_follower_that_decays(tmp_path):
    """Leader perigee at 80 km (the Keplerian leader stays up), the follower's drag brings it down."""
    scenario = write(str(tmp_path), seed_with(orbit__perigee_altitude_km=80.0))
    out_csv = str(tmp_path / "x.csv")
    check_refused(*run_simulate(scenario, out_csv), out_csv, "followers[0] is below the Earth's surface")


@pytest.mark.parametrize("changes", [
    {"followers__0__drag_area_m2": 1e4, "followers__0__mass_kg": 1.0},  # re-enters, floats down in the air
    {"followers__0__drag_area_m2": 1e300},  # C_d A / m = 2.2e298: stiff beyond any step
    {"followers__0__initial__angular_velocity_rad_s": [1e300, 0.0, 1e300]},
    {"followers__0__initial__velocity_m_s": [0.0, 1e300, 0.0]},
    {"simulation__duration_s": 1e300, "simulation__output_step_s": 8e297},  # 126 outputs, as the seed
], ids=["huge-area-small-mass", "huge-area", "huge-rate", "huge-velocity", "huge-duration"])
def test_command_on_impossible_motion_fails_clearly_or_writes_a_finite_csv(tmp_path, changes):
    scenario = write(str(tmp_path), seed_with(**changes))
    out_csv = str(tmp_path / "x.csv")
    rc, err = run_simulate(scenario, out_csv)
    if rc == 0:
        data = fj.read_csv(out_csv)
        assert all(np.all(np.isfinite(v)) for v in data.values())
    else:
        check_refused(rc, err, out_csv, status=rc)


def test_command_refuses_a_trajectory_that_is_not_finite(tmp_path, monkeypatch):
    """Whatever the cause, a NaN never reaches the CSV."""
    real = fj_simulate.simulate

    def poisoned(*args, **kwargs):
        traj = real(*args, **kwargs)
        return eqx.tree_at(lambda t: t.v, traj, traj.v.at[-3, 0, 1].set(jnp.nan))

    monkeypatch.setattr(fj_simulate, "simulate", poisoned)
    scenario = write(str(tmp_path), seed_with())
    out_csv = str(tmp_path / "x.csv")
    check_refused(*run_simulate(scenario, out_csv), out_csv, "followers[0] is not finite from t = 7380 s")


def test_dotted_names_match_the_loader():
    assert dotted(("followers", 0, "initial", "position_m", 1)) == "followers[0].initial.position_m[1]"
    assert names_the_key("x: leader.attitude: not unit", ("leader", "attitude", 2))
    assert not names_the_key("x: leader.mass_kg: bad", ("leader", "attitude", 2))
    assert json.loads(toml_string("a\"\\\n")) == "a\"\\\n"
