"""CCSDS OEM export: files written by formation_jax._io.oem are read back by an independent reader (the ``oem``
package, which enforces the standard's structure) and give back the states, epochs and metadata that went in; bad
inputs are refused with ValueError before any file is written."""

from __future__ import annotations

import datetime as dt
import os
import re

import numpy as np
import pytest
from oem import OrbitEphemerisMessage

from formation_jax._io.oem import write_oem, write_oems

UTC = dt.UTC
EPOCH = dt.datetime(2025, 12, 31, 23, 58, 30, 250000, tzinfo=UTC)  # the ephemeris crosses midnight and a new year
MU = 3.986004418e14  # [m^3/s^2]


def circular(a_m, inc_rad, raan_rad, phase_rad, t):
    """Position [m] and velocity [m/s] (T, 3) on a circular Keplerian orbit, in the inertial frame."""
    n = np.sqrt(MU / a_m**3)
    u = phase_rad + n * t
    p = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], axis=1)
    q = np.stack([-np.sin(u), np.cos(u), np.zeros_like(u)], axis=1)
    ci, si, co, so = np.cos(inc_rad), np.sin(inc_rad), np.cos(raan_rad), np.sin(raan_rad)
    rot = np.array([[co, -so * ci, so * si], [so, co * ci, -co * si], [0.0, si, ci]])
    return a_m * p @ rot.T, a_m * n * q @ rot.T


def sample_times():
    """Irregular times with the float noise a simulation grid has (cumulative sums of 0.1 s), and values that round
    to the microsecond in both directions."""
    grid = np.cumsum(np.full(8, 0.1)) - 0.1  # 0, 0.1, 0.2, 0.30000000000000004, ...
    return np.concatenate([grid, [3.0000004, 3.0000006, 59.75, 89.9999995, 600.123456789, 5400.0]])


def formation(t):
    return [
        ("leader", *circular(6_878_137.0, np.radians(97.4), np.radians(30.0), 0.0, t)),
        ("follower-1", *circular(6_878_237.0, np.radians(97.4), np.radians(30.0), 1e-5, t)),
        ("FOLLOWER 2", *circular(6_878_037.0, np.radians(97.41), np.radians(30.0), -2e-5, t)),
    ]


def expected_epoch(t):
    return (EPOCH + dt.timedelta(microseconds=round(t * 1e6))).replace(tzinfo=None)


def test_each_spacecraft_reads_back_from_its_own_oem(tmp_path):
    t = sample_times()
    objects = formation(t)
    paths = write_oems(tmp_path / "oem", epoch=EPOCH, t_s=t, objects=objects, originator="TEST",
                       comments=["formation-jax test ephemeris", ""])
    assert [p.name for p in paths] == ["leader.oem", "follower-1.oem", "FOLLOWER 2.oem"]
    assert sorted(os.listdir(tmp_path / "oem")) == sorted(p.name for p in paths)  # no temporary file left
    for path, (name, r, v) in zip(paths, objects, strict=True):
        message = OrbitEphemerisMessage.open(path)
        assert message.version == "2.0"
        assert message.header["ORIGINATOR"] == "TEST"
        assert len(message.segments) == 1
        segment = message.segments[0]
        meta = segment.metadata
        assert (meta["OBJECT_NAME"], meta["OBJECT_ID"]) == (name, name)
        assert (meta["CENTER_NAME"], meta["REF_FRAME"], meta["TIME_SYSTEM"]) == ("EARTH", "EME2000", "UTC")
        assert meta["START_TIME"].to_datetime() == EPOCH.replace(tzinfo=None)
        assert meta["STOP_TIME"].to_datetime() == expected_epoch(t[-1])
        states = list(segment.states)
        assert len(states) == len(t)
        assert states[0].epoch.to_datetime() == EPOCH.replace(tzinfo=None)
        assert [s.epoch.to_datetime() for s in states] == [expected_epoch(x) for x in t]
        assert all(s.frame == "EME2000" and s.center == "EARTH" for s in states)
        position = np.array([s.position for s in states])  # [km]
        velocity = np.array([s.velocity for s in states])  # [km/s]
        np.testing.assert_allclose(position, r / 1000.0, rtol=1e-15, atol=0.0)  # 16 significant digits
        np.testing.assert_allclose(velocity, v / 1000.0, rtol=1e-15, atol=0.0)


