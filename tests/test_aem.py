"""CCSDS AEM export (``formation-jax simulate --aem``, ``--aem-dir``; formation_jax._io.aem): the files read back
with an independent KVN reader, and their quaternions are the rotations from EME2000 to each body computed here
independently of the package: from the leader's ECI states in the OEM, its attitude relative to LVLH, and the
followers' relative attitudes in the CSV, with the ADM's own quaternion-to-matrix formula.

The reader: ``ccsds-ndm`` (a test extra) tokenizes and splits an AEM 2.0 into its header and segments, but its
object builder fails on AEM 2.0 (``KeyError: 'quaternion_state'``) and would take the columns scalar first in the
absence of the 1.0 keyword QUATERNION_TYPE, which 2.0 removed. So the segments come from its KVN parser
(``tokenize``, ``dispatch_document``) and the columns are mapped here as 504.0-B-2 fixes them: ``EPOCH Q1 Q2 Q3 QC``.
"""

from __future__ import annotations

import datetime as dt
import os

import numpy as np
import pytest
from ccsds_ndm.kvn_parser import dispatch_document
from ccsds_ndm.kvn_tokenizer import KvLine, PackedDataLine, tokenize

from formation_jax._io.aem import write_aems, write_formation_aem
from formation_jax._io.trajectory import read_csv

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
"""tests/test_oem.py's scenario (one compilation per test process). The leader is held in LVLH ("lvlh" mode), so
its attitude relative to LVLH is the file's q_{l,lb} at every time and the expected attitudes need nothing but the
files: the leader's ECI states (OEM), that quaternion and the followers' q_{lb,fb} (CSV)."""
Q_L_LB = np.array([0.8, 0.2, -0.4, 0.4])
NAMES = ["leader", "follower-0", "follower-1"]
EPOCH = dt.datetime(2026, 6, 1)


@pytest.fixture(scope="module")
def command(tmp_path_factory):
    from formation_jax._cli.main import main

    d = tmp_path_factory.mktemp("aem")
    (d / "s.toml").write_text(SCENARIO)
    assert main(["simulate", str(d / "s.toml"), "--out", str(d / "t.csv"), "--no-plots", "--no-progress", "--oem",
                 str(d / "f.oem"), "--aem", str(d / "out" / "f.aem"), "--aem-dir", str(d / "aem")]) == 0
    return d


def read_aem(path):
    """(header {key: value}, [segment {meta: {key: value}, epochs: [datetime], q: (T, 4) [Q1, Q2, Q3, QC]}])."""
    doc = dispatch_document(tokenize(path.read_text(encoding="ascii")))
    header = {line.key: line.value for line in doc.header if isinstance(line, KvLine)}
    segments = []
    for segment in doc.segments:
        rows = [line.tokens for line in segment.data if isinstance(line, PackedDataLine)]
        segments.append(dict(meta={line.key: line.value for line in segment.meta if isinstance(line, KvLine)},
                             epochs=[dt.datetime.fromisoformat(row[0]) for row in rows],
                             q=np.array([[float(x) for x in row[1:]] for row in rows])))
    return header, segments


def adm_matrix(q):
    """The direction-cosine matrix of an ADM quaternion [Q1, Q2, Q3, QC] from A to B: v_B = M v_A,
    M = (qc^2 - |q|^2) I + 2 q q^T - 2 qc [q x]."""
    v, c = q[..., :3], q[..., 3]
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S = S - np.swapaxes(S, -1, -2)
    return ((c**2 - np.sum(v * v, axis=-1))[..., None, None] * np.eye(3) + 2.0 * v[..., :, None] * v[..., None, :]
            - 2.0 * c[..., None, None] * S)


