r"""Batch Monte Carlo of dispersed formations: :func:`monte_carlo` and its :class:`MonteCarloResult`.

Every sample is an ordinary scenario (the nominal one with its followers' initial state, mass, inertia and the
drag coefficient drawn as in :mod:`formation_jax._dispersion`), integrated with the package's vector field from 0
to the scenario's duration at its tolerances; with a ``[control]`` section the controller closes the loop, as in
:func:`formation_jax.simulate`. Samples run in chunks of equal size (one compilation, bounded memory), each chunk
sharded over every device with ``jax.shard_map`` on a 1-D mesh (axis ``"samples"``): each device draws and
solves its own slice of sample indices, so the same code runs on one CPU, several GPUs, or several hosts after
``jax.distributed.initialize()``.

Two ways for the batch to meet the solver (``stepping``):

- ``"independent"`` (default): ``jax.vmap`` of ``simulate(..., throw=False)``; every sample keeps its own
  adaptive step sequence, exactly the steps it takes alone. A failing sample does not change the others at all,
  but it keeps the chunk's loop running until it stops (at the latest after ``max_steps`` steps).
- ``"shared"``: samples are taken in fixed **groups** of ``group`` consecutive indices (samples
  ``[g * group, (g + 1) * group)``, default :data:`DEFAULT_GROUP`); a group is one formation whose followers are all
  the group's followers (one leader, which is not dispersed), integrated by a single ``diffeqsolve`` with one step
  size for the group. The step controller's error norm is the **maximum over the group's samples** of each
  sample's RMS error norm (the norm ``simulate`` uses for one formation), so every sample meets the tolerances;
  samples only take more (smaller) steps than they would alone. Results agree with ``"independent"`` to the
  integration tolerance, not bit for bit; because the groups are fixed by the sample index, sample k is
  nevertheless the same, bit for bit, whatever ``samples``, ``chunk`` and the device count (the chunk is rounded
  up to whole groups per device, and the extra samples of a last, partial group are solved and dropped). A sample
  whose follower goes below the Earth's surface is frozen there (its derivatives set to zero), and non-finite
  samples are left out of the error norm, so one bad sample cannot stall its group; it is reported in ``status``,
  and only its group-mates' step sequence (not their accuracy) depends on it. Measured on 2 CPU cores, this is about 3
  times faster than ``"independent"`` (``benchmarks/montecarlo.py``).

Status codes (``MonteCarloResult.status``, one per sample): 0 = solved; 1 to 13 = diffrax's result code of a solve
that did not reach the end (``diffrax.RESULTS``: 1 = maximum steps reached, 10 = minimum step size reached, ...);
:data:`STATUS_NONFINITE` = a non-finite output; :data:`STATUS_BELOW_SURFACE` = a follower below the Earth's
surface (|r_f| < R_E) at an output time. Every output of a sample with a non-zero status is NaN, so no NaN is
unmarked; the drawn inputs are kept, so the sample can be re-run.

Minimum separation and the Earth-surface check use the saved output grid (``simulation.output_step_s``), not the
solver's internal steps: a close approach shorter than the output step can be missed; use a finer output step to
resolve it.
"""

from __future__ import annotations

import math
import os
import zipfile
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from ._constants import R_EARTH
from ._dispersion import DrawnInputs, MonteCarlo, draw_inputs, sample_key, with_inputs
from ._dynamics import FormationState, ModelParams, formation_vector_field, initial_state
from ._orbit import orbit_radius
from ._quaternion import quat_canonical
from ._scenario import Scenario, _require_x64
from ._simulate import DEFAULT_SOLVER, output_times, simulate

STATUS_NONFINITE = 100
"""Status of a sample whose solve reported success but whose outputs are not all finite."""
STATUS_BELOW_SURFACE = 101
"""Status of a sample with a follower below the Earth's surface at an output time."""
STEPPING = ("independent", "shared")
DEFAULT_CHUNK = 1024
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
}
_STATS = ("mean", "std", "p5", "p50", "p95")