def test_the_text_follows_the_kvn_layout(tmp_path):
    t = sample_times()
    name, r, v = formation(t)[0]
    path = tmp_path / "leader.oem"
    created = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    write_oem(path, epoch=EPOCH, t_s=t, name=name, r=r, v=v, comments=["first", "second"], creation_date=created)
    lines = path.read_text(encoding="ascii").splitlines()
    assert lines[:5] == ["CCSDS_OEM_VERS = 2.0", "COMMENT first", "COMMENT second",  # comments right after version
                         "CREATION_DATE = 2026-01-02T03:04:05.000000", "ORIGINATOR = formation-jax"]
    start = lines.index("META_START")
    stop = lines.index("META_STOP")
    assert lines[start + 1:stop] == [
        "OBJECT_NAME = leader", "OBJECT_ID = leader", "CENTER_NAME = EARTH", "REF_FRAME = EME2000", "TIME_SYSTEM = UTC",
        "START_TIME = 2025-12-31T23:58:30.250000", "STOP_TIME = 2026-01-01T01:28:30.250000"]
    data = [line for line in lines[stop + 1:] if line]
    assert len(data) == len(t)
    number = r"[+-]?\d\.\d{15}e[+-]\d{2,3}"  # 502.0-B-3 7.5.7: 16-digit mantissa, point in second position
    row = re.compile(rf"\d{{4}}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{{6}}(?: {number}){{6}}")
    assert all(row.fullmatch(line) for line in data), data[0]
    assert [line.split()[0] for line in data[:4]] == ["2025-12-31T23:58:30.250000", "2025-12-31T23:58:30.350000",
                                                      "2025-12-31T23:58:30.450000", "2025-12-31T23:58:30.550000"]
    assert [line.split()[0][-15:] for line in data[8:10]] == ["23:58:33.250000", "23:58:33.250001"]
    assert data[0].split()[1:] == [f"{x:.15e}" for x in np.concatenate([r[0], v[0]]) / 1000.0]
    first = path.read_bytes()
    write_oem(path, epoch=EPOCH, t_s=t, name=name, r=r, v=v, comments=["first", "second"], creation_date=created)
    assert path.read_bytes() == first  # equal inputs, identical bytes
    assert os.listdir(tmp_path) == ["leader.oem"]  # written in place atomically: no temporary file beside it


def test_a_single_state_and_a_jax_array_are_accepted(tmp_path):
    jnp = pytest.importorskip("jax.numpy")
    path = tmp_path / "one.oem"
    write_oem(path, epoch=EPOCH, t_s=jnp.zeros(1), name="one", r=jnp.array([[7e6, 0.0, 0.0]]),
              v=jnp.array([[0.0, 7.5e3, 0.0]]))
    (state,) = OrbitEphemerisMessage.open(path).states
    np.testing.assert_array_equal(state.position, [7000.0, 0.0, 0.0])
    np.testing.assert_array_equal(state.velocity, [0.0, 7.5, 0.0])


T = 5
GOOD_R = np.full((T, 3), 7e6)
GOOD_V = np.full((T, 3), 7e3)
GOOD_T = np.arange(T) * 10.0


def bad(**changes):
    kwargs = dict(epoch=EPOCH, t_s=GOOD_T, objects=[("a", GOOD_R, GOOD_V), ("b", GOOD_R, GOOD_V)])
    kwargs.update(changes)
    return kwargs


def with_r(r):
    return [("a", GOOD_R, GOOD_V), ("b", r, GOOD_V)]


def with_v(v):
    return [("a", GOOD_R, GOOD_V), ("b", GOOD_R, v)]


