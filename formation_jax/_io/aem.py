"""CCSDS Attitude Ephemeris Messages (AEM, KVN text): inertial attitudes exchanged with other tools.

An AEM (CCSDS 504.0-B-2, "Attitude Data Messages": message version 2.0) is the attitude counterpart of the
OEM (:mod:`formation_jax._io.oem`, whose epochs, names, header, validation and atomic writing this module shares): a
header, then per segment a metadata block and a data block ``DATA_START`` ... ``DATA_STOP`` with one line
``EPOCH Q1 Q2 Q3 QC`` per attitude.

**The quaternion convention.** Version 2.0 of the ADM fixes what version 1.0 declared per segment: the keywords
``ATTITUDE_DIR`` (A2B / B2A) and ``QUATERNION_TYPE`` (FIRST / LAST) are gone (a 2.0 reader refuses them), the
rotation always goes from ``REF_FRAME_A`` to ``REF_FRAME_B``, and the scalar part comes last (``Q1 Q2 Q3 QC``).
The rotation "from A to B" maps the A-components of a vector to its B-components, $v_B = M(q) v_A$ with the
direction-cosine matrix of the ADM's quaternion (scalar $q_c$ = QC, vector part $\\mathbf{q}$ = (Q1, Q2, Q3))

$M(q) = (q_c^2 - |\\mathbf{q}|^2) I + 2\\,\\mathbf{q}\\mathbf{q}^T - 2 q_c S(\\mathbf{q})$

(Orekit reads the four numbers the same way: ``Rotation(QC, Q1, Q2, Q3)`` as the frame transformation from the
external frame to the body). The package's quaternion of the body relative to the inertial
frame, $q_{i,b} = [\\eta, \\epsilon]$ (Hamilton, $R(q_{i,b}) = R^i_b$ maps body components into inertial ones;
conventions.md), has $R(q_{i,b})^T = R^b_i = M([\\epsilon, \\eta])$. So with ``REF_FRAME_A = EME2000`` and
``REF_FRAME_B = SC_BODY_1`` the data line holds exactly $[\\epsilon_1, \\epsilon_2, \\epsilon_3, \\eta]$ of
$q_{i,b}$: the same numbers, the scalar moved to the end. Written with $\\eta = QC \\ge 0$, as the package's other
files, and 16 significant digits (``%.15e``).

**Metadata.** ``OBJECT_NAME = OBJECT_ID =`` the spacecraft's name, ``CENTER_NAME = EARTH``, ``REF_FRAME_A =
EME2000`` (the package's inertial frame, conventions.md "Epoch and inertial states"), ``REF_FRAME_B = SC_BODY_1``
(the spacecraft's body frame: the leader's $F_{lb}$, a follower's $F_{fb}$), ``TIME_SYSTEM = UTC``,
``START_TIME`` / ``STOP_TIME``, ``ATTITUDE_TYPE = QUATERNION``.

**One file or one per spacecraft.** :func:`write_formation_aem` writes one segment per spacecraft in one file (as
``--oem`` does for states); :func:`write_aems` one file per spacecraft, for readers that take one object per message.
"""

from __future__ import annotations

import datetime
import os
import pathlib
from collections.abc import Iterable

import numpy as np

from .oem import (
    CENTER_NAME,
    REF_FRAME,
    TIME_SYSTEM,
    _directory,
    _epochs,
    _file,
    _header,
    _named,
    _write,
    _write_each,
)

AEM_VERSION = "2.0"
BODY_FRAME = "SC_BODY_1"
UNIT_TOLERANCE = 1e-9
"""How far from 1 a quaternion's norm may be: the package's are unit to rounding; anything further is not an
attitude (the numbers are written as given, not renormalised)."""