def status_message(code: int) -> str:
    """A short description of a status code."""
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
    ``inertia_kg_m2`` (S, n, 3, 3). Final relative state (at the last output time): ``final_position_m``,
    ``final_velocity_m_s``, ``final_attitude`` ($\\eta \\ge 0$), ``final_angular_velocity_rad_s``.
    ``min_separation_m`` (S, n): the smallest $|p|$ over the output times. ``status`` (S,): 0 = solved (module
    docstring); outputs of a sample with a non-zero status are NaN. ``num_steps`` (S,): solver steps.

    Over time: ``t`` (T,), ``nominal_position_m`` (T, n, 3) (the undispersed scenario), and the mean, standard
    deviation and 5/50/95 percentiles over the solved samples of the position error $|p - p_{nominal}|$ [m]:
    ``position_error_mean_m`` ... ``position_error_p95_m`` (T, n). ``seed``; ``keep_out_radius_m`` (NaN: none);
    ``stepping``; ``group`` (samples per shared step sequence; 0 for independent stepping).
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
        return DrawnInputs(**{name: jnp.asarray(getattr(self, field)[k]) for field, name in _INPUT_NAMES.items()})

    def member_scenario(self, scenario: Scenario, k: int) -> Scenario:
        """Sample ``k`` as an ordinary scenario (``scenario`` is the nominal one): ``simulate`` it to re-run it."""
        return with_inputs(scenario, self.inputs(k))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as a numpy array: the keys of the ``.npz`` file."""
        out = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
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
        return cls(**kw)

    def summary(self) -> str:
        """A plain-text table: samples, failures, keep-out violations, final position error and separation."""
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
        err = self.final_position_error_m()[ok]
        sep = self.min_separation_m[ok]
        head = (f"{'follower':>8} {'quantity':<26} {'mean':>11} {'std':>11} {'p5':>11} {'p50':>11} {'p95':>11} "
                f"{'max':>11}")
        lines += ["", head, "-" * len(head)]
        for j in range(n):
            for label, x in (("final position error [m]", err[:, j]), ("min separation [m]", sep[:, j])):
                if x.size == 0:
                    vals = [math.nan] * 6
                else:
                    vals = [np.mean(x), np.std(x), *np.percentile(x, [5, 50, 95]), np.max(x)]
                lines.append(f"{j:>8} {label:<26} " + " ".join(f"{v:>11.4g}" for v in vals))
        return "\n".join(lines)


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` with fixed zip timestamps, so equal arrays give identical files."""
    path = os.fspath(path)
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)


# ----------------------------------------------------------------------------------------------
# Solving one chunk


class _Solved(eqx.Module):
    """Relative states of a batch at the output times, sample axis first: p, v, w (S, T, n, 3), q (S, T, n, 4)."""

    p: jax.Array
    v: jax.Array
    q: jax.Array
    w: jax.Array
    nu: jax.Array  # (S, T)
    result: jax.Array  # (S,)
    num_steps: jax.Array  # (S,)


def _solve_independent(scenario: Scenario, inputs: DrawnInputs, solver, max_steps) -> _Solved:
    def one(inp):
        tr = simulate(with_inputs(scenario, inp), solver=solver, max_steps=max_steps, throw=False)
        return _Solved(p=tr.p, v=tr.v, q=tr.q, w=tr.w, nu=tr.nu, result=tr.result, num_steps=tr.stats["num_steps"])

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
    prm = ModelParams.from_scenario(big)
    # the drag coefficient is per sample: B = C_d A / m, as ModelParams computes it
    cd = jnp.repeat(inputs.drag_coefficient, n)
    prm = eqx.tree_at(lambda m: m.ballistic, prm, cd * followers.drag_area_m2 / followers.mass_kg)
    return big, prm


def _follower_leaves(y: FormationState):
    return (y.p, y.v, y.q, y.w)