def with_name(name):
    return [("a", GOOD_R, GOOD_V), (name, GOOD_R, GOOD_V)]


NAN_R = GOOD_R.copy()
NAN_R[2, 1] = np.nan
INF_V = GOOD_V.copy()
INF_V[4, 0] = np.inf


@pytest.mark.parametrize("kwargs, match", [
    (bad(epoch=dt.datetime(2025, 1, 1)), "naive"),
    (bad(epoch=dt.datetime(2025, 1, 1, tzinfo=dt.timezone(dt.timedelta(hours=2)))), "not in UTC"),
    (bad(epoch=dt.date(2025, 1, 1)), "datetime.datetime"),
    (bad(epoch="2025-01-01T00:00:00Z"), "datetime.datetime"),
    (bad(t_s=GOOD_T[:, None]), r"shape \(T,\)"),
    (bad(t_s=np.zeros(0)), r"shape \(T,\)"),
    (bad(t_s=np.array([0.0, 10.0, np.nan, 30.0, 40.0])), "finite"),
    (bad(t_s=np.array([0.0, 20.0, 10.0, 30.0, 40.0])), "increase"),
    (bad(t_s=np.array([0.0, 10.0, 10.0, 30.0, 40.0])), "increase"),
    (bad(t_s=np.array([0.0, 1e-7, 10.0, 30.0, 40.0])), "microsecond"),  # distinct, but one epoch string
    (bad(t_s=np.array([0.0, 1.0, 2.0, 3.0, 1e12])), "datetime range"),
    (bad(t_s=["0", "1", "2", "3", "4"]), "real numbers"),
    (bad(objects=with_r(GOOD_R[:, :2])), r"r must have shape \(T, 3\) = \(5, 3\)"),
    (bad(objects=with_r(GOOD_R[:-1])), r"r must have shape"),
    (bad(objects=with_v(GOOD_V.T)), r"v must have shape"),
    (bad(objects=with_v(GOOD_V[None])), r"v must have shape"),
    (bad(objects=with_r(NAN_R)), r"'b': r must be finite; rows \[2\]"),
    (bad(objects=with_v(INF_V)), r"'b': v must be finite; rows \[4\]"),
    (bad(objects=with_r(GOOD_R + 1j)), "real numbers"),
    (bad(objects=[("a", GOOD_R, GOOD_V), ("a", GOOD_R, GOOD_V)]), "duplicates 'a'"),
    (bad(objects=[("sat_1", GOOD_R, GOOD_V), ("SAT 1", GOOD_R, GOOD_V)]), "duplicates 'sat_1'"),
    (bad(objects=with_name("")), "not a valid spacecraft name"),
    (bad(objects=with_name(" b")), "not a valid spacecraft name"),
    (bad(objects=with_name("b ")), "not a valid spacecraft name"),
    (bad(objects=with_name("b  c")), "not a valid spacecraft name"),
    (bad(objects=with_name("b\tc")), "not a valid spacecraft name"),
    (bad(objects=with_name("b\nOBJECT_ID = c")), "not a valid spacecraft name"),
    (bad(objects=with_name("../b")), "not a valid spacecraft name"),
    (bad(objects=with_name("..")), "not a valid spacecraft name"),
    (bad(objects=with_name("café")), "not a valid spacecraft name"),
    (bad(objects=with_name(3)), "not a valid spacecraft name"),
    (bad(objects=[]), "non-empty sequence"),
    (bad(objects="abc"), "non-empty sequence"),
    (bad(objects=[("a", GOOD_R)]), r"objects\[0\] must be a \(name, r, v\) triple"),
    (bad(originator=""), "originator"),
    (bad(originator="two\nlines"), "originator"),
    (bad(comments="one string"), "sequence of lines"),
    (bad(comments=["ok", "line\nbreak"]), r"comments\[1\]"),
    (bad(comments=["non-ASCII: µ"]), r"comments\[0\]"),
    (bad(creation_date=dt.datetime(2025, 1, 1)), "creation_date"),
], ids=lambda x: x if isinstance(x, str) else None)
def test_bad_inputs_are_refused_before_anything_is_written(tmp_path, kwargs, match):
    out = tmp_path / "oem"
    with pytest.raises(ValueError, match=match):
        write_oems(out, **kwargs)
    assert not out.exists()
    objects = kwargs.pop("objects")
    if isinstance(objects, list) and objects and len(objects[-1]) == 3 and "duplicates" not in match:
        name, r, v = objects[-1]  # the same refusal through write_oem, for the object that is wrong
        with pytest.raises(ValueError, match=match):
            write_oem(tmp_path / "one.oem", name=name, r=r, v=v, **kwargs)
    assert os.listdir(tmp_path) == []


