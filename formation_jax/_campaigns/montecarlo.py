r"""Batch Monte Carlo of dispersed formations: :func:`monte_carlo` and its :class:`MonteCarloResult`.

Every sample is an ordinary scenario (the nominal one with its followers' initial state, mass, inertia, the
drag coefficient and, with flight software, the thrusters and manoeuvres drawn as in
:mod:`formation_jax._campaigns.dispersion`), integrated with the package's vector field from 0 to the scenario's
duration at its tolerances; with a ``[control]`` section the controller closes the loop, as in
:func:`formation_jax.simulate`. Samples run in chunks of equal size (one compilation, bounded memory), each chunk
sharded over every device with ``jax.shard_map`` on a 1-D mesh (axis ``"samples"``): each device draws and
solves its own slice of sample indices, so the same code runs on one CPU, several GPUs, or several hosts after
``jax.distributed.initialize()``.

Two ways for the batch to meet the solver (``stepping``); the default, ``"auto"``, is decided by the scenario alone
(:func:`resolve_stepping`: ``"shared"`` for the relative model with a Keplerian leader, else ``"independent"``), never
by the sample count, so sample k's result does not depend on how many samples the campaign has:

- ``"independent"``: ``jax.vmap`` of ``simulate(..., throw=False)``; every sample keeps its own
  adaptive step sequence, exactly the steps it takes alone. A failing sample does not change the others at all,
  but it keeps the chunk's loop running until it stops (at the latest after ``max_steps`` steps).
- ``"shared"``: samples are taken in fixed **groups** of ``group`` consecutive indices (samples
  ``[g * group, (g + 1) * group)``, default :data:`DEFAULT_GROUP`); a group is one formation whose followers are all
  the group's followers (one leader, which is not dispersed), integrated by a single ``diffeqsolve`` with one step
  size for the group. The step controller's error norm is the **maximum over the group's samples** of each
  sample's RMS error norm (the norm ``simulate`` uses for one formation), so every sample meets the tolerances;
  samples only take more (smaller) steps than they would alone. Results agree with ``"independent"`` to the
  integration tolerance, not bit for bit (the groups are fixed by the sample index; the extra samples of a last,
  partial group are solved and dropped). A sample
  whose follower goes below the Earth's surface is frozen there (its position and velocity derivatives set to zero:
  below the surface only the drag is stiff, the attitude sees the same torques as at the surface), and non-finite
  samples are left out of the error norm, so one bad sample cannot stall its group; it is reported in ``status``,
  and only its group-mates' step sequence (not their accuracy) depends on it. Measured on 2 CPU cores, this is about 3
  times faster than ``"independent"`` (``benchmarks/montecarlo.py``).

Reproducibility. XLA compiles a different program for every batch shape, device count and CPU, and two programs
need not round identically, so the contract is stated per program:

- **Bit for bit** (by construction, tested): the same call on the same machine and software gives the same
  result, and sample k is the same whatever ``samples`` and whether the campaign ran at once or was interrupted and
  resumed from a checkpoint. Every chunk holds ``chunk`` samples *per device* whatever the sample count (a smaller
  campaign solves one whole chunk and keeps its first samples), so sample k is always solved by the same compiled
  program at the same position, and its lane of a ``vmap`` (or its group) does not depend on the lanes after the
  sample count.
- **To rounding** (tested to 1e-10 relative, measured 1e-15 to 1e-12): other device counts (the per-device
  program has the same shapes but is another executable), other chunk sizes, a sample re-run alone with
  ``simulate``, other machines and versions. An adaptive solver can turn a rounding difference into a different
  accept/reject decision; then the sample differs at the integration tolerance (rtol), never more.

Status codes (``MonteCarloResult.status``, one per sample): 0 = solved; 1 to 13 = diffrax's result code of a solve
that did not reach the end (``diffrax.RESULTS``: 1 = maximum steps reached, 10 = minimum step size reached, ...);
:data:`STATUS_NONFINITE` = a non-finite output; :data:`STATUS_BELOW_SURFACE` = a follower below the Earth's
surface (|r_f| < R_E) at an output time. Every output of a sample with a non-zero status is NaN, so no NaN is
unmarked; the drawn inputs are kept, so the sample can be re-run.

Memory: device memory holds at most three chunks (one being fetched, one solving, the next queued), whatever the
sample count; the host holds the campaign's per-sample arrays, :func:`host_bytes_per_sample` bytes per sample:
8 (37 n + T n) + 28 for n followers and T output times (T n for the position errors kept for the percentiles),
2.6 kB for 2 followers and 126 outputs, so 2.6 GB for 1e6 samples; a checkpoint holds the same on disk.

With flight software (``Scenario.flight``: sampled control, thrusters, wheels, manoeuvres, propellant; independent
stepping only, :func:`shared_stepping_refusal`), each sample also has its thrusters' maximum thrusts and directions
and its manoeuvres' $\Delta v$ as drawn (``max_thrust_N``, ``thruster_direction``, ``maneuver_dv_m_s``:
:mod:`formation_jax._campaigns.dispersion`), and the propellant it spent and its delta-v over the run
(``propellant_kg``, ``delta_v_m_s``); 8 (J n + 3 J n + 3 M n + 2 n) more bytes per sample for J thrusters and M
manoeuvres. A scenario without flight software has none of these fields (None) nor their ``.npz`` keys.

The minimum separation is the continuous-time closest approach, searched in every solver step's interpolant
(:mod:`formation_jax._solve.closest_approach`); the Earth-surface check uses the saved output grid
(``simulation.output_step_s``).
"""

from __future__ import annotations

import concurrent.futures
import math
import os
import sys
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from .._constants import R_EARTH
from .._io.npz import save_npz
from .._math.quaternion import quat_canonical
from .._models.params import model_params
from .._models.relative.dynamics import FormationState, ModelParams, formation_vector_field, initial_state
from .._models.relative.translation import follower_radius
from .._orbit.kepler import orbit_radius
from .._programs import cached_program, program_cache_directory
from .._scenario import Scenario, _require_x64, unused_dispersion
from .._solve.simulate import simulate
from .checkpoint import Checkpoint, fingerprint
from .dispersion import DrawnInputs, MonteCarlo, draw_inputs, sample_key, with_inputs