def _solve_shared(scenario: Scenario, inputs: DrawnInputs, solver, max_steps) -> _Solved:
    S, n = inputs.mass_kg.shape
    big, prm = _batched_formation(scenario, inputs)
    p_orbit = prm.p_orbit

    def vector_field(t, y: FormationState, args):
        dy = formation_vector_field(t, y, args)
        # freeze a sample whose follower is below the Earth's surface or not finite (r_f^2 > R_E^2 is False for NaN):
        # its derivatives are zero, so its error estimate is zero and it cannot shrink its group's step
        r_l = orbit_radius(p_orbit, prm.e, y.nu)
        r_f2 = (r_l + y.p[:, 0]) ** 2 + y.p[:, 1] ** 2 + y.p[:, 2] ** 2
        alive = jnp.all((r_f2 > R_EARTH**2).reshape(S, n), axis=1)
        alive_f = jnp.repeat(alive, n)

        def freeze(x):
            return jnp.where(alive_f.reshape((S * n,) + (1,) * (x.ndim - 1)), x, 0.0)

        return eqx.tree_at(_follower_leaves, dy, tuple(freeze(x) for x in _follower_leaves(dy)))

    count = 1 + 4 + 3 + n * (3 + 3 + 4 + 3)  # elements of one sample's own FormationState

    def norm(err: FormationState):
        # per-sample RMS of the scaled error (what simulate's rms norm gives for that sample alone), max over samples
        leader = jnp.sum(err.nu**2) + jnp.sum(err.q_l**2) + jnp.sum(err.w_l**2)
        per = sum(jnp.sum(x.reshape(S, -1) ** 2, axis=1) for x in _follower_leaves(err))
        rms = jnp.sqrt((leader + per) / count)
        return jnp.max(jnp.where(jnp.isfinite(rms), rms, 0.0))

    sc = big
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        DEFAULT_SOLVER() if solver is None else solver,
        t0=jnp.zeros_like(sc.simulation.duration_s),
        t1=sc.simulation.duration_s,
        dt0=None,
        y0=initial_state(sc),
        args=(prm, sc.control),
        saveat=diffrax.SaveAt(ts=output_times(sc)),
        stepsize_controller=diffrax.PIDController(rtol=sc.simulation.rtol, atol=sc.simulation.atol, norm=norm),
        max_steps=sc.simulation.max_steps if max_steps is None else max_steps,
        throw=False,
    )
    ys: FormationState = sol.ys

    def per_sample(x):  # (T, S n, k) -> (S, T, n, k)
        T = x.shape[0]
        return jnp.moveaxis(x.reshape((T, S, n) + x.shape[2:]), 1, 0)

    return _Solved(p=per_sample(ys.p), v=per_sample(ys.v), q=per_sample(quat_canonical(ys.q)), w=per_sample(ys.w),
                   nu=jnp.broadcast_to(ys.nu, (S,) + ys.nu.shape),
                   result=jnp.broadcast_to(sol.result._value, (S,)),
                   num_steps=jnp.broadcast_to(sol.stats["num_steps"], (S,)))


def _chunk_outputs(scenario: Scenario, inputs: DrawnInputs, s: _Solved, nominal_p) -> dict[str, jax.Array]:
    def all_finite(x):
        return jnp.all(jnp.isfinite(x), axis=tuple(range(1, x.ndim)))

    finite = all_finite(s.p) & all_finite(s.v) & all_finite(s.q) & all_finite(s.w)
    o = scenario.orbit
    r_l = orbit_radius(o.semi_major_axis_m * (1.0 - o.eccentricity**2), o.eccentricity, s.nu)  # (S, T)
    r_f = jnp.sqrt((r_l[..., None] + s.p[..., 0]) ** 2 + s.p[..., 1] ** 2 + s.p[..., 2] ** 2)  # (S, T, n)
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
        min_separation_m=mark(jnp.min(jnp.linalg.norm(s.p, axis=-1), axis=1)),
        position_error_m=mark(jnp.linalg.norm(s.p - nominal_p, axis=-1)),
        status=status,
        num_steps=s.num_steps.astype(jnp.int64),
    )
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


def _to_host(x: jax.Array) -> np.ndarray:
    if jax.process_count() > 1:  # a global array spread over hosts: gather it on every host
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _statistics(err: np.ndarray, ok: np.ndarray) -> dict[str, np.ndarray]:
    e = err[ok]
    if e.shape[0] == 0:
        nan = np.full(err.shape[1:], np.nan)
        return {s: nan for s in _STATS}
    p5, p50, p95 = np.percentile(e, [5.0, 50.0, 95.0], axis=0)
    return {"mean": e.mean(axis=0), "std": e.std(axis=0), "p5": p5, "p50": p50, "p95": p95}