def test_a_failed_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "a.oem"
    write_oem(path, epoch=EPOCH, t_s=GOOD_T, name="a", r=GOOD_R, v=GOOD_V)
    before = path.read_bytes()
    with pytest.raises(ValueError):
        write_oem(path, epoch=EPOCH, t_s=GOOD_T, name="a", r=NAN_R, v=GOOD_V)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["a.oem"]


def test_the_single_object_writers_are_public_api(tmp_path):
    import formation_jax as fj

    assert fj.write_oem is write_oem and fj.write_oems is write_oems
    assert {"write_oem", "write_oems"} <= set(fj.__all__)


def test_a_directory_that_is_a_file_is_refused_before_anything_is_written(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("not a directory")
    with pytest.raises(ValueError, match="exists and is not a directory"):
        write_oems(taken, **bad())
    with pytest.raises(ValueError, match=r"cannot be made: .*taken' is not a directory"):
        write_oems(taken / "sub" / "oem", **bad())
    with pytest.raises(ValueError, match="is a directory, not a file"):
        write_oem(tmp_path, epoch=EPOCH, t_s=GOOD_T, name="a", r=GOOD_R, v=GOOD_V)
    assert sorted(os.listdir(tmp_path)) == ["taken"] and taken.read_text() == "not a directory"


# ---------------------------------------------------------------------------------------------- the command

SCENARIO = """
[orbit]
perigee_altitude_km = 400.0
eccentricity = 0.05
inclination_deg = 51.6
raan_deg = 40.0
arg_perigee_deg = 30.0
true_anomaly_deg = 10.0
epoch = "2026-06-01T00:00:00Z"

[leader]
attitude_mode = "lvlh"
attitude = [0.8, 0.2, -0.4, 0.4]

[[followers]]
[followers.initial]
position_m = [0.0, -10.0, 0.0]
attitude = [0.5, 0.5, 0.5, 0.5]
angular_velocity_rad_s = [0.02, -0.03, 0.01]

[[followers]]
mass_kg = 50.0
[followers.initial]
position_m = [5.0, 20.0, -3.0]
attitude = [0.0, 1.0, 0.0, 0.0]
angular_velocity_rad_s = [0.0, 0.01, 0.05]

[simulation]
duration_s = 300.0
output_step_s = 60.0
"""
"""Two followers, five minutes (tests/test_aem.py runs the same scenario: one compilation per test process)."""
NAMES = ["leader", "follower-0", "follower-1"]


def simulate_command(d, *options):
    from formation_jax._cli.main import main

    scenario = d / "s.toml"
    scenario.write_text(SCENARIO)
    return main(["simulate", str(scenario), "--out", str(d / "t.csv"), "--no-plots", "--no-progress", *options])


@pytest.fixture(scope="module")
def command(tmp_path_factory):
    d = tmp_path_factory.mktemp("command")
    assert simulate_command(d, "--oem", str(d / "formation.oem"), "--oem-dir", str(d / "new" / "oem")) == 0
    return d


def data_lines(text):
    """Each segment's data lines, by OBJECT_NAME."""
    out, name = {}, None
    for line in text.splitlines():
        if line.startswith("OBJECT_NAME = "):
            name = line.split(" = ", 1)[1]
            out[name] = []
        elif name is not None and line[:1].isdigit():
            out[name].append(line)
    return out


def test_oem_dir_holds_the_formation_file_s_states_exactly(command):
    from ccsds_ndm.ndm_io import NdmIo

    folder = command / "new" / "oem"
    assert sorted(os.listdir(folder)) == sorted(f"{n}.oem" for n in NAMES)  # made with its parent; nothing else
    formation = (command / "formation.oem").read_text(encoding="ascii")
    segments = {s.metadata.object_name: s for s in NdmIo().from_path(str(command / "formation.oem")).body.segment}
    assert list(segments) == NAMES
    created = set()
    for name in NAMES:
        path = folder / f"{name}.oem"
        message = OrbitEphemerisMessage.open(path)  # the strict single-object reader
        (segment,) = message.segments
        meta = segment.metadata
        assert (meta["OBJECT_NAME"], meta["OBJECT_ID"], meta["CENTER_NAME"], meta["REF_FRAME"],
                meta["TIME_SYSTEM"]) == (name, name, "EARTH", "EME2000", "UTC")
        states = list(segment.states)
        theirs = segments[name].data.state_vector
        assert [s.epoch.to_datetime() for s in states] == [dt.datetime.fromisoformat(s.epoch) for s in theirs]
        rv = np.array([[*s.position, *s.velocity] for s in states])  # [km, km/s], as written
        np.testing.assert_array_equal(rv, [[s.x.value, s.y.value, s.z.value, s.x_dot.value, s.y_dot.value,
                                            s.z_dot.value] for s in theirs])
        text = path.read_text(encoding="ascii")
        assert data_lines(text) == {name: data_lines(formation)[name]}  # the same numbers, character for character
        created |= {line for line in text.splitlines() if line.startswith("CREATION_DATE")}
    assert len(created) == 1


def test_oem_dir_without_oem_writes_the_same_states(command, tmp_path, capsys):
    assert simulate_command(tmp_path, "--oem-dir", str(tmp_path / "oem")) == 0
    assert "wrote CCSDS OEM per spacecraft" in capsys.readouterr().out
    assert sorted(os.listdir(tmp_path / "oem")) == sorted(f"{n}.oem" for n in NAMES)
    for name in NAMES:
        assert data_lines((tmp_path / "oem" / f"{name}.oem").read_text()) == \
            data_lines((command / "new" / "oem" / f"{name}.oem").read_text())


@pytest.mark.parametrize("options, message", [
    (["--oem-dir", "{d}/file"], "--oem-dir: directory '{d}/file' exists and is not a directory"),
    (["--oem-dir", "{d}/file/oem"], "--oem-dir: directory '{d}/file/oem' cannot be made: '{d}/file' is not a"),
    (["--aem-dir", "{d}/file"], "--aem-dir: directory '{d}/file' exists and is not a directory"),
    (["--oem", "{d}"], "--oem {d}: is a directory, not a file"),
    (["--aem", "{d}"], "--aem {d}: is a directory, not a file"),
    (["--oem", "{d}/oem/leader.oem", "--oem-dir", "{d}/oem"], "--oem-dir and --oem would both write"),
    (["--aem", "{d}/a/follower-1.aem", "--aem-dir", "{d}/a"], "--aem-dir and --aem would both write"),
    (["--oem", "{d}/t.csv"], "--oem and --out would both write"),
], ids=["oem-dir-file", "oem-dir-under-file", "aem-dir-file", "oem-dir", "aem-dir", "oem-in-oem-dir",
        "aem-in-aem-dir", "oem-is-out"])
def test_bad_output_paths_are_refused_before_the_solve(tmp_path, capsys, options, message):
    (tmp_path / "file").write_text("a file")
    options = [o.format(d=tmp_path) for o in options]
    assert simulate_command(tmp_path, *options) == 2
    assert message.format(d=tmp_path) in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["file", "s.toml"]  # refused before the solve: no CSV, no folder