if TYPE_CHECKING:
    import diffrax

STATUS_NONFINITE = 100
"""Status of a sample whose solve reported success but whose outputs are not all finite."""
STATUS_BELOW_SURFACE = 101
"""Status of a sample with a follower below the Earth's surface at an output time."""
STEPPING = ("auto", "independent", "shared")
DEFAULT_CHUNK = 2048
"""Samples per device in one compiled batch: four shared-stepping groups. Each doubling from one group (512) took a
65536-sample campaign on 2 cores less time (half the chunk calls, checkpoint files, transfers and bookkeeping:
``benchmarks/README.md``); the price is that a campaign smaller than a chunk still solves a whole one (up to 4096
samples on 2 devices)."""
DEFAULT_GROUP = 512
"""Samples per shared step sequence with ``stepping="shared"``."""
AXIS = "samples"
"""Name of the mesh axis the samples are sharded over."""

_INPUT_NAMES = {  # MonteCarloResult field -> DrawnInputs field
    "initial_position_m": "position_m",
    "initial_velocity_m_s": "velocity_m_s",
    "initial_attitude": "attitude",
    "initial_angular_velocity_rad_s": "angular_velocity_rad_s",
    "drag_coefficient": "drag_coefficient",
    "mass_kg": "mass_kg",
    "inertia_kg_m2": "inertia_kg_m2",
    "leader_drag_area_m2": "leader_drag_area_m2",
}
_FLIGHT_INPUT_NAMES = ("max_thrust_N", "thruster_direction", "maneuver_dv_m_s")  # the same names in both
_FLIGHT_OUTPUTS = ("propellant_kg", "delta_v_m_s")
_STATS = ("mean", "std", "p5", "p50", "p95")


def status_message(code: int) -> str:
    """A short description of a status code."""
    import diffrax

    code = int(code)
    if code == 0:
        return "solved"
    if code == STATUS_NONFINITE:
        return "non-finite output"
    if code == STATUS_BELOW_SURFACE:
        return "follower below the Earth's surface"
    names = {int(getattr(diffrax.RESULTS, n)._value): n for n in diffrax.RESULTS._name_to_item}
    return names.get(code, f"code {code}").replace("_", " ")