def _quaternions(name: str, q, n_times: int) -> np.ndarray:
    """``q`` (T, 4) scalar first as the data columns (T, 4) ``[Q1, Q2, Q3, QC]`` with ``QC >= 0``."""
    a = np.asarray(q)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"object {name!r}: q must be real numbers, got dtype {a.dtype}")
    if a.shape != (n_times, 4):
        raise ValueError(f"object {name!r}: q must have shape (T, 4) = ({n_times}, 4) to match t_s, got {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        rows = np.flatnonzero(~np.all(np.isfinite(a), axis=1)).tolist()
        raise ValueError(f"object {name!r}: q must be finite; rows {rows[:5]} are not")
    off = np.abs(np.linalg.norm(a, axis=1) - 1.0) > UNIT_TOLERANCE
    if np.any(off):
        rows = np.flatnonzero(off).tolist()
        raise ValueError(f"object {name!r}: q must be unit quaternions (to {UNIT_TOLERANCE:g}); rows {rows[:5]} "
                         "are not")
    a = np.where(a[:, :1] < 0.0, -a, a)  # q and -q are one attitude; files use eta >= 0
    return np.concatenate([a[:, 1:], a[:, :1]], axis=1)


def _segment(name: str, epochs: list[str], columns: np.ndarray) -> str:
    lines = ["META_START", f"OBJECT_NAME = {name}", f"OBJECT_ID = {name}", f"CENTER_NAME = {CENTER_NAME}",
             f"REF_FRAME_A = {REF_FRAME}", f"REF_FRAME_B = {BODY_FRAME}", f"TIME_SYSTEM = {TIME_SYSTEM}",
             f"START_TIME = {epochs[0]}", f"STOP_TIME = {epochs[-1]}", "ATTITUDE_TYPE = QUATERNION", "META_STOP", "",
             "DATA_START"]
    lines += [stamp + "".join(f" {x:.15e}" for x in row) for stamp, row in zip(epochs, columns.tolist(), strict=True)]
    return "\n".join([*lines, "DATA_STOP"]) + "\n"


def _segments(objects, epochs: list[str]) -> dict[str, str]:
    return {name: _segment(name, epochs, _quaternions(name, q, len(epochs))) for name, q in _named(objects, "name, q")}


def _aem_header(originator, comments, creation_date) -> str:
    return "\n".join(_header(originator, comments, creation_date, f"CCSDS_AEM_VERS = {AEM_VERSION}")) + "\n\n"


def write_formation_aem(path: str | os.PathLike, *, epoch: datetime.datetime, t_s, objects: Iterable[tuple],
                        originator: str = "formation-jax", comments: Iterable[str] = (),
                        creation_date: datetime.datetime | None = None) -> None:
    """Write the attitudes of a formation as ONE AEM (KVN, 504.0-B-2) with one segment per spacecraft, in the order
    of ``objects`` (``formation-jax simulate --aem``).

    Args:
        path: the file to write (atomically); its directory must exist.
        epoch: the timezone-aware UTC ``datetime`` of t = 0.
        t_s: (T,) seconds since ``epoch``, common to every spacecraft, increasing by at least a microsecond per step.
        objects: a sequence of ``(name, q)``, ``q`` (T, 4) the package's quaternion $q_{i,b}$ of the body relative to
            EME2000, scalar first, unit (module docstring: written as ``Q1 Q2 Q3 QC`` with ``QC >= 0``). Names as
            in :func:`formation_jax.write_oem`, unique.
        originator, comments, creation_date: as in :func:`formation_jax.write_oem`.

    Raises:
        ValueError: an invalid input (naming it), before anything is written.
    """
    _file(path)
    epochs = _epochs(epoch, t_s)
    segments = _segments(objects, epochs)
    _write(path, _aem_header(originator, comments, creation_date) + "\n".join(segments.values()))


def write_aems(directory: str | os.PathLike, *, epoch: datetime.datetime, t_s, objects: Iterable[tuple],
               originator: str = "formation-jax", comments: Iterable[str] = (),
               creation_date: datetime.datetime | None = None) -> list[pathlib.Path]:
    """Write the attitudes of a formation as AEM files, one single-segment file per spacecraft,
    ``directory / f"{name}.aem"`` (``formation-jax simulate --aem-dir``); each holds the segment
    :func:`write_formation_aem` writes for it. Arguments as there; ``directory`` is created if missing (an existing
    file there is a ``ValueError``). Returns the paths, in the order of ``objects``."""
    where = _directory(directory)
    epochs = _epochs(epoch, t_s)
    header = _aem_header(originator, comments, creation_date)
    texts = {name: header + text for name, text in _segments(objects, epochs).items()}
    return _write_each(where, texts, ".aem")
