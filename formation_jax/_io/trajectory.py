"""The result of a simulation: relative states on the output grid, and the trajectory CSV."""

from __future__ import annotations

import functools
import os

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int

from .atomic import atomic_open

CSV_HEADER = "follower,t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,q0,q1,q2,q3,wx_rad_s,wy_rad_s,wz_rad_s"


class Trajectory(eqx.Module):
    """Relative states of every follower at the output times.

    Axes: time first, then follower. ``t`` (T,) [s]; ``p`` (T, n, 3) relative position in LVLH [m];
    ``v`` (T, n, 3) its rate seen in LVLH [m/s]; ``q`` (T, n, 4) $q_{lb,fb}$, unit with $\\eta \\ge 0$;
    ``w`` (T, n, 3) $\\omega^{fb}_{lb,fb}$ [rad/s]. Leader: ``nu`` (T,) true anomaly [rad] (unwrapped),
    ``q_l`` (T, 4) $q_{l,lb}$, ``w_l`` (T, 3) $\\omega^{lb}_{i,lb}$ [rad/s], ``r_l``, ``v_l`` (T, 3) its ECI
    position [m] and velocity [m/s], ``omega_l`` (T, 3) LVLH's angular velocity in LVLH components [rad/s]
    ($\\dot\\nu e_h$ for a Keplerian leader; with ``perturbations.leader`` the true anomaly is the osculating one
    and LVLH the osculating frame). ``stats``: diffrax's solver
    statistics; ``q_norm`` (T, n): the norm of the integrated $q_{lb,fb}$ before normalisation (a
    drift diagnostic; ``q`` itself is normalised); ``result``: diffrax's result code (0 = success),
    meaningful with ``throw=False``.

    Closest approach, in continuous time (the minimum over the solver's dense output, not over the output grid:
    :mod:`formation_jax._solve.closest_approach`): ``min_separation_m`` (n,) each follower's smallest distance
    from the leader [m] and ``min_separation_t_s`` (n,) when; ``min_follower_separation_m`` (n, n) and
    ``min_follower_separation_t_s`` (n, n) the same between followers (``inf`` and ``nan`` on the diagonal).

    Flight software (``scenario.flight``; None without it: conventions.md, "Flight software"): ``mass_kg``,
    ``delta_v_m_s`` (T, n) each follower's mass and cumulative delta-v (firings and manoeuvres) [kg, m/s],
    ``wheel_speed_rad_s`` (T, n, W) its wheels' speeds; per control tick ``commanded_force_N`` (ticks, n, 3) the
    controller's force (LVLH) and ``thrust_on_time_s`` (ticks, n, J) what each thruster fired in the tick's window
    (clipped to the period, the propellant and the end of the run); ``tick_t_s`` (ticks,) the ticks' times, and there
    ``tick_mass_kg`` (ticks, n) and ``tick_wheel_speed_rad_s`` (ticks, n, W).
    """

    t: Float[Array, " T"]
    p: Float[Array, "T n 3"]
    v: Float[Array, "T n 3"]
    q: Float[Array, "T n 4"]
    w: Float[Array, "T n 3"]
    nu: Float[Array, " T"]
    q_l: Float[Array, "T 4"]
    w_l: Float[Array, "T 3"]
    r_l: Float[Array, "T 3"]
    v_l: Float[Array, "T 3"]
    omega_l: Float[Array, "T 3"]
    q_norm: Float[Array, "T n"]
    stats: dict
    result: Int[Array, ""]
    min_separation_m: Float[Array, " n"] | None = None
    min_separation_t_s: Float[Array, " n"] | None = None
    min_follower_separation_m: Float[Array, "n n"] | None = None
    min_follower_separation_t_s: Float[Array, "n n"] | None = None
    mass_kg: Float[Array, "T n"] | None = None
    delta_v_m_s: Float[Array, "T n"] | None = None
    wheel_speed_rad_s: Float[Array, "T n W"] | None = None
    commanded_force_N: Float[Array, "ticks n 3"] | None = None
    thrust_on_time_s: Float[Array, "ticks n J"] | None = None
    tick_t_s: Float[Array, " ticks"] | None = None
    tick_mass_kg: Float[Array, "ticks n"] | None = None
    tick_wheel_speed_rad_s: Float[Array, "ticks n W"] | None = None

    def to_actuators_csv(self, path: str | os.PathLike) -> None:
        """Write the flight software's ticks as a CSV (``simulate --actuators``): one row per follower per tick, with
        the header ``follower,tick,t_s,Fx_N,Fy_N,Fz_N,on_time_s_0,...,mass_kg,wheel_speed_rad_s_0,...``: the
        controller's force (LVLH) at the tick, each thruster's fired on-time in the tick's window, the mass and the
        wheel speeds at the tick (``%.17g``).

        Raises:
            ValueError: the trajectory has no control ticks (no ``[control] period_s``).
        """
        if self.tick_t_s is None or np.shape(self.tick_t_s)[0] == 0:
            raise ValueError("no control ticks to write: the scenario has no [control] period_s")
        t = np.asarray(self.tick_t_s)
        F, on = np.asarray(self.commanded_force_N), np.asarray(self.thrust_on_time_s)
        m, wh = np.asarray(self.tick_mass_kg), np.asarray(self.tick_wheel_speed_rad_s)
        K, n = m.shape
        J, W = on.shape[-1], wh.shape[-1]
        header = ",".join(["follower", "tick", "t_s", "Fx_N", "Fy_N", "Fz_N", *(f"on_time_s_{j}" for j in range(J)),
                           "mass_kg", *(f"wheel_speed_rad_s_{w}" for w in range(W))])
        cols = [np.repeat(np.arange(n), K)[:, None], np.tile(np.arange(K), n)[:, None], np.tile(t, n)[:, None],
                np.swapaxes(F, 0, 1).reshape(n * K, 3), np.swapaxes(on, 0, 1).reshape(n * K, J),
                m.T.reshape(n * K, 1), np.swapaxes(wh, 0, 1).reshape(n * K, W)]
        rows = np.concatenate(cols, axis=1)
        with atomic_open(path, "w") as fh:
            fh.write(header + "\n")
            for r in rows:
                fh.write(f"{int(r[0])},{int(r[1])}," + ",".join(f"{x:.17g}" for x in r[2:]) + "\n")

    def closest_approach_lines(self) -> list[str]:
        """The closest approaches as lines of text, one per follower (what the command prints)."""
        if self.min_separation_m is None:
            return []
        d, t = np.asarray(self.min_separation_m), np.asarray(self.min_separation_t_s)
        dff, tff = np.asarray(self.min_follower_separation_m), np.asarray(self.min_follower_separation_t_s)
        lines = []
        for i in range(self.num_followers):
            line = f"follower {i}: closest approach to the leader {d[i]:.6g} m at t = {t[i]:.6g} s"
            if self.num_followers > 1:
                j = int(np.argmin(np.where(np.arange(self.num_followers) == i, np.inf, dff[i])))
                line += f"; to follower {j}: {dff[i, j]:.6g} m at t = {tff[i, j]:.6g} s"
            lines.append(line)
        return lines

    @property
    def num_followers(self) -> int:
        return self.p.shape[-2]

    def eci_states(self) -> tuple[np.ndarray, np.ndarray]:
        """The followers' ECI positions and velocities (T, n, 3) [m, m/s] (conventions.md, "Epoch and inertial
        states"): $r_f = r_l + R_l^i p$, $v_f = v_l + R_l^i (v + \\omega_l\\times p)$, with LVLH the leader's
        (osculating) frame of ``r_l``, ``v_l``."""
        r_l, v_l = np.asarray(self.r_l), np.asarray(self.v_l)
        R_l_i = np.swapaxes(np.asarray(_lvlh_frames()(self.r_l, self.v_l)), -1, -2)  # (T, 3, 3): R_l^i
        p, v = np.asarray(self.p), np.asarray(self.v)
        dv = v + np.cross(np.asarray(self.omega_l)[:, None, :], p)
        return (r_l[:, None] + np.einsum("tij,tnj->tni", R_l_i, p),
                v_l[:, None] + np.einsum("tij,tnj->tni", R_l_i, dv))

    def follower_radius(self) -> np.ndarray:
        """$|r_f| = |r_l e_r + p|$ (T, n) [m]: each follower's distance from the Earth's centre."""
        r = np.linalg.norm(np.asarray(self.r_l), axis=-1)[:, None]
        return np.asarray(_follower_radius()(r, np.asarray(self.p)))

    def eci_attitudes(self) -> tuple[np.ndarray, np.ndarray]:
        """The inertial attitudes: the leader's $q_{i,lb}$ (T, 4) and the followers' $q_{i,fb}$ (T, n, 4), unit,
        scalar first, $\\eta \\ge 0$ (conventions.md, "Quaternions").

        $q_{i,lb} = q_{i,l} * q_{l,lb}$ and $q_{i,fb} = q_{i,lb} * q_{lb,fb}$, with $R(q_{i,l}) = R_l^i$ the LVLH frame
        of ``r_l``, ``v_l`` (the one :meth:`eci_states` uses), $q_{l,lb}$ = ``q_l`` and $q_{lb,fb}$ = ``q``. ECI is
        treated as EME2000 (conventions.md, "Epoch and inertial states")."""
        q_i_lb, q_i_fb = _eci_attitudes()(self.r_l, self.v_l, self.q_l, self.q)
        return np.asarray(q_i_lb), np.asarray(q_i_fb)

    def _names(self) -> list[str]:
        return ["leader", *(f"follower-{k}" for k in range(self.num_followers))]

    def _eci_objects(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """``(name, r, v)`` of the leader and every follower: what every OEM the trajectory writes holds."""
        r_f, v_f = self.eci_states()
        r = [np.asarray(self.r_l), *(r_f[:, k] for k in range(self.num_followers))]
        v = [np.asarray(self.v_l), *(v_f[:, k] for k in range(self.num_followers))]
        return list(zip(self._names(), r, v, strict=True))

    def _attitude_objects(self) -> list[tuple[str, np.ndarray]]:
        q_i_lb, q_i_fb = self.eci_attitudes()
        return list(zip(self._names(), [q_i_lb, *(q_i_fb[:, k] for k in range(self.num_followers))], strict=True))

    def to_oem(self, path: str | os.PathLike, epoch: str, *, comments=()) -> None:
        """Write the CCSDS OEM of ``shared/spec/scenario.md``: one file, one segment per spacecraft (``leader``,
        ``follower-0``, ...), ECI (EME2000) states in km and km/s at ``epoch`` (ISO 8601 UTC, the scenario's
        ``orbit.epoch``) plus the output times (:func:`formation_jax._io.oem.write_formation_oem`)."""
        from .oem import parse_epoch, write_formation_oem

        write_formation_oem(path, epoch=parse_epoch(epoch), t_s=np.asarray(self.t), objects=self._eci_objects(),
                            comments=comments)

    def to_oems(self, directory: str | os.PathLike, epoch: str, *, comments=()) -> list:
        """Write the standard single-object OEMs, one per spacecraft: ``directory/leader.oem``,
        ``directory/follower-0.oem``, ... (:func:`formation_jax.write_oems`; the directory is created if missing),
        holding exactly the states and epochs of :meth:`to_oem`'s segments. Returns the paths.

        Example:
            ```python
            traj = fj.simulate(scenario)
            traj.to_oems("oem", scenario.orbit.epoch)  # oem/leader.oem, oem/follower-0.oem, ...
            ```
        """
        from .oem import parse_epoch, write_oems

        return write_oems(directory, epoch=parse_epoch(epoch), t_s=np.asarray(self.t), objects=self._eci_objects(),
                          comments=comments)

    def to_aem(self, path: str | os.PathLike, epoch: str, *, comments=()) -> None:
        """Write a CCSDS AEM (504.0-B-2, KVN) of the inertial attitudes (:meth:`eci_attitudes`): one file, one
        segment per spacecraft (``leader``, ``follower-0``, ...), ``REF_FRAME_A = EME2000``, ``REF_FRAME_B =
        SC_BODY_1``, data lines ``EPOCH Q1 Q2 Q3 QC`` (the rotation from EME2000 to the body, scalar last: the
        vector part and then the scalar of $q_{i,b}$; :mod:`formation_jax._io.aem`), epochs as in :meth:`to_oem`."""
        from .aem import write_formation_aem
        from .oem import parse_epoch

        write_formation_aem(path, epoch=parse_epoch(epoch), t_s=np.asarray(self.t),
                            objects=self._attitude_objects(), comments=comments)

    def to_aems(self, directory: str | os.PathLike, epoch: str, *, comments=()) -> list:
        """:meth:`to_aem` as one single-segment AEM per spacecraft, ``directory/leader.aem``,
        ``directory/follower-0.aem``, ... (the directory is created if missing). Returns the paths."""
        from .aem import write_aems
        from .oem import parse_epoch

        return write_aems(directory, epoch=parse_epoch(epoch), t_s=np.asarray(self.t),
                          objects=self._attitude_objects(), comments=comments)

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write the trajectory CSV of ``shared/spec/scenario.md`` (one row per follower per time,
        full float64 precision, $\\eta \\ge 0$)."""
        q = np.asarray(self.q)
        q = np.where(q[..., :1] < 0.0, -q, q)  # already unit with eta >= 0 from simulate; keep it so
        write_csv(path, np.asarray(self.t), np.asarray(self.p), np.asarray(self.v), q, np.asarray(self.w))


def write_csv(path, t, p, v, q, w) -> None:
    """Write arrays t (T,), p, v, w (T, n, 3), q (T, n, 4) as the trajectory CSV."""
    T, n = p.shape[0], p.shape[1]
    with atomic_open(path, "w") as fh:
        fh.write(CSV_HEADER + "\n")
        for j in range(n):
            block = np.concatenate([t[:, None], p[:, j], v[:, j], q[:, j], w[:, j]], axis=1)
            for i in range(T):
                fh.write(f"{j}," + ",".join(repr(float(x)) for x in block[i]) + "\n")


def read_csv(path) -> dict[str, np.ndarray]:
    """Read a trajectory CSV back into arrays shaped like :class:`Trajectory` fields."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    with open(path) as fh:
        header = fh.readline().strip()
    if header != CSV_HEADER:
        raise ValueError(f"{path}: not a formation-jax trajectory CSV (header {header!r})")
    idx = data[:, 0].astype(int)
    n = int(idx.max()) + 1
    T = data.shape[0] // n
    blocks = data.reshape(n, T, -1)
    return {
        "t": blocks[0, :, 1],
        "p": np.transpose(blocks[:, :, 2:5], (1, 0, 2)),
        "v": np.transpose(blocks[:, :, 5:8], (1, 0, 2)),
        "q": np.transpose(blocks[:, :, 8:12], (1, 0, 2)),
        "w": np.transpose(blocks[:, :, 12:15], (1, 0, 2)),
    }


@functools.cache
def _follower_radius():
    """:func:`formation_jax._models.relative.translation.follower_radius` as one jitted program, kept by the commands
    (:mod:`formation_jax._programs`), built on first use so that ``_io`` imports no model when it is imported: called
    on arrays op by op, its square root alone would be lowered and looked up in the compilation cache by every warm
    ``simulate`` (0.05 to 0.1 s on 2 cores, MLIR's set-up included)."""
    import jax

    from .._models.relative.translation import follower_radius
    from .._programs import cached_program

    return cached_program(jax.jit(follower_radius), "trajectory.follower_radius")


@functools.cache
def _lvlh_frames():
    """:func:`formation_jax._orbit.kepler.lvlh_matrix` over the output times, as one kept program (as
    :func:`_follower_radius`): op by op, ``simulate --oem`` lowered seven single operations in every warm run."""
    import jax

    from .._orbit.kepler import lvlh_matrix
    from .._programs import cached_program

    return cached_program(jax.jit(jax.vmap(lvlh_matrix)), "trajectory.lvlh_frames")


def _inertial_attitudes(r_l, v_l, q_l, q):
    """$q_{i,lb}$ (T, 4) and $q_{i,fb}$ (T, n, 4) from the leader's ECI state, $q_{l,lb}$ and $q_{lb,fb}$."""
    import jax

    from .._math.quaternion import quat_canonical, quat_from_matrix, quat_multiply
    from .._orbit.kepler import lvlh_matrix

    R_l_i = jax.numpy.swapaxes(jax.vmap(lvlh_matrix)(r_l, v_l), -1, -2)  # R_l^i: LVLH components into ECI ones
    q_i_lb = quat_canonical(quat_multiply(quat_from_matrix(R_l_i), q_l))  # q_{i,l} * q_{l,lb}
    return q_i_lb, quat_canonical(quat_multiply(q_i_lb[:, None, :], q))  # q_{i,lb} * q_{lb,fb}


@functools.cache
def _eci_attitudes():
    """:func:`_inertial_attitudes` as one kept program (as :func:`_lvlh_frames`)."""
    import jax

    from .._programs import cached_program

    return cached_program(jax.jit(_inertial_attitudes), "trajectory.eci_attitudes")
