"""One bad-value battery over the whole scenario schema (``formation_jax._scenario.SCHEMA``): for every key of every
section, a value of the wrong kind and an unknown key beside it are refused with a ``ScenarioError`` that names the
key (its dotted path) and the file. Generated from the schema, so a new key is covered without editing this file."""

import copy

import pytest

import formation_jax as fj
from formation_jax._scenario import SCHEMA

BASE = {
    "orbit": {"perigee_altitude_km": 400.0},
    "leader": {},
    "followers": [{"initial": {}}],
    "perturbations": {},
    "simulation": {"duration_s": 60.0, "output_step_s": 30.0},
    "control": {"kind": "pd", "kp": [1e-3] * 6, "kd": [1e-1] * 6},
    "tuning": {},
    "montecarlo": {"dispersion": {}},
}

WRONG = {  # a value of another kind, per kind
    "number": "fast", "integer": 1.5, "bool": "yes", "string": 3, "vector3": [1.0, 2.0], "vector4": [1.0, 0.0, 0.0],
    "vector6": [1.0] * 5, "matrix3": [[1.0, 0.0], [0.0, 1.0]], "table": 7,
    "tables": {"t_s": 1.0},
}

HARDWARE = {  # a valid entry of each array of tables in [[followers]] (they need sampled control)
    "thrusters": {"direction": [1.0, 0.0, 0.0], "max_thrust_N": 0.05},
    "wheels": {"axis": [0.0, 0.0, 1.0], "inertia_kg_m2": 1e-3, "max_torque_Nm": 1e-3, "max_speed_rad_s": 600.0},
    "maneuvers": {"t_s": 10.0, "dv_m_s": [0.0, 0.01, 0.0]},
}


def _where(section: str):
    """(table in a copy of BASE, the key's dotted prefix in error messages) for a schema section."""
    data = copy.deepcopy(BASE)
    if section == "followers":
        return data, data["followers"][0], "followers[0]"
    if section == "followers.initial":
        return data, data["followers"][0]["initial"], "followers[0].initial"
    if section == "montecarlo.dispersion":
        return data, data["montecarlo"]["dispersion"], "montecarlo.dispersion"
    if section.startswith("followers."):  # an array of tables of the follower: one valid entry
        kind = section.split(".")[1]
        entry = copy.deepcopy(HARDWARE[kind])
        data["followers"][0][kind] = [entry]
        data["control"]["period_s"] = 1.0
        return data, entry, f"followers[0].{kind}[0]"
    return data, data[section], section


CASES = [(section, key, kind) for section, keys in SCHEMA.items() for key, (kind, _) in keys.items()
         if kind in WRONG]


def test_the_base_scenario_is_valid():
    fj.scenario_from_dict(copy.deepcopy(BASE), "base.toml")
    for section in HARDWARE:
        fj.scenario_from_dict(_where(f"followers.{section}")[0], "base.toml")


@pytest.mark.parametrize("section,key,kind", CASES, ids=[f"{s}.{k}" for s, k, _ in CASES])
def test_a_value_of_the_wrong_kind_names_the_key(section, key, kind):
    data, table, prefix = _where(section)
    if section == "orbit" and key == "semi_major_axis_km":
        del table["perigee_altitude_km"]
    table[key] = WRONG[kind]
    with pytest.raises(fj.ScenarioError) as info:
        fj.scenario_from_dict(data, "battery.toml")
    assert f"{prefix}.{key}" in str(info.value) and "battery.toml" in str(info.value)


@pytest.mark.parametrize("section", list(SCHEMA))
def test_an_unknown_key_names_the_key(section):
    data, table, prefix = _where(section)
    table["no_such_key"] = 1.0
    with pytest.raises(fj.ScenarioError) as info:
        fj.scenario_from_dict(data, "battery.toml")
    assert f"{prefix}.no_such_key" in str(info.value) and "battery.toml" in str(info.value)