class MonteCarloResult(eqx.Module):
    """Per-sample inputs and outputs of :func:`monte_carlo`, and the statistics over samples (numpy arrays).

    Axes: sample first (``S``), then follower (``n``); over time, time first (``T``).

    Drawn inputs: ``initial_position_m``, ``initial_velocity_m_s``, ``initial_angular_velocity_rad_s`` (S, n, 3),
    ``initial_attitude`` (S, n, 4) ($q_{lb,fb}$), ``drag_coefficient`` (S,), ``mass_kg`` (S, n),
    ``inertia_kg_m2`` (S, n, 3, 3), ``leader_drag_area_m2`` (S,). Final relative state (at the last output time):
    ``final_position_m``, ``final_velocity_m_s``, ``final_attitude`` ($\\eta \\ge 0$), ``final_angular_velocity_rad_s``.
    ``min_separation_m`` (S, n): the closest approach to the leader, the smallest $|p|$ in continuous time (over the
    solver's dense output, :mod:`formation_jax._solve.closest_approach`; up to 0.1 it was the smallest over the
    output times; the key keeps its name). ``status`` (S,): 0 = solved (module
    docstring); outputs of a sample with a non-zero status are NaN. ``num_steps`` (S,): solver steps.

    Over time: ``t`` (T,), ``nominal_position_m`` (T, n, 3) (the undispersed scenario), and the mean, standard
    deviation and 5/50/95 percentiles over the solved samples of the position error $|p - p_{nominal}|$ [m]:
    ``position_error_mean_m`` ... ``position_error_p95_m`` (T, n). ``seed``; ``keep_out_radius_m`` (NaN: none);
    ``stepping``; ``group`` (samples per shared step sequence; 0 for independent stepping).

    With flight software only (None without): the drawn hardware ``max_thrust_N`` (S, n, J), ``thruster_direction``
    (S, n, J, 3, body), ``maneuver_dv_m_s`` (S, n, M, 3, each in its manoeuvre's frame), padded as
    ``Scenario.flight.hardware``; and the outputs ``propellant_kg`` (S, n), the mass spent over the run (the mass at
    t = 0 less the mass at the last output time), and ``delta_v_m_s`` (S, n), the cumulative delta-v at the last
    output time (``Trajectory.delta_v_m_s``), NaN for a sample with a non-zero status.
    """

    t: np.ndarray
    nominal_position_m: np.ndarray
    initial_position_m: np.ndarray
    initial_velocity_m_s: np.ndarray
    initial_attitude: np.ndarray
    initial_angular_velocity_rad_s: np.ndarray
    drag_coefficient: np.ndarray
    mass_kg: np.ndarray
    inertia_kg_m2: np.ndarray
    leader_drag_area_m2: np.ndarray
    final_position_m: np.ndarray
    final_velocity_m_s: np.ndarray
    final_attitude: np.ndarray
    final_angular_velocity_rad_s: np.ndarray
    min_separation_m: np.ndarray
    status: np.ndarray
    num_steps: np.ndarray
    position_error_mean_m: np.ndarray
    position_error_std_m: np.ndarray
    position_error_p5_m: np.ndarray
    position_error_p50_m: np.ndarray
    position_error_p95_m: np.ndarray
    seed: int = eqx.field(static=True)
    keep_out_radius_m: float = eqx.field(static=True, default=math.nan)
    stepping: str = eqx.field(static=True, default="independent")
    group: int = eqx.field(static=True, default=0)
    max_thrust_N: np.ndarray | None = None
    thruster_direction: np.ndarray | None = None
    maneuver_dv_m_s: np.ndarray | None = None
    propellant_kg: np.ndarray | None = None
    delta_v_m_s: np.ndarray | None = None

    @property
    def samples(self) -> int:
        return int(self.status.shape[0])

    @property
    def num_followers(self) -> int:
        return int(self.mass_kg.shape[1])

    @property
    def failures(self) -> int:
        """Number of samples with a non-zero status."""
        return int(np.count_nonzero(self.status))

    @property
    def keep_out_violations(self) -> int | None:
        """Solved samples with a follower closer than ``keep_out_radius_m`` to the leader (None: no radius)."""
        if math.isnan(self.keep_out_radius_m):
            return None
        return int(np.count_nonzero(np.any(self.min_separation_m < self.keep_out_radius_m, axis=1)))

    def final_position_error_m(self) -> np.ndarray:
        """(S, n): $|p(T) - p_{nominal}(T)|$ (NaN for failed samples)."""
        return np.linalg.norm(self.final_position_m - self.nominal_position_m[-1], axis=-1)

    def inputs(self, k: int) -> DrawnInputs:
        """The drawn inputs of sample ``k`` (JAX arrays)."""
        names = {**_INPUT_NAMES, **{f: f for f in _FLIGHT_INPUT_NAMES if getattr(self, f) is not None}}
        return DrawnInputs(**{name: jnp.asarray(getattr(self, field)[k]) for field, name in names.items()})

    def member_scenario(self, scenario: Scenario, k: int) -> Scenario:
        """Sample ``k`` as an ordinary scenario (``scenario`` is the nominal one): ``simulate`` it to re-run it."""
        return with_inputs(scenario, self.inputs(k))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as a numpy array: the keys of the ``.npz`` file (a field that is None, none)."""
        out = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if value is None:
                continue
            out[name] = np.asarray(value) if not isinstance(value, str) else np.asarray(value, dtype="U")
        return out

    def to_npz(self, path: str | os.PathLike) -> None:
        """Write every field to an uncompressed ``.npz`` (readable by ``np.load``), deterministically: the same
        result gives the same bytes (fixed entry order and timestamps, unlike ``np.savez``)."""
        save_npz(path, self.arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> MonteCarloResult:
        """Read a file written by :meth:`to_npz`."""
        with np.load(path) as data:
            kw = {k: data[k] for k in data.files}
        kw["seed"] = int(kw["seed"])
        kw["keep_out_radius_m"] = float(kw["keep_out_radius_m"])
        kw["stepping"] = str(kw["stepping"])
        kw["group"] = int(kw["group"]) if "group" in kw else 0
        if "leader_drag_area_m2" not in kw:  # written before the leader's drag area was a drawn input
            kw["leader_drag_area_m2"] = np.full(kw["status"].shape, np.nan)
        return cls(**kw)

    def summary(self) -> str:
        """A plain-text table: samples, failures, keep-out violations, final position error and separation (and
        with flight software the propellant spent and the delta-v)."""
        S, n = self.samples, self.num_followers
        ok = self.status == 0
        how = self.stepping + (f" in groups of {self.group}" if self.stepping == "shared" else "")
        lines = [f"Monte Carlo: {S} samples (seed {self.seed}, stepping {how}), {n} follower(s), "
                 f"{float(self.t[-1]):g} s"]
        lines.append(f"failures (status != 0): {self.failures}")
        for code in np.unique(self.status[~ok]):
            lines.append(f"  status {int(code)} ({status_message(code)}): {int(np.sum(self.status == code))}")
        if self.keep_out_violations is not None:
            lines.append(f"keep-out violations (min separation < {self.keep_out_radius_m:g} m): "
                         f"{self.keep_out_violations} of {int(np.sum(ok))} solved")
        rows = [("final position error [m]", self.final_position_error_m()[ok]),
                ("min separation [m]", self.min_separation_m[ok])]
        if self.propellant_kg is not None:
            rows += [("propellant [kg]", self.propellant_kg[ok]), ("delta-v [m/s]", self.delta_v_m_s[ok])]
        head = (f"{'follower':>8} {'quantity':<26} {'mean':>11} {'std':>11} {'p5':>11} {'p50':>11} {'p95':>11} "
                f"{'max':>11}")
        lines += ["", head, "-" * len(head)]
        for j in range(n):
            for label, xs in rows:
                x = xs[:, j]
                if x.size == 0:
                    vals = [math.nan] * 6
                else:
                    vals = [np.mean(x), np.std(x), *np.percentile(x, [5, 50, 95]), np.max(x)]
                lines.append(f"{j:>8} {label:<26} " + " ".join(f"{v:>11.4g}" for v in vals))
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Solving one chunk


class _Solved(eqx.Module):
    """Relative states of a batch, sample axis first: p (S, T, n, 3) at the output times; v, w (S, T', n, 3) and
    q (S, T', n, 4) at the output times (independent stepping, T' = T) or at the last one alone (shared, T' = 1:
    what a campaign keeps of them, and a non-finite state stays non-finite to the end)."""

    p: jax.Array
    v: jax.Array
    q: jax.Array
    w: jax.Array
    r_l: jax.Array  # (S, T): the leader's distance from the Earth's centre
    min_separation: jax.Array  # (S, n): closest approach to the leader, continuous time
    result: jax.Array  # (S,)
    num_steps: jax.Array  # (S,)
    propellant: jax.Array | None = None  # (S, n), with flight software: the mass spent
    delta_v: jax.Array | None = None  # (S, n), with flight software: the cumulative delta-v at the end


def _solve_independent(scenario: Scenario, inputs: DrawnInputs, solver, max_steps) -> _Solved:
    def one(inp):
        tr = simulate(with_inputs(scenario, inp), solver=solver, max_steps=max_steps, throw=False)
        flight = {}
        if scenario.flight is not None:
            flight = dict(propellant=tr.mass_kg[0] - tr.mass_kg[-1], delta_v=tr.delta_v_m_s[-1])
        return _Solved(p=tr.p, v=tr.v, q=tr.q, w=tr.w, r_l=jnp.linalg.norm(tr.r_l, axis=-1),
                       min_separation=tr.min_separation_m, result=tr.result, num_steps=tr.stats["num_steps"],
                       **flight)

    return jax.vmap(one)(inputs)


def _batched_formation(scenario: Scenario, inputs: DrawnInputs) -> tuple[Scenario, ModelParams]:
    """The chunk as one formation: its S x n followers in sample-major order, one leader."""
    f = scenario.followers
    S, n = inputs.mass_kg.shape

    def flat(x):
        return x.reshape((S * n,) + x.shape[2:])

    def tile(x):
        return jnp.broadcast_to(x, (S,) + x.shape).reshape((S * n,) + x.shape[1:])

    followers = eqx.tree_at(
        lambda g: (g.mass_kg, g.inertia_kg_m2, g.drag_area_m2, g.constant_force_lvlh_N, g.constant_torque_body_Nm,
                   g.position_m, g.velocity_m_s, g.attitude, g.angular_velocity_rad_s),
        f,
        (flat(inputs.mass_kg), flat(inputs.inertia_kg_m2), tile(f.drag_area_m2), tile(f.constant_force_lvlh_N),
         tile(f.constant_torque_body_Nm), flat(inputs.position_m), flat(inputs.velocity_m_s), flat(inputs.attitude),
         flat(inputs.angular_velocity_rad_s)),
    )
    big = eqx.tree_at(lambda s: s.followers, scenario, followers)
    prm = model_params(big)
    # the drag coefficient is per sample: B = C_d A / m, as model_params computes it
    cd = jnp.repeat(inputs.drag_coefficient, n)
    prm = eqx.tree_at(lambda m: m.ballistic, prm, cd * followers.drag_area_m2 / followers.mass_kg)
    return big, prm


def _follower_leaves(y: FormationState):
    return (y.p, y.v, y.q, y.w)


def _solve_shared(scenario: Scenario, inputs: DrawnInputs, solver, max_steps) -> _Solved:
    # traced only: a campaign whose chunk program is read back from the cache imports no diffrax
    import diffrax

    from .._solve.closest_approach import wrap
    from .._solve.integrate import closest_approach
    from .._solve.ode import output_times, result_code

    S, n = inputs.mass_kg.shape
    big, prm = _batched_formation(scenario, inputs)
    p_orbit = prm.p_orbit

    def vector_field(t, y: FormationState, args):
        dy = formation_vector_field(t, y, args)
        # freeze a sample whose follower is below the Earth's surface: its derivatives are zero, so its error estimate
        # is zero and it cannot shrink its group's step. The translation alone: below the surface only the drag is
        # stiff (module docstring). A 0/1 factor rather than jnp.where: the select made the whole solve 11 % slower
        # (benchmarks/README.md); a derivative that is already non-finite stays so (0 * inf is NaN), and a non-finite
        # sample is left out of the error norm instead (r_f^2 > R_E^2 is False for NaN)
        r_l = orbit_radius(p_orbit, prm.e, y.nu)
        r_f2 = (r_l + y.p[:, 0]) ** 2 + y.p[:, 1] ** 2 + y.p[:, 2] ** 2
        alive = jnp.all((r_f2 > R_EARTH**2).reshape(S, n), axis=1)
        alive_f = jnp.repeat(alive, n)[:, None].astype(dy.p.dtype)
        return eqx.tree_at(lambda d: (d.p, d.v), dy, (dy.p * alive_f, dy.v * alive_f))

    count = 1 + 4 + 3 + n * (3 + 3 + 4 + 3)  # elements of one sample's own FormationState

    def norm(err: FormationState):
        # per-sample RMS of the scaled error (what simulate's rms norm gives for that sample alone), max over samples
        leader = jnp.sum(err.nu**2) + jnp.sum(err.q_l**2) + jnp.sum(err.w_l**2)
        per = sum(jnp.sum(x.reshape(S, -1) ** 2, axis=1) for x in _follower_leaves(err))
        rms = jnp.sqrt((leader + per) / count)
        return jnp.max(jnp.where(jnp.isfinite(rms), rms, 0.0))

    sc = big
    ts = output_times(sc)
    y0, field, controller = initial_state(sc, prm), vector_field, diffrax.PIDController(
        rtol=sc.simulation.rtol, atol=sc.simulation.atol, norm=norm)
    plant, extra, inner = (lambda y: y), (lambda y: ()), solver
    if scenario.flight is not None:  # the ticks, commands and burns are the group's own events: one loop for it
        y0, field, controller, inner = _shared_loop(scenario, inputs, prm, y0, vector_field, controller, solver)
        plant, extra = (lambda s: s[0]), (lambda s: (s[1].spent, s[1].delta_v))
    # the closest approach of every follower to the leader (no pairs across samples)
    tracking = wrap(inner, lambda y: (plant(y).p, plant(y).v), S * n, between_followers=False)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        tracking,
        t0=jnp.zeros_like(sc.simulation.duration_s),
        t1=sc.simulation.duration_s,
        dt0=None,
        y0=y0,
        args=(prm, sc.control),
        # what the campaign keeps: p and the leader's anomaly at every output, the rest at the last one (saving every
        # state at every output cost 10 % of the solve)
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=lambda t, y, args: (plant(y).p, plant(y).nu)),
                                    diffrax.SubSaveAt(ts=ts[-1:], fn=lambda t, y, args: (
                                        plant(y).v, plant(y).q, plant(y).w, *extra(y)))],
                              solver_state=True),
        stepsize_controller=controller,
        max_steps=sc.simulation.max_steps if max_steps is None else max_steps,
        throw=False,
    )
    (p, nu), (v, q, w, *flight) = sol.ys

    def per_sample(x):  # (T, S n, k) -> (S, T, n, k)
        T = x.shape[0]
        return jnp.moveaxis(x.reshape((T, S, n) + x.shape[2:]), 1, 0)

    spent = {} if not flight else dict(propellant=flight[0][-1].reshape(S, n), delta_v=flight[1][-1].reshape(S, n))
    return _Solved(p=per_sample(p), v=per_sample(v), q=per_sample(quat_canonical(q)), w=per_sample(w),
                   r_l=jnp.broadcast_to(orbit_radius(p_orbit, prm.e, nu), (S,) + nu.shape),
                   min_separation=jnp.sqrt(closest_approach(sol).d2).reshape(S, n),
                   result=jnp.broadcast_to(result_code(sol), (S,)),
                   num_steps=jnp.broadcast_to(sol.stats["num_steps"], (S,)), **spent)


def _shared_loop(scenario: Scenario, inputs: DrawnInputs, prm, y0, vector_field, controller, solver):
    """What :func:`_solve_shared` integrates with flight software without thrusters or wheels
    (:func:`shared_stepping_refusal`): the control ticks, the commands' starts and the manoeuvres (at their scenario
    times, whatever their drawn $\\Delta v$) are events of every sample at once, so the group's one solve steps to
    them as one formation does (:mod:`formation_jax._flight.loop`), with the group's error norm (on the plant's
    state) and frozen samples as without flight software. Returns the initial state (after the events at
    $t = 0$), the vector field, the step-size controller and the solver of the loop."""
    import diffrax

    from .._flight.loop import EventClip, FlightSolver, Loop
    from .._solve.closest_approach import stage_loop_for
    from .._solve.ode import DEFAULT_SOLVER
    from .._solve.simulate import RELATIVE_HOOKS

    S, n = inputs.mass_kg.shape

    def tile(x):  # (n, ...) -> (S n, ...), sample-major as the followers
        return jnp.broadcast_to(x, (S,) + x.shape).reshape((S * n,) + x.shape[1:])

    hw = jax.tree.map(tile, scenario.flight.hardware)
    if inputs.maneuver_dv_m_s is not None:  # each sample's drawn burns
        dv = inputs.maneuver_dv_m_s.reshape((S * n,) + hw.maneuver_dv_m_s.shape[1:])
        hw = eqx.tree_at(lambda h: h.maneuver_dv_m_s, hw, dv)
    loop = Loop(eqx.tree_at(lambda f: f.hardware, scenario.flight, hw), *RELATIVE_HOOKS)
    state0, _ = loop.process(jnp.zeros((), y0.p.dtype), (y0, loop.initial_memory(S * n, y0.p.dtype)),
                             (prm, scenario.control))
    plant_norm = controller.norm
    controller = EventClip(diffrax.PIDController(rtol=controller.rtol, atol=controller.atol,
                                                 norm=lambda e: plant_norm(e[0])), loop)
    inner = FlightSolver(stage_loop_for(DEFAULT_SOLVER() if solver is None else solver, None), loop)
    return state0, loop.field(vector_field), controller, inner


def _chunk_outputs(scenario: Scenario, inputs: DrawnInputs, s: _Solved, nominal_p) -> dict[str, jax.Array]:
    def all_finite(x):
        return jnp.all(jnp.isfinite(x), axis=tuple(range(1, x.ndim)))

    finite = all_finite(s.p) & all_finite(s.v) & all_finite(s.q) & all_finite(s.w)
    if s.propellant is not None:
        finite = finite & all_finite(s.propellant) & all_finite(s.delta_v)
    r_f = follower_radius(s.r_l[..., None], s.p)  # (S, T, n)
    below = jnp.any(r_f < R_EARTH, axis=(1, 2))
    result = s.result.astype(jnp.int32)
    status = jnp.where(result != 0, result,
                       jnp.where(~finite, STATUS_NONFINITE, jnp.where(below, STATUS_BELOW_SURFACE, 0)))
    bad = status != 0

    def mark(x):
        return jnp.where(bad.reshape((-1,) + (1,) * (x.ndim - 1)), jnp.nan, x)

    out = {field: getattr(inputs, name) for field, name in _INPUT_NAMES.items()}
    out.update(
        final_position_m=mark(s.p[:, -1]),
        final_velocity_m_s=mark(s.v[:, -1]),
        final_attitude=mark(s.q[:, -1]),
        final_angular_velocity_rad_s=mark(s.w[:, -1]),
        min_separation_m=mark(s.min_separation),
        position_error_m=mark(jnp.linalg.norm(s.p - nominal_p, axis=-1)),
        status=status,
        num_steps=s.num_steps.astype(jnp.int64),
    )
    if inputs.max_thrust_N is not None:
        out.update({name: getattr(inputs, name) for name in _FLIGHT_INPUT_NAMES})
        out.update(propellant_kg=mark(s.propellant), delta_v_m_s=mark(s.delta_v))
    return out


@eqx.filter_jit
def _run_chunk(scenario: Scenario, dispersion, seed, nominal_p, start, mesh: Mesh, per_device: int, stepping: str,
               group: int, solver, max_steps):
    """Samples ``start + i`` for ``i < per_device * devices``, sharded over ``mesh``: each device draws and solves
    its own ``per_device`` consecutive indices (whole groups of ``group`` with shared stepping)."""

    def local(scenario, dispersion, seed, nominal_p, start):
        dev = jax.lax.axis_index(AXIS).astype(start.dtype)
        ks = start + dev * per_device + jnp.arange(per_device, dtype=start.dtype)
        inputs = jax.vmap(lambda k: draw_inputs(scenario, dispersion, sample_key(seed, k)))(ks)
        if stepping == "independent":
            solved = _solve_independent(scenario, inputs, solver, max_steps)
        else:  # whole groups, one after the other, each its own step sequence
            grouped = jax.tree.map(lambda x: x.reshape((per_device // group, group) + x.shape[1:]), inputs)
            solved = jax.lax.map(lambda i: _solve_shared(scenario, i, solver, max_steps), grouped)
            solved = jax.tree.map(lambda x: x.reshape((per_device,) + x.shape[2:]), solved)
        return _chunk_outputs(scenario, inputs, solved, nominal_p)

    return jax.shard_map(local, mesh=mesh, in_specs=P(), out_specs=P(AXIS), check_vma=False)(
        scenario, dispersion, seed, nominal_p, start)


_run_chunk_cached = cached_program(_run_chunk, "monte_carlo_chunk")


START_TIMEOUT_S = 3600
"""How long the processes of a distributed campaign wait for each other at the start (the slowest one's
compilation of the chunk's program included)."""


_STARTS = [0]


def _start_together(args) -> None:
    """Several processes: compile the chunk's program in each (its kept program where the cache is on), then wait
    for every process at a barrier of the coordination service. The devices' first collective (the CPU's Gloo
    context) waits for its peers only 30 s, which a process that compiles for longer than another (a cold cache
    on a loaded host) exceeds: measured on two loopback processes on 2 cores, the campaign failed with
    "Gloo context initialization failed: DEADLINE_EXCEEDED" where one took 37 s of compilation."""
    from jax._src import distributed

    _run_chunk_cached.precompile(*args)
    client = distributed.global_state.client
    if client is not None:  # a barrier's name is used once: the campaign's number in this process
        _STARTS[0] += 1
        client.wait_at_barrier(f"formation_jax_monte_carlo_start_{_STARTS[0]}", START_TIMEOUT_S * 1000)


def _to_host(x: jax.Array) -> np.ndarray:
    if jax.process_count() > 1:  # a global array spread over hosts: gather it on every host
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _statistics(err_T: np.ndarray, ok: np.ndarray, shape: tuple) -> dict[str, np.ndarray]:
    """Mean, std and percentiles over the solved samples of the position errors ``err_T`` (T n, S): one row per
    output time and follower, the samples contiguous along it (what ``np.percentile`` partitions fastest; the
    sample-major layout took five times longer at 65536 samples)."""
    e = err_T if ok.all() else err_T[:, ok]
    if e.shape[1] == 0:
        nan = np.full(shape, np.nan)
        return {s: nan for s in _STATS}
    # a few rows at a time: each row's reductions are the same, but the temporaries stay small (one 66 MB
    # temporary for 126 outputs x 65536 samples took 1 s of fresh pages at times, against 30 ms); the blocks on two
    # threads (numpy's partition releases the GIL: 0.1 s against 0.2 s at 65536 samples on two cores; on one, the
    # same time as a loop), the same numbers
    mean, std, pct = np.empty(e.shape[0]), np.empty(e.shape[0]), np.empty((3, e.shape[0]))
    rows = 8

    def block(lo):
        b = e[lo:lo + rows]
        mean[lo:lo + rows], std[lo:lo + rows] = b.mean(axis=1), b.std(axis=1)
        pct[:, lo:lo + rows] = np.percentile(b, [5.0, 50.0, 95.0], axis=1, overwrite_input=True)

    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(block, range(0, e.shape[0], rows)))
    p5, p50, p95 = pct.reshape((3,) + shape)
    return {"mean": mean.reshape(shape), "std": std.reshape(shape), "p5": p5, "p50": p50, "p95": p95}