def hamilton_matrix(q):
    """R(q) = I + 2 eta S(eps) + 2 S(eps)^2 of a scalar-first quaternion (conventions.md): R(q_{a,b}) = R^a_b."""
    eta, e = q[..., 0], q[..., 1:]
    S = np.zeros((*e.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -e[..., 2], e[..., 1], -e[..., 0]
    S = S - np.swapaxes(S, -1, -2)
    return np.eye(3) + 2.0 * eta[..., None, None] * S + 2.0 * S @ S


def expected_rotations(d):
    """R^b_i (T, 3, 3) of the leader and each follower, from the OEM and the CSV alone."""
    from ccsds_ndm.ndm_io import NdmIo

    leader = NdmIo().from_path(str(d / "f.oem")).body.segment[0]
    assert leader.metadata.object_name == "leader"
    rv = np.array([[s.x.value, s.y.value, s.z.value, s.x_dot.value, s.y_dot.value, s.z_dot.value]
                   for s in leader.data.state_vector])
    r, v = rv[:, :3], rv[:, 3:]
    h = np.cross(r, v)
    e_r = r / np.linalg.norm(r, axis=1, keepdims=True)
    e_h = h / np.linalg.norm(h, axis=1, keepdims=True)
    R_l_i = np.stack([e_r, np.cross(e_h, e_r), e_h], axis=1)  # rows: the LVLH axes in ECI; maps ECI into LVLH
    R_lb_i = hamilton_matrix(Q_L_LB).T @ R_l_i  # R^lb_l R^l_i
    q_lb_fb = read_csv(d / "t.csv")["q"]  # (T, n, 4)
    R_fb_i = [np.swapaxes(hamilton_matrix(q_lb_fb[:, k]), -1, -2) @ R_lb_i for k in range(q_lb_fb.shape[1])]
    return [R_lb_i, *R_fb_i]


def test_the_aem_reads_back_with_one_segment_per_spacecraft(command):
    header, segments = read_aem(command / "out" / "f.aem")
    assert header["CCSDS_AEM_VERS"] == "2.0" and header["ORIGINATOR"] == "formation-jax"
    t = read_csv(command / "t.csv")["t"]
    epochs = [EPOCH + dt.timedelta(seconds=float(x)) for x in t]
    assert [s["meta"]["OBJECT_NAME"] for s in segments] == NAMES
    for name, segment in zip(NAMES, segments, strict=True):
        assert segment["meta"] == {
            "OBJECT_NAME": name, "OBJECT_ID": name, "CENTER_NAME": "EARTH", "REF_FRAME_A": "EME2000",
            "REF_FRAME_B": "SC_BODY_1", "TIME_SYSTEM": "UTC", "START_TIME": "2026-06-01T00:00:00.000000",
            "STOP_TIME": "2026-06-01T00:05:00.000000", "ATTITUDE_TYPE": "QUATERNION"}  # no 1.0 keyword
        assert segment["epochs"] == epochs
        assert segment["q"].shape == (len(t), 4)
    text = (command / "out" / "f.aem").read_text(encoding="ascii")
    assert text.count("DATA_START") == text.count("DATA_STOP") == 3


def test_the_quaternions_rotate_eme2000_into_each_body(command):
    _, segments = read_aem(command / "out" / "f.aem")
    for name, segment, R_b_i in zip(NAMES, segments, expected_rotations(command), strict=True):
        q = segment["q"]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15, err_msg=name)
        assert np.all(q[:, 3] >= 0.0), name  # QC >= 0, the package's sign
        np.testing.assert_allclose(adm_matrix(q), R_b_i, rtol=0, atol=1e-12, err_msg=name)
        # read scalar first, the same four numbers are the package's q_{i,b}: R(q_{i,b}) = R^i_b (conventions.md)
        q_i_b = np.concatenate([q[:, 3:], q[:, :3]], axis=1)
        np.testing.assert_allclose(hamilton_matrix(q_i_b), np.swapaxes(R_b_i, 1, 2), rtol=0, atol=1e-12,
                                   err_msg=name)
    # the followers' attitudes differ from the leader's: the composition is exercised, not an identity
    assert np.max(np.abs(segments[1]["q"] - segments[0]["q"])) > 0.1


def test_aem_dir_files_are_the_formation_file_s_segments(command):
    assert sorted(os.listdir(command / "aem")) == sorted(f"{n}.aem" for n in NAMES)
    header, segments = read_aem(command / "out" / "f.aem")
    text = (command / "out" / "f.aem").read_text(encoding="ascii")
    head, _, body = text.partition("META_START")
    for name, segment in zip(NAMES, segments, strict=True):
        mine = (command / "aem" / f"{name}.aem").read_text(encoding="ascii")
        assert mine.startswith(head)  # one header, one CREATION_DATE
        assert "META_START" + mine.partition("META_START")[2] in text  # the formation file's segment, verbatim
        their_header, (theirs,) = read_aem(command / "aem" / f"{name}.aem")
        assert their_header == header and theirs["meta"] == segment["meta"]
        np.testing.assert_array_equal(theirs["q"], segment["q"])


Q = np.tile([0.5, 0.5, 0.5, 0.5], (3, 1))
T_S = np.arange(3) * 10.0
UTC = dt.datetime(2026, 6, 1, tzinfo=dt.UTC)
NAN_Q = Q.copy()
NAN_Q[1, 2] = np.nan


@pytest.mark.parametrize("objects, match", [
    ([("a", Q * 1.001)], r"'a': q must be unit quaternions \(to 1e-09\); rows \[0, 1, 2\]"),
    ([("a", Q[:, :3])], r"'a': q must have shape \(T, 4\) = \(3, 4\)"),
    ([("a", Q[:2])], r"q must have shape"),
    ([("a", NAN_Q)], r"'a': q must be finite; rows \[1\]"),
    ([("a", Q.astype(complex))], "real numbers"),
    ([("a", Q), ("A", Q)], "duplicates 'a'"),
    ([("a/b", Q)], "not a valid spacecraft name"),
    ([("a", Q, Q)], r"objects\[0\] must be a \(name, q\) pair"),
    ([], "non-empty sequence of"),
], ids=["not-unit", "three-columns", "short", "nan", "complex", "duplicate", "name", "triple", "empty"])
def test_bad_attitudes_are_refused_before_anything_is_written(tmp_path, objects, match):
    with pytest.raises(ValueError, match=match):
        write_formation_aem(tmp_path / "f.aem", epoch=UTC, t_s=T_S, objects=objects)
    with pytest.raises(ValueError, match=match):
        write_aems(tmp_path / "aem", epoch=UTC, t_s=T_S, objects=objects)
    assert os.listdir(tmp_path) == []


def test_the_sign_is_qc_positive_and_a_file_in_the_way_is_refused(tmp_path):
    q = np.tile([-0.8, 0.2, -0.4, 0.4], (3, 1))  # eta < 0
    paths = write_aems(tmp_path / "aem", epoch=UTC, t_s=T_S, objects=[("a", q)])
    _, (segment,) = read_aem(paths[0])
    np.testing.assert_array_equal(segment["q"], np.tile([-0.2, 0.4, -0.4, 0.8], (3, 1)))  # -q, scalar last
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="exists and is not a directory"):
        write_aems(tmp_path / "file", epoch=UTC, t_s=T_S, objects=[("a", Q)])
    with pytest.raises(ValueError, match="is a directory, not a file"):
        write_formation_aem(tmp_path / "aem", epoch=UTC, t_s=T_S, objects=[("a", Q)])