def monte_carlo(scenario: Scenario, *, samples: int | None = None, seed: int | None = None,
                chunk: int | None = None, progress: bool = True, stepping: str = "independent",
                group: int | None = None,
                solver: diffrax.AbstractSolver | None = None, max_steps: int | None = None,
                montecarlo: MonteCarlo | None = None, devices: Any = None) -> MonteCarloResult:
    """Run a batch Monte Carlo of ``scenario``'s dispersions (its ``[montecarlo]`` section).

    Sample $k$ draws from ``jax.random.fold_in(jax.random.key(seed), k)`` (:mod:`formation_jax._dispersion`), so it
    is the same whatever ``samples``, ``chunk`` and the device count. Each sample is integrated like
    :func:`formation_jax.simulate` with ``throw=False`` (closed loop when the scenario has a controller); a sample
    that fails gets a non-zero ``status`` and NaN outputs, and the others are unaffected.

    Args:
        scenario: the nominal scenario, with a ``[montecarlo]`` section (or pass ``montecarlo``).
        samples, seed: default from ``[montecarlo]``.
        chunk: samples per compiled batch (default ``min(samples, 1024)``), rounded up to a multiple of the device
            count; memory grows with it, compile time is paid once per chunk size.
        progress: show a progress bar over the chunks (tqdm).
        stepping: ``"independent"`` (default) or ``"shared"`` (module docstring).
        group: with ``stepping="shared"``, samples per shared step sequence (default :data:`DEFAULT_GROUP`, 512);
            the chunk is rounded up to whole groups per device. Sample k's result depends on ``group`` (at the
            tolerance level), not on ``samples``, ``chunk`` or the device count.
        solver: a diffrax solver; default ``diffrax.Tsit5()``.
        max_steps: solver step limit per sample; default ``simulation.max_steps``.
        montecarlo: a :class:`formation_jax.MonteCarlo` overriding ``scenario.montecarlo``.
        devices: the devices to shard over; default ``jax.devices()`` (all devices of all processes).

    Returns:
        :class:`MonteCarloResult`.

    Raises:
        ValueError: no ``[montecarlo]`` section, ``samples < 1``, ``chunk < 1``, a bad seed, ``stepping`` or
            ``group``.
        equinox.EquinoxRuntimeError: the nominal scenario itself cannot be integrated.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import formation_jax as fj
        >>> sc = fj.scenario_from_dict({"followers": [{}], "simulation": {"duration_s": 600.0},
        ...                             "montecarlo": {"samples": 8, "dispersion": {"position_m": [1.0, 1.0, 1.0]}}})
        >>> mc = fj.monte_carlo(sc, progress=False)
        >>> mc.final_position_m.shape, int(mc.failures)
        ((8, 1, 3), 0)
    """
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
    if stepping not in STEPPING:
        raise ValueError(f"stepping must be one of {', '.join(STEPPING)}, got {stepping!r}")
    chunk = min(samples, DEFAULT_CHUNK) if chunk is None else int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    devices = jax.devices() if devices is None else list(devices)
    mesh = Mesh(np.asarray(devices), (AXIS,))
    per_device = -(-chunk // len(devices))
    if stepping == "shared":
        group = DEFAULT_GROUP if group is None else int(group)
        if group < 1:
            raise ValueError(f"group must be >= 1, got {group}")
        per_device = -(-per_device // group) * group
    elif group is not None:
        raise ValueError('group is for stepping="shared" only')
    else:
        group = 0
    chunk = per_device * len(devices)
    n_chunks = -(-samples // chunk)

    nominal = simulate(scenario, solver=solver, max_steps=max_steps)
    nominal_p = nominal.p
    dispersion = mc.dispersion
    seed_arr = np.int64(seed)
    if jax.process_count() > 1:
        # several processes (jax.distributed): pass host values, the same on every process, so that jit treats
        # them as replicated over the global mesh
        scenario, dispersion, nominal_p = jax.tree.map(np.asarray, (scenario, dispersion, nominal_p))

    def dispatch(c):
        return _run_chunk(scenario, dispersion, seed_arr, nominal_p, np.int64(c * chunk), mesh, per_device, stepping,
                          group, solver, max_steps)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples, desc="monte carlo", unit="sample")
    parts: list[dict[str, np.ndarray]] = []
    pending = dispatch(0)
    for c in range(n_chunks):
        # dispatch the next chunk before waiting on this one, so the host work overlaps the solve
        following = dispatch(c + 1) if c + 1 < n_chunks else None
        take = min(chunk, samples - c * chunk)
        parts.append({k: _to_host(v)[:take] for k, v in pending.items()})
        pending = following
        if bar is not None:
            bar.update(take)
    if bar is not None:
        bar.close()

    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    err = out.pop("position_error_m")
    stats = _statistics(err, out["status"] == 0)
    keep_out = math.nan if mc.keep_out_radius_m is None else float(mc.keep_out_radius_m)
    return MonteCarloResult(
        t=np.asarray(nominal.t), nominal_position_m=np.asarray(nominal_p), **out,
        **{f"position_error_{s}_m": stats[s] for s in _STATS},
        seed=seed, keep_out_radius_m=keep_out, stepping=stepping, group=group,
    )
