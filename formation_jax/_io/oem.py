"""CCSDS Orbit Ephemeris Messages (OEM, KVN text): inertial states exchanged with other tools in a standard format.

An OEM (CCSDS 502.0-B-2, "Orbit Data Messages", November 2009: message version 2.0; every keyword written here is
kept by 502.0-B-3, April 2023, whose section numbers are cited below) is the format flight-dynamics tools (GMAT,
Orekit, STK, ...) read ephemerides from: a header, then a metadata block and an ephemeris data block, one line
``EPOCH X Y Z X_DOT Y_DOT Z_DOT`` per state. This module writes what a simulation produced, states in ECI (EME2000)
in metres and m/s at times ``t`` seconds after a UTC epoch, as such messages:

- **A formation in one file, or one file per spacecraft.** ``formation-jax simulate --oem FILE.oem`` writes the
  layout of ``shared/spec/scenario.md``: one file, one segment per spacecraft (OBJECT_NAME ``leader``,
  ``follower-0``, ...; :func:`write_formation_oem`), which NDM readers such as ``ccsds-ndm`` read segment by
  segment. The standard itself makes an OEM "a plain text file consisting of orbit data for a single object"
  (502.0-B-3 5.1.3), and strict single-object readers (the ``oem`` package: "OBJECT_NAME not fixed in OEM")
  refuse that file; for them :func:`write_oems` writes one single-segment file per spacecraft and
  :func:`write_oem` one (both public: ``formation_jax.write_oems``, ``formation_jax.write_oem``).
- **Units and frame.** Data lines are in km and km/s (502.0-B-3 7.7.2.1; km = m / 1000), ``CENTER_NAME = EARTH``,
  ``REF_FRAME = EME2000``, ``TIME_SYSTEM = UTC``, ``OBJECT_NAME = OBJECT_ID =`` the spacecraft's name.
- **Numbers.** Each value is written in floating-point notation with 16 significant digits (``%.15e``), the most
  the standard allows (a mantissa of "no more than 16 decimal digits", 502.0-B-3 7.5.7): the value read back is the
  float64 written to within half a unit in the 16th digit.
- **Epochs.** ``YYYY-MM-DDThh:mm:ss.ffffff``, computed exactly as ``epoch + round(t * 1e6)`` integer microseconds,
  so there is no floating-point drift along a long ephemeris; times that coincide at that resolution are refused
  (an ephemeris must be strictly ordered). The mapping is plain calendar arithmetic, without leap seconds: an
  ephemeris whose span crosses one labels the states after it one second ahead of true UTC.
- **Comments.** ``COMMENT`` lines go right after ``CCSDS_OEM_VERS``, the only place the standard allows them in the
  header (502.0-B-3 table 5-2, 7.8.9).
- **Validation first, then atomic files.** Every input is checked before anything is written (a ``ValueError``
  names what is wrong); each file is written through :func:`formation_jax._io.atomic.atomic_open`, so it appears
  complete or not at all.

Pure numpy and the standard library, so exporting needs no JAX.
"""

from __future__ import annotations

import datetime
import os
import pathlib
import re
from collections.abc import Iterable, Sequence

import numpy as np

from .atomic import atomic_open

OEM_VERSION = "2.0"
CENTER_NAME = "EARTH"
REF_FRAME = "EME2000"
TIME_SYSTEM = "UTC"

_NAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9_.+-]| (?=[A-Za-z0-9_.+-]))*")
"""A spacecraft name: letters, digits, ``_ . + -`` and single inner blanks, starting with a letter or a digit. Safe
as a KVN value (no ``=``, no line breaks, no leading, trailing or repeated blanks, which 502.0-B-3 7.5.9 folds) and
as a file name (no path separators, not ``.`` or ``..``)."""

_TEXT = re.compile(r"[ -~]*")
"""Printable ASCII on one line: the character set of a KVN message."""