def shared_stepping_refusal(scenario: Scenario) -> str | None:
    """Why ``stepping="shared"`` cannot solve ``scenario`` (``None`` when it can): a group is one formation of the
    relative model (seed 002 eqs. 30-31) around one undispersed leader, with events (flight software's ticks,
    commands, manoeuvres) common to the group."""
    if scenario.simulation.model != "relative":
        return (f'stepping="shared" integrates the relative model; simulation.model = '
                f'"{scenario.simulation.model}" needs stepping="independent"')
    if scenario.perturbations.perturbs_leader:
        return ('stepping="shared" integrates one leader for a whole group of samples; with perturbations.leader '
                "each sample's leader has its own drag (use stepping=\"independent\")")
    hw = None if scenario.flight is None else scenario.flight.hardware
    if hw is not None and (hw.thrusters or hw.wheels):
        return ('stepping="shared" steps a whole group to its events: each sample\'s thruster pulses and wheel limits '
                'would end the group\'s steps (thousands per tick); thrusters and wheels need stepping="independent"')
    return None


def resolve_stepping(scenario: Scenario, stepping: str = "auto") -> str:
    """The stepping a campaign of ``scenario`` uses: ``"auto"`` is ``"shared"`` (about 3 times faster per sample,
    ``benchmarks/montecarlo.py``) wherever the scenario allows it (:func:`shared_stepping_refusal`), else
    ``"independent"``. Decided by the scenario alone, never by the sample count.

    Raises:
        ValueError: an unknown ``stepping``, or ``"shared"`` for a scenario it cannot solve.
    """
    if stepping not in STEPPING:
        raise ValueError(f"stepping must be one of {', '.join(STEPPING)}, got {stepping!r}")
    refusal = shared_stepping_refusal(scenario)
    if stepping == "auto":
        return "independent" if refusal else "shared"
    if stepping == "shared" and refusal:
        raise ValueError(refusal)
    return stepping