def _utc(value, what: str) -> datetime.datetime:
    """``value`` as a naive datetime in UTC; a naive or non-UTC datetime is refused (its instant would be a guess)."""
    if not isinstance(value, datetime.datetime):
        raise ValueError(f"{what} must be a datetime.datetime, got {type(value).__name__}")
    offset = value.utcoffset()
    if offset is None:
        raise ValueError(f"{what} {value.isoformat()} is naive; give it tzinfo=datetime.timezone.utc")
    if offset != datetime.timedelta(0):
        raise ValueError(f"{what} {value.isoformat()} is not in UTC (offset {offset}); convert it with "
                         ".astimezone(datetime.timezone.utc)")
    return value.replace(tzinfo=None)


def _iso(moment: datetime.datetime) -> str:
    """``YYYY-MM-DDThh:mm:ss.ffffff`` (502.0-B-3 7.5.10); ``isoformat`` pads the year to four digits."""
    return moment.isoformat(timespec="microseconds")


def _text(value, what: str, *, free: bool = False) -> str:
    """A one-line printable ASCII value, non-empty and without surrounding blanks unless ``free`` (a comment, whose
    white space is significant, 502.0-B-3 7.8.5)."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a str, got {type(value).__name__}")
    if not _TEXT.fullmatch(value):
        raise ValueError(f"{what} {value!r} must be printable ASCII on one line")
    if not free and (not value or value != value.strip()):
        raise ValueError(f"{what} {value!r} must be non-empty, without leading or trailing blanks")
    return value


def _name(value, what: str) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ValueError(f"{what} {value!r} is not a valid spacecraft name: use letters, digits, '_', '.', '+', '-' "
                         "and single inner blanks, starting with a letter or digit")
    return value


def _name_key(name: str) -> str:
    """Names that a reader or a file system may not tell apart map to one key: 502.0-B-3 7.5.9 makes ``_`` equal
    to a blank in text values, and case-insensitive file systems fold case."""
    return name.replace("_", " ").casefold()


def _epochs(epoch: datetime.datetime, t_s) -> list[str]:
    """The epoch strings of ``epoch + t`` for each ``t`` in ``t_s``, exact to the microsecond."""
    start = _utc(epoch, "epoch")
    t = np.asarray(t_s)
    if t.dtype.kind not in "fiu":
        raise ValueError(f"t_s must be real numbers, got dtype {t.dtype}")
    t = t.astype(np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t_s must have shape (T,) with T >= 1, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"t_s must be finite; entries {np.flatnonzero(~np.isfinite(t)).tolist()[:5]} are not")
    micro = [round(float(x) * 1e6) for x in t]
    bad = [i for i in range(len(micro) - 1) if micro[i + 1] <= micro[i]]
    if bad:
        i = bad[0]
        raise ValueError(f"t_s must increase by at least a microsecond at each step (epochs are written to the "
                         f"microsecond): t_s[{i}] = {t[i]!r}, t_s[{i + 1}] = {t[i + 1]!r}")
    try:
        return [_iso(start + datetime.timedelta(microseconds=m)) for m in micro]
    except OverflowError as err:
        raise ValueError(f"epoch + t_s leaves the datetime range (years 1 to 9999): t_s spans "
                         f"[{t[0]!r}, {t[-1]!r}] s") from err


def _states_km(name: str, r, v, n_times: int) -> np.ndarray:
    """``[r, v] / 1000`` as (T, 6) float64 [km, km/s], after checking shapes and finiteness."""
    columns = []
    for label, value in (("r", r), ("v", v)):
        a = np.asarray(value)
        if a.dtype.kind not in "fiu":
            raise ValueError(f"object {name!r}: {label} must be real numbers, got dtype {a.dtype}")
        if a.shape != (n_times, 3):
            raise ValueError(f"object {name!r}: {label} must have shape (T, 3) = ({n_times}, 3) to match t_s, "
                             f"got {a.shape}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            rows = np.flatnonzero(~np.all(np.isfinite(a), axis=1)).tolist()
            raise ValueError(f"object {name!r}: {label} must be finite; rows {rows[:5]} are not")
        columns.append(a / 1000.0)
    return np.concatenate(columns, axis=1)


def _header(originator, comments, creation_date, version: str = f"CCSDS_OEM_VERS = {OEM_VERSION}") -> list[str]:
    """The header lines: ``version`` (the message's ``CCSDS_xxx_VERS`` line), the comments, CREATION_DATE and
    ORIGINATOR (the order of 502.0-B-3 table 5-2 and 504.0-B-2 table 4-2)."""
    originator = _text(originator, "originator")
    if isinstance(comments, str):
        raise ValueError("comments must be a sequence of lines, not a str")
    lines = [_text(c, f"comments[{i}]", free=True) for i, c in enumerate(comments)]
    if creation_date is None:
        created = datetime.datetime.now(datetime.UTC).replace(tzinfo=None, microsecond=0)
    else:
        created = _utc(creation_date, "creation_date")
    return [version, *(f"COMMENT {c}" for c in lines), f"CREATION_DATE = {_iso(created)}", f"ORIGINATOR = {originator}"]


def _message(header: list[str], name: str, epochs: list[str], states: np.ndarray) -> str:
    lines = [*header, "", "META_START", f"OBJECT_NAME = {name}", f"OBJECT_ID = {name}", f"CENTER_NAME = {CENTER_NAME}",
             f"REF_FRAME = {REF_FRAME}", f"TIME_SYSTEM = {TIME_SYSTEM}", f"START_TIME = {epochs[0]}",
             f"STOP_TIME = {epochs[-1]}", "META_STOP", ""]
    lines += [stamp + "".join(f" {x:.15e}" for x in row) for stamp, row in zip(epochs, states.tolist(), strict=True)]
    return "\n".join(lines) + "\n"


def _write(path, text: str) -> None:
    with atomic_open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(text)


def _file(path, what: str = "path") -> None:
    """Refuse a ``path`` that names an existing directory (before anything is written)."""
    try:
        is_dir = pathlib.Path(path).is_dir()
    except TypeError as err:
        raise ValueError(f"{what} must be a str or os.PathLike, got {type(path).__name__}") from err
    if is_dir:
        raise ValueError(f"{what} {os.fspath(path)!r} is a directory, not a file")


def _directory(directory) -> pathlib.Path:
    """``directory`` as a path that is a directory or can be made one: refused where it, or the nearest of its
    parents that exists, is something else (a file), before anything is written."""
    try:
        path = pathlib.Path(directory)
    except TypeError as err:
        raise ValueError(f"directory must be a str or os.PathLike, got {type(directory).__name__}") from err
    for place in (path, *path.parents):
        if place.is_dir():
            break
        if place == path and place.exists():
            raise ValueError(f"directory {str(path)!r} exists and is not a directory")
        if place.exists():
            raise ValueError(f"directory {str(path)!r} cannot be made: {str(place)!r} is not a directory")
    return path


def _write_each(directory: pathlib.Path, texts: dict[str, str], suffix: str) -> list[pathlib.Path]:
    """Write ``texts[name]`` to ``directory / (name + suffix)`` for each name (the directory made if missing)."""
    os.makedirs(directory, exist_ok=True)
    paths = []
    for name, text in texts.items():
        path = directory / f"{name}{suffix}"
        _write(path, text)
        paths.append(path)
    return paths


def _named(objects, fields: str) -> list[tuple]:
    """Validate a sequence of ``(name, ...)`` tuples of the ``fields`` given (for messages, e.g. ``"name, r, v"``):
    non-empty, each a tuple of that length with a valid name, names unique beyond case and ``_`` versus blank."""
    arity = len(fields.split(","))
    try:
        objects = [] if isinstance(objects, (str, bytes)) else list(objects)
    except TypeError:
        objects = []
    if not objects:
        raise ValueError(f"objects must be a non-empty sequence of ({fields})")
    seen: dict[str, str] = {}
    out = []
    for i, item in enumerate(objects):
        if not isinstance(item, Sequence) or isinstance(item, str) or len(item) != arity:
            raise ValueError(f"objects[{i}] must be a ({fields}) {'triple' if arity == 3 else 'pair'}")
        name = _name(item[0], f"objects[{i}] name")
        key = _name_key(name)
        if key in seen:
            raise ValueError(f"objects[{i}] name {name!r} duplicates {seen[key]!r} (names must differ beyond case "
                             "and '_' versus blank)")
        seen[key] = name
        out.append((name, *item[1:]))
    return out


def write_oem(path: str | os.PathLike, *, epoch: datetime.datetime, t_s, name: str, r, v,
              originator: str = "formation-jax", comments: Iterable[str] = (),
              creation_date: datetime.datetime | None = None) -> None:
    """Write one spacecraft's ephemeris as a CCSDS Orbit Ephemeris Message (OEM, KVN text, 502.0-B-3) at ``path``.

    A single-object message, the form the standard defines (502.0-B-3 5.1.3) and that strict readers (the ``oem``
    package, GMAT, Orekit, STK) take: one segment of states at ``epoch + t_s``, ``CENTER_NAME = EARTH``,
    ``REF_FRAME = EME2000``, ``TIME_SYSTEM = UTC``, km and km/s with 16 significant digits (module docstring).
    For a whole formation, :func:`write_oems` (one such file per spacecraft) or
    :meth:`formation_jax.Trajectory.to_oems`.

    Args:
        path: the file to write (atomically: complete or not at all); its directory must exist.
        epoch: the timezone-aware UTC ``datetime`` of t = 0.
        t_s: (T,) seconds since ``epoch``, increasing by at least a microsecond per step.
        name: OBJECT_NAME and OBJECT_ID: letters, digits, ``_ . + -`` and single inner blanks.
        r: (T, 3) ECI (EME2000) position [m].
        v: (T, 3) ECI (EME2000) velocity [m/s].
        originator: ORIGINATOR.
        comments: ``COMMENT`` lines, placed right after the version line.
        creation_date: CREATION_DATE (aware UTC); the current time when None. Fixing it makes equal inputs give
            identical files.

    Raises:
        ValueError: an invalid input (naming it), before anything is written.

    Example:
        ```python
        import datetime
        import numpy as np
        import formation_jax as fj

        t = np.arange(3) * 60.0
        r = np.array([[7e6, 0.0, 0.0]]) + t[:, None] * [0.0, 7.5e3, 0.0]
        v = np.broadcast_to([0.0, 7.5e3, 0.0], (3, 3))
        fj.write_oem("sat.oem", epoch=datetime.datetime(2026, 6, 1, tzinfo=datetime.UTC), t_s=t, name="sat",
                     r=r, v=v)
        ```
    """
    _file(path)
    name = _name(name, "name")
    epochs = _epochs(epoch, t_s)
    states = _states_km(name, r, v, len(epochs))
    _write(path, _message(_header(originator, comments, creation_date), name, epochs, states))


def _objects(objects, epochs: list[str], header: list[str]) -> dict[str, str]:
    """Validate ``(name, r, v)`` triples; returns each spacecraft's message text (``header`` first) by name."""
    return {name: _message(header, name, epochs, _states_km(name, r, v, len(epochs)))
            for name, r, v in _named(objects, "name, r, v")}


def write_formation_oem(path: str | os.PathLike, *, epoch: datetime.datetime, t_s, objects: Iterable[tuple],
                        originator: str = "formation-jax", comments: Iterable[str] = (),
                        creation_date: datetime.datetime | None = None) -> None:
    """Write a formation as ONE OEM file with one segment per spacecraft, in the order of ``objects`` (the layout
    of ``formation-jax simulate --oem``, ``shared/spec/scenario.md``): one header, then for each ``(name, r, v)``
    a metadata block naming it and its data block on the common times ``epoch + t_s``.

    Readers that hold an OEM to a single object (502.0-B-3 5.1.3; the ``oem`` package) refuse such a file; readers
    of the whole NDM family read it segment by segment (``ccsds-ndm``: ``NdmIo().from_path(path).body.segment``).
    :func:`write_oems` writes the same states as one single-object file per spacecraft. Arguments as in
    :func:`write_oems`; the file is written atomically after every object is checked.
    """
    _file(path)
    epochs = _epochs(epoch, t_s)
    header = _header(originator, comments, creation_date)
    texts = _objects(objects, epochs, [])
    segments = [text.lstrip("\n") for text in texts.values()]
    _write(path, "\n".join(header) + "\n\n" + "\n".join(segments))


def write_oems(directory: str | os.PathLike, *, epoch: datetime.datetime, t_s, objects: Iterable[tuple],
               originator: str = "formation-jax", comments: Iterable[str] = (),
               creation_date: datetime.datetime | None = None) -> list[pathlib.Path]:
    """Write a formation as standard single-object OEM files, one per spacecraft: ``directory / f"{name}.oem"``.

    The standard makes an OEM a message for one object (502.0-B-3 5.1.3), so this, not the one-file formation of
    ``formation-jax simulate --oem``, is what strict readers (the ``oem`` package, flight-dynamics tools that load
    one ephemeris per spacecraft) take. Each file is what :func:`write_oem` writes for that spacecraft; all share
    one header (one CREATION_DATE), and their data lines are those of the formation file's segments, character for
    character. ``formation-jax simulate --oem-dir DIR`` and :meth:`formation_jax.Trajectory.to_oems` write the
    leader and every follower this way.

    Args:
        directory: where the files go; created (with its parents) if missing.
        epoch: the timezone-aware UTC ``datetime`` of t = 0.
        t_s: (T,) seconds since ``epoch``, common to every spacecraft, increasing by at least a microsecond per step.
        objects: a sequence of ``(name, r, v)``: ``r``, ``v`` (T, 3) ECI (EME2000) position [m] and velocity [m/s].
            Names as in :func:`write_oem`, unique also with ``_`` read as a blank and case folded (a reader, or a
            case-insensitive file system, would merge them).
        originator, comments, creation_date: as in :func:`write_oem`.

    Returns:
        The paths written, in the order of ``objects``.

    Raises:
        ValueError: an invalid input (naming it), or ``directory`` is an existing file: before anything is
            written. Each file is atomic on its own, the set is not.

    Example:
        ```python
        traj = fj.simulate(scenario)
        r_f, v_f = traj.eci_states()  # (T, n, 3)
        epoch = datetime.datetime.fromisoformat(scenario.orbit.epoch)  # "2026-06-01T00:00:00Z": aware, UTC
        fj.write_oems("oem", epoch=epoch, t_s=traj.t,
                      objects=[("leader", traj.r_l, traj.v_l), ("follower-0", r_f[:, 0], v_f[:, 0])])
        # or, for the whole formation: traj.to_oems("oem", scenario.orbit.epoch)
        ```
    """
    path = _directory(directory)
    epochs = _epochs(epoch, t_s)
    texts = _objects(objects, epochs, _header(originator, comments, creation_date))
    return _write_each(path, texts, ".oem")


def parse_epoch(text: str) -> datetime.datetime:
    """The UTC instant of an ISO 8601 string such as ``"2026-06-01T00:00:00Z"`` (an explicit offset is converted
    to UTC; a string without one is read as UTC).

    Raises:
        ValueError: not an ISO 8601 date and time.
    """
    when = datetime.datetime.fromisoformat(text)
    if when.tzinfo is None:
        return when.replace(tzinfo=datetime.UTC)
    return when.astimezone(datetime.UTC)