def _chunk_layout(samples: int, chunk: int | None, stepping: str, group: int | None, n_devices: int):
    """(samples per device per chunk, group, chunks): fixed by ``chunk``, ``stepping`` and ``group`` alone, so
    that every sample is solved by the same per-device program at the same position whatever the sample count and
    the device count (the reproducibility contract, module docstring). The default group is
    :data:`DEFAULT_GROUP`, or the chunk when that is smaller."""
    per_device = DEFAULT_CHUNK if chunk is None else int(chunk)
    if per_device < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    if stepping == "shared":
        group = min(DEFAULT_GROUP, per_device) if group is None else int(group)
        if group < 1:
            raise ValueError(f"group must be >= 1, got {group}")
        per_device = -(-per_device // group) * group
    else:
        group = 0
    return per_device, group, -(-samples // (per_device * n_devices))


_PER_SAMPLE = (*_INPUT_NAMES, "final_position_m", "final_velocity_m_s", "final_attitude",
               "final_angular_velocity_rad_s", "min_separation_m", "status", "num_steps", *_FLIGHT_INPUT_NAMES,
               *_FLIGHT_OUTPUTS)  # the last five with flight software only


def host_bytes_per_sample(result: MonteCarloResult) -> int:
    """Host memory that one sample of ``result`` costs while :func:`monte_carlo` runs: its per-sample fields plus
    the position errors over time kept for the percentiles (8 bytes x outputs x followers)."""
    per = sum(np.asarray(getattr(result, f)).dtype.itemsize * int(np.prod(np.shape(getattr(result, f))[1:]))
              for f in _PER_SAMPLE if getattr(result, f) is not None)
    return per + 8 * int(np.prod(result.nominal_position_m.shape[:2]))


def monte_carlo(scenario: Scenario, *, samples: int | None = None, seed: int | None = None,
                chunk: int | None = None, progress: bool = True, stepping: str = "auto",
                group: int | None = None,
                solver: diffrax.AbstractSolver | None = None, max_steps: int | None = None,
                montecarlo: MonteCarlo | None = None, devices: Any = None,
                checkpoint: str | os.PathLike | None = None, restart: bool = False,
                keep_checkpoint: bool = False) -> MonteCarloResult:
    """Run a batch Monte Carlo of ``scenario``'s dispersions (its ``[montecarlo]`` section).

    Sample $k$ draws from ``jax.random.fold_in(jax.random.key(seed), k)`` (:mod:`formation_jax._campaigns.dispersion`)
    and is solved at a position fixed by $k$, ``chunk`` and ``group`` alone, so it is the same bit for bit whatever
    ``samples`` and however often the campaign was interrupted and resumed (module docstring, "Reproducibility").
    Each sample is integrated like :func:`formation_jax.simulate` with ``throw=False`` (closed loop when the
    scenario has a controller); a sample that fails gets a non-zero ``status`` and NaN outputs, and the others are
    unaffected.

    Args:
        scenario: the nominal scenario, with a ``[montecarlo]`` section (or pass ``montecarlo``).
        samples, seed: default from ``[montecarlo]``.
        chunk: samples **per device** in one compiled batch (default :data:`DEFAULT_CHUNK`, 2048, whatever
            ``samples``: a smaller campaign still solves one whole chunk and keeps its first samples). Device memory
            holds at most three chunks (one being fetched, one solving, the next queued); one compilation per chunk
            size.
        progress: show a progress bar over the chunks (tqdm).
        stepping: ``"auto"`` (default: ``"shared"`` wherever the scenario allows it, :func:`resolve_stepping`),
            ``"independent"`` or ``"shared"`` (module docstring). The result's ``stepping`` is the one used.
        group: with shared stepping, samples per shared step sequence (default :data:`DEFAULT_GROUP`, 512, or the
            chunk if smaller); the chunk is rounded up to whole groups. Sample k's result depends on ``group`` (at
            the tolerance level).
        solver: a diffrax solver; default ``diffrax.Tsit5()``.
        max_steps: solver step limit per sample; default ``simulation.max_steps``.
        montecarlo: a :class:`formation_jax.MonteCarlo` overriding ``scenario.montecarlo``.
        devices: the devices to shard over; default ``jax.devices()`` (all devices of all processes).
        checkpoint: a directory for the finished chunks (created if missing; one process only). Each chunk is
            written there durably as it finishes, and the same call run again (after a crash, a kill, a
            preemption) reads the finished chunks back instead of solving them, prints
            ``resuming: N of M samples already done`` to stderr, and returns exactly what an uninterrupted run
            returns. A directory holding another campaign's chunks (a changed scenario or option,
            :mod:`formation_jax._campaigns.checkpoint`) raises :class:`formation_jax.CheckpointMismatch`.
        restart: discard whatever ``checkpoint`` holds and start afresh.
        keep_checkpoint: keep the checkpoint directory after success (default: removed once the result is
            complete; the command keeps it until its ``.npz`` is written, then removes it).

    Returns:
        :class:`MonteCarloResult`.

    Raises:
        ValueError: no ``[montecarlo]`` section, ``samples < 1``, ``chunk < 1``, a bad seed, ``stepping`` or
            ``group``; ``checkpoint`` with several processes; a mismatching checkpoint (``CheckpointMismatch``);
            a thruster or manoeuvre dispersion above zero where no follower has that hardware (naming the key);
            ``stepping="shared"`` for a scenario with flight software.
        equinox.EquinoxRuntimeError: the nominal scenario itself cannot be integrated.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import formation_jax as fj
        >>> sc = fj.scenario_from_dict({"followers": [{}], "simulation": {"duration_s": 600.0},
        ...                             "montecarlo": {"samples": 8, "dispersion": {"position_m": [1.0, 1.0, 1.0]}}})
        >>> mc = fj.monte_carlo(sc, chunk=8, progress=False)
        >>> mc.final_position_m.shape, int(mc.failures)
        ((8, 1, 3), 0)
    """
    return _monte_carlo(**locals())  # every argument above, by name


class SolvedSamples(NamedTuple):
    """What a campaign knows once every sample is solved, before its statistics: the output times, the nominal
    positions (T, n, 3), and per sample the final positions (S, n, 3) and the status (S,), as in
    :class:`MonteCarloResult`."""

    t: np.ndarray
    nominal_position_m: np.ndarray
    final_position_m: np.ndarray
    status: np.ndarray


def _monte_carlo(scenario: Scenario, *, samples, seed, chunk, progress, stepping, group, solver, max_steps, montecarlo,
                 devices, checkpoint, restart, keep_checkpoint,
                 solved: Callable[[SolvedSamples], None] | None = None) -> MonteCarloResult:
    """:func:`monte_carlo`, which also calls ``solved`` (if given) once every sample is solved, before the
    statistics: the montecarlo command starts drawing the final-position scatter there, which needs none."""
    _require_x64()
    mc = scenario.montecarlo if montecarlo is None else montecarlo
    if mc is None:
        raise ValueError("the scenario has no [montecarlo] section (add one, or pass montecarlo=...)")
    samples = mc.samples if samples is None else int(samples)
    seed = mc.seed if seed is None else int(seed)
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if not 0 <= seed < 2**63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed}")
    unused = unused_dispersion(scenario.flight, mc.dispersion)
    if unused is not None:
        raise ValueError(": ".join(unused))
    asked = stepping
    stepping = resolve_stepping(scenario, stepping)
    if group is not None and stepping != "shared":
        raise ValueError("group is for shared stepping only" + ("" if asked == stepping else
                         f' (stepping="auto" is "independent" here: {shared_stepping_refusal(scenario)})'))
    devices = jax.devices() if devices is None else list(devices)
    per_device, group, n_chunks = _chunk_layout(samples, chunk, stepping, group, len(devices))
    chunk = per_device * len(devices)
    mesh = Mesh(np.asarray(devices), (AXIS,))

    store = None
    if checkpoint is not None:
        if jax.process_count() > 1:
            raise ValueError("checkpoint is for a single process (with jax.distributed, checkpoint per process "
                             "is not supported)")
        # not the sample count: a chunk is stored whole (its samples past the count too), so a campaign can
        # also be extended, resuming from the chunks it shares with a smaller one
        options = {"seed": seed, "chunk_per_device": per_device, "stepping": stepping,
                   "group": group, "solver": repr(solver), "max_steps": max_steps}
        store = Checkpoint(checkpoint, *fingerprint((scenario, mc), options, devices), restart=restart)
    done = {} if store is None else store.done(n_chunks, chunk)

    dispersion = mc.dispersion
    seed_arr = np.int64(seed)

    def chunk_args(nominal_p, start):  # what _run_chunk takes for the chunk of samples start, start + 1, ...
        return (scenario, dispersion, seed_arr, nominal_p, start, mesh, per_device, stepping, group, solver,
                max_steps)

    warm = None
    if n_chunks > len(done) and jax.process_count() == 1 and program_cache_directory() is not None:
        # the commands, with both caches on: compile the chunk's program in the background while the nominal
        # trajectory is traced, compiled and solved (XLA compiles without the GIL: two programs on two cores). The
        # chunk is traced first, alone: tracing holds the GIL, so two programs traced at once take as long as both
        shape = (scenario.simulation.num_outputs, scenario.followers.count, 3)
        traced = threading.Event()  # set by precompile once traced, or once it gave up
        warm = threading.Thread(target=_run_chunk_cached.precompile, daemon=True,
                                args=chunk_args(jax.ShapeDtypeStruct(shape, jnp.float64), np.int64(0)),
                                kwargs={"traced": traced})
        warm.start()
        traced.wait()
    nominal = simulate(scenario, solver=solver, max_steps=max_steps)
    nominal_p = nominal.p
    if warm is not None:
        warm.join()
    if jax.process_count() > 1:
        # several processes (jax.distributed): pass host values, the same on every process, so that jit treats
        # them as replicated over the global mesh
        scenario, dispersion, nominal_p = jax.tree.map(np.asarray, (scenario, dispersion, nominal_p))
        if n_chunks > len(done):
            _start_together(chunk_args(nominal_p, np.int64(0)))

    def dispatch(c):  # one chunk handed to the devices, which solve it while this thread goes on (below)
        return _run_chunk_cached(*chunk_args(nominal_p, np.int64(c * chunk)))

    def fetch(queued):  # waits for that chunk: its outputs on the host
        if jax.process_count() > 1:
            return {k: _to_host(v) for k, v in queued.items()}
        return jax.device_get(queued)  # every field's copy started at once

    def take(c):
        return min(chunk, samples - c * chunk)

    already = sum(take(c) for c in done)
    if done:
        print(f"resuming: {already} of {samples} samples already done", file=sys.stderr, flush=True)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples, initial=already, desc="monte carlo", unit="sample")
    out: dict[str, np.ndarray] = {}
    err_shape = tuple(nominal_p.shape[:2])  # (T, n)
    err_T = np.empty((math.prod(err_shape), samples))  # position errors, one row per output time and follower

    def place(c, part):
        if not out:  # one array per field for the whole campaign, filled chunk by chunk (no joining copy)
            out.update({k: np.empty((samples,) + v.shape[1:], v.dtype) for k, v in part.items()
                        if k != "position_error_m"})
        lo, k_c = c * chunk, take(c)
        for k, v in part.items():
            if k == "position_error_m":
                err_T[:, lo:lo + k_c] = v[:k_c].reshape(k_c, -1).T
            else:
                out[k][lo:lo + k_c] = v[:k_c]

    for c, part in done.items():
        place(c, part)
    todo = [c for c in range(n_chunks) if c not in done]
    # the next chunk is always handed to the devices before this thread waits for one, so the devices go from one
    # chunk to the next without waiting for this thread to fetch, place and report the last one and to dispatch
    # another (about 20 ms a chunk on two CPU cores, a fifth of a chunk's solve: benchmarks/README.md). On the CPU
    # such a call returns once the devices take it: at once on idle devices, else when the chunk before it is
    # done. A second thread writes the checkpoint files (each is written whole and synced to disk: waiting, mostly)
    failed: list[BaseException] = []

    def keep(c, part):  # after a failed write no later chunk is written: the files on disk stay a prefix
        if not failed:
            try:
                store.save(c, part)
            except BaseException as err:
                failed.append(err)

    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as writer_thread:
        queued = [dispatch(c) for c in todo[:2]]
        for i, c in enumerate(todo):
            part = fetch(queued.pop(0))
            if failed:  # a checkpoint that cannot be written stops the campaign, as soon as it is known
                break
            if i + 2 < len(todo):
                queued.append(dispatch(todo[i + 2]))
            if store is not None:
                writer_thread.submit(keep, c, part)
            place(c, part)
            if bar is not None:
                bar.update(take(c))
        if not failed:  # while the last checkpoint file is written
            if bar is not None:
                bar.close()
            t, p_nominal = np.asarray(nominal.t), np.asarray(nominal_p)
            if solved is not None:
                solved(SolvedSamples(t=t, nominal_position_m=p_nominal, final_position_m=out["final_position_m"],
                                     status=out["status"]))
            stats = _statistics(err_T, out["status"] == 0, err_shape)
    if failed:
        raise failed[0]
    keep_out = math.nan if mc.keep_out_radius_m is None else float(mc.keep_out_radius_m)
    result = MonteCarloResult(
        t=t, nominal_position_m=p_nominal, **out,
        **{f"position_error_{s}_m": stats[s] for s in _STATS},
        seed=seed, keep_out_radius_m=keep_out, stepping=stepping, group=group,
    )
    if store is not None and not keep_checkpoint:
        store.remove()
    return result
