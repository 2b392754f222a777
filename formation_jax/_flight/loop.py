r"""The flight-software loop inside one diffrax solve: ticks, zero-order hold, pulses, wheels, manoeuvres.

The loop keeps its memory (:class:`Memory`: the held commands, the pulse ends, the modulators' state, the
propellant spent, the delta-v, the wheel speeds, the next manoeuvre) as a second part of the ODE state,
$(y, m)$, whose derivative is zero but for the propellant spent, the delta-v and the wheel speeds. Three pieces
make it a sampled-data loop without any step crossing a discontinuity (conventions.md, "Flight software"):

- :class:`EventClip`, around the package's PID step-size controller: every proposed step ends at the next *event*
  at the latest: the next tick $t_k = k\,\Delta t$, the next command's start $t_k + $ latency, a firing's end, a
  wheel reaching its speed limit, a manoeuvre. The event times are stored in the memory (computed once, compared
  as stored), so a step ends exactly on them.
- :class:`FlightSolver`, around the Runge-Kutta solver: a step from $t_0$ integrates with the *mode* of $t_0$
  (which thrusters fire, which wheels turn: constant until the next event, so until the step's end), handed to the
  vector field through ``args``; after the step, the events at its end are processed (:meth:`Loop.process`): the
  manoeuvres (a velocity jump), the tick (the controller evaluated on the state there, its command allocated and
  modulated and kept pending) and the command's start (the pending command held from then on, the thrusters'
  firings and the wheels' torque with their ends). The next step then starts afresh (its first stage evaluated
  again, as after a jump in diffrax), and the step-size controller sees the new events in the state it is given.
- the vector field :meth:`Loop.field`: the engine's own, with its ``inputs`` replaced by :class:`Held` (the held
  force and torque, the firing thrusters' force and torque, the wheels' gyroscopic and reaction torques, every
  force divided by the current mass).

Tick 0 (and anything else at $t = 0$) is processed before the solve. The outputs at an event's time are the
states just before it (the left limit: a manoeuvre's output at its own time has the velocity before the burn).
Without ``period_s`` the engine's controller stays continuous and only the manoeuvres (and propellant) apply.

Order at one instant: manoeuvres, then the tick (the controller sees the state after the burn), then the
command's start (with no latency, the command of the same tick).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import actuators
from .._math.linalg import cross
from .._math.quaternion import quat_multiply, quat_rotate, quat_rotate_inverse
from .._solve.wrapped import DelegatingSolver
from .allocation import thruster_forces, wheel_torques
from .config import G0, FlightSoftware


class Memory(eqx.Module):
    """The loop's part of the ODE state (module docstring). Times are absolute [s]; $+\\infty$: never."""

    tick_count: Float[Array, ""]
    tick_next: Float[Array, ""]
    apply_next: Float[Array, ""]
    window: Float[Array, ""]
    force: Float[Array, "n 3"]  # pending held force (LVLH), where no thruster takes it
    torque: Float[Array, "n 3"]  # pending held torque (body), where no actuator takes it
    on: Float[Array, "n J"]  # pending on-time requests, as the modulator gives them
    wheel_u: Float[Array, "n W"]  # pending wheel motor torques
    commanded: Float[Array, "n 3"]  # the controller's force of the latest tick (LVLH)
    act_force: Float[Array, "n 3"]
    act_torque: Float[Array, "n 3"]
    pulse_end: Float[Array, "n J"]  # end of each thruster's firing in the active window (== window: none)
    act_wheel_u: Float[Array, "n W"]
    wheel_end: Float[Array, "n W"]  # when each wheel's torque stops (its speed limit)
    modulator: Float[Array, "n J"]  # Schmitt: the last on/off state (1/0); remainder: the carried on-time
    spent: Float[Array, " n"]  # propellant spent [kg]
    delta_v: Float[Array, " n"]  # cumulative delta-v [m/s]
    wheel_speed: Float[Array, "n W"]
    maneuver_count: Float[Array, " n"]
    maneuver_next: Float[Array, " n"]


class Mode(eqx.Module):
    """Which thrusters fire and which wheels apply their torque during a step (1/0)."""

    thrust: Float[Array, "n J"]
    wheel: Float[Array, "n W"]


def _q_l_fb(ys):
    """$q_{l,fb} = q_{l,lb} * q_{lb,fb}$ (n, 4), normalised: each follower's body relative to LVLH (a rotation
    that keeps a vector's length, whatever the integrated quaternions' drift from unit norm)."""
    q = jax.vmap(quat_multiply, in_axes=(None, 0))(ys.q_l, ys.q)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


class Held(eqx.Module):
    """The follower inputs during a step: ``(t, ys, lk, prm) -> (force LVLH (n, 3), torque body (n, 3))``, what
    the engines call ``inputs`` (module docstring); ``continuous``: the engine's own inputs where there are no
    ticks (manoeuvres only), else None."""

    fsw: FlightSoftware
    memory: Memory
    mode: Mode
    continuous: Any = None

    def __call__(self, t, ys, lk, prm):
        hw, m, mode = self.fsw.hardware, self.memory, self.mode
        thrust = mode.thrust * hw.max_thrust_N  # (n, J)
        F_fb = jnp.einsum("nj,njk->nk", thrust, hw.thruster_direction)
        tau_fb = jnp.einsum("nj,njk->nk", thrust, cross(hw.thruster_position_m, hw.thruster_direction))
        F = m.act_force + jax.vmap(quat_rotate)(_q_l_fb(ys), F_fb)
        tau = m.act_torque + tau_fb
        if self.continuous is not None:
            Fc, tc = self.continuous(t, ys, lk, prm)
            F, tau = F + Fc, tau + tc
        F = F * (prm.m_f / (prm.m_f - m.spent))[:, None]  # the engines divide by m_f: the current mass instead
        if hw.wheels:  # body + wheels: J w' = tau - w x (J w + h) - h', h = sum I_w Omega_w a_w, h_w' = u_w
            h = jnp.einsum("nw,nwk->nk", hw.wheel_inertia_kg_m2 * m.wheel_speed * hw.wheel_present, hw.wheel_axis)
            h_dot = jnp.einsum("nw,nwk->nk", mode.wheel * m.act_wheel_u, hw.wheel_axis)
            w_abs = ys.w + jax.vmap(quat_rotate_inverse, in_axes=(0, None))(ys.q, lk.w_l)  # omega^fb_{i,fb}
            tau = tau - cross(w_abs, h) - h_dot
        return F, tau


class Loop(eqx.Module):
    """The loop of one solve: the scenario's :class:`FlightSoftware` and the engine's hooks.

    ``view(y, params) -> (ys, lk, prm)``: the relative state (a :class:`formation_jax._models.relative.dynamics.
    FormationState`), the leader kinematics and the :class:`~formation_jax._models.relative.dynamics.ModelParams`
    of an engine state, what the engine's vector field gives its ``inputs``; ``kick(y, dv_lvlh (n, 3), params) ->
    y``: the state with each follower's velocity changed by ``dv_lvlh`` (LVLH components); ``model(params) ->
    ModelParams``."""

    fsw: FlightSoftware
    view: Callable = eqx.field(static=True)
    kick: Callable = eqx.field(static=True)
    model: Callable = eqx.field(static=True)

    # ---- the memory

    def initial_memory(self, n: int, dtype) -> Memory:
        hw = self.fsw.hardware
        J, W = hw.thrusters, hw.wheels
        z = jnp.zeros((), dtype)
        inf = jnp.full((), jnp.inf, dtype)
        return Memory(
            tick_count=z, tick_next=z if self.fsw.sampled else inf, apply_next=inf, window=z,
            force=jnp.zeros((n, 3), dtype), torque=jnp.zeros((n, 3), dtype), on=jnp.zeros((n, J), dtype),
            wheel_u=jnp.zeros((n, W), dtype), commanded=jnp.zeros((n, 3), dtype), act_force=jnp.zeros((n, 3), dtype),
            act_torque=jnp.zeros((n, 3), dtype), pulse_end=jnp.zeros((n, J), dtype),
            act_wheel_u=jnp.zeros((n, W), dtype), wheel_end=jnp.zeros((n, W), dtype),
            modulator=jnp.zeros((n, J), dtype), spent=jnp.zeros((n,), dtype), delta_v=jnp.zeros((n,), dtype),
            wheel_speed=hw.wheel_speed_rad_s.astype(dtype), maneuver_count=jnp.zeros((n,), dtype),
            maneuver_next=hw.maneuver_t_s[:, 0] if hw.maneuvers else jnp.full((n,), jnp.inf, dtype))

    def mode(self, t, m: Memory) -> Mode:
        thrust = (t >= m.window) & (t < m.pulse_end)
        wheel = (t >= m.window) & (t < m.wheel_end)
        one, zero = jnp.ones((), m.window.dtype), jnp.zeros((), m.window.dtype)
        return Mode(thrust=jnp.where(thrust, one, zero), wheel=jnp.where(wheel, one, zero))

    def next_event(self, t, m: Memory):
        """The first event time after ``t`` (+inf: none)."""
        times = [m.tick_next[None], m.apply_next[None], m.pulse_end.reshape(-1), m.wheel_end.reshape(-1),
                 m.maneuver_next]
        times = jnp.concatenate(times)
        return jnp.min(jnp.where(times > t, times, jnp.inf))

    # ---- the vector field

    def field(self, vector_field):
        """The vector field of $(y, m)$ with ``args = ((engine params, engine inputs), mode)``."""
        fsw = self.fsw
        hw = fsw.hardware

        def f(t, state, args):
            y, m = state
            if isinstance(args[1], Mode):  # from FlightSolver: the mode of the step's start
                (params, inputs), mode = args
            else:  # diffrax's own calls outside the steps (its structure checks)
                (params, inputs), mode = args, self.mode(t, m)
            held = Held(fsw, m, mode, continuous=None if fsw.sampled else inputs)
            dy = vector_field(t, y, (params, held))
            prm = self.model(params)
            thrust = mode.thrust * hw.max_thrust_N
            dm = jax.tree.map(jnp.zeros_like, m)
            mass = prm.m_f - m.spent
            dm = eqx.tree_at(
                lambda d: (d.spent, d.delta_v, d.wheel_speed), dm,
                (jnp.sum(thrust / (hw.isp_s * G0), axis=-1), jnp.sum(thrust, axis=-1) / mass,
                 mode.wheel * m.act_wheel_u / hw.wheel_inertia_kg_m2))
            return dy, dm

        return f

    # ---- the events

    def process(self, t, state, args):
        """The events at ``t`` (module docstring), ``args = (engine params, engine inputs)``: ``((y, m), whether
        any happened)``."""
        y, m = state
        fsw = self.fsw
        happened = jnp.zeros((), bool)
        if fsw.hardware.maneuvers:
            due = jnp.any(t >= m.maneuver_next)
            y, m = jax.lax.cond(due, lambda s: self._maneuvers(t, *s, args[0]), lambda s: s, (y, m))
            happened = happened | due
        if fsw.sampled:
            due = t >= m.tick_next
            m = jax.lax.cond(due, lambda m: self._tick(y, m, args), lambda m: m, m)
            happened = happened | due
            due = t >= m.apply_next
            m = jax.lax.cond(due, lambda m: self._apply(m), lambda m: m, m)
            happened = happened | due
        return (y, m), happened

    def _tick(self, y, m: Memory, args) -> Memory:
        """The controller at tick $t_k$ on the state there, allocated and modulated; pending until
        $t_k$ + latency."""
        fsw, hw = self.fsw, self.fsw.hardware
        t = m.tick_next
        params, controller = args
        ys, lk, prm = self.view(y, params)
        F_cmd, tau_cmd = controller(t, ys, lk, prm)
        F_fb = jax.vmap(quat_rotate_inverse)(_q_l_fb(ys), F_cmd)
        on, modulator = m.on, m.modulator
        if hw.thrusters:
            # allocated and modulated with what the software believes the thrusters are (fsw_*), fired as they are
            f = jax.vmap(thruster_forces)(F_fb, tau_cmd, hw.thruster_position_m, hw.fsw_thruster_direction,
                                          hw.fsw_max_thrust_N, hw.thruster_present, hw.torque_weight)
            on, modulator = self._modulate(f, m.modulator)
        wheel_u = m.wheel_u
        if hw.wheels:
            wheel_u = jax.vmap(wheel_torques)(tau_cmd, hw.wheel_axis, hw.wheel_max_torque_Nm, hw.wheel_present)
        k = m.tick_count + 1.0
        return eqx.tree_at(
            lambda m: (m.tick_count, m.tick_next, m.apply_next, m.force, m.torque, m.on, m.wheel_u, m.commanded,
                       m.modulator),
            m, (k, k * fsw.period_s, t + fsw.latency_s, F_cmd * hw.ideal_force[:, None],
                tau_cmd * hw.ideal_torque[:, None], on, wheel_u, F_cmd, modulator))

    def _modulate(self, f, state):
        """Thruster forces (n, J) to on-time requests by ``[control] modulator`` (:mod:`formation_jax.actuators`)."""
        fsw, hw = self.fsw, self.fsw.hardware
        present = hw.thruster_present > 0
        F = jnp.where(present, hw.fsw_max_thrust_N, 1.0)
        ideal = jnp.where(present, f / F * fsw.period_s, 0.0)
        if fsw.modulator == "none":
            return ideal, state
        if fsw.modulator == "schmitt":
            on_next, t = actuators.schmitt_tick(state > 0.5, f, F, fsw.period_s, hw.min_on_time_s, fsw.level_on,
                                                fsw.level_off)
            state = jnp.where(on_next, 1.0, 0.0)
        else:
            state, t = actuators.remainder_tick(state, f, F, fsw.period_s, hw.min_on_time_s)
        # the on-times as the modulator gives them, differentiated as the ideal ones (a straight-through surrogate:
        # the deadband and the hysteresis have no useful derivative; the forward simulation is exact)
        t = jnp.where(present, t, 0.0)
        return ideal + jax.lax.stop_gradient(t - ideal), state

    def _apply(self, m: Memory) -> Memory:
        r"""The pending command from its start $t_a$: held force and torque, each thruster firing for its on-time
        clipped to the period and to the propellant left (the tank empties at $\tau^*$, where
        $\sum_j \dot m_j \min(t_j, \tau^*)$ equals what is left: every firing stops there), each wheel's torque
        until its speed limit."""
        fsw, hw = self.fsw, self.fsw.hardware
        t = m.apply_next
        on = jnp.minimum(m.on, fsw.period_s) * hw.thruster_present
        if hw.thrusters:
            mdot = hw.max_thrust_N / (hw.isp_s * G0) * hw.thruster_present  # (n, J); 0 without an isp
            left = jnp.maximum(hw.propellant_kg - m.spent, 0.0)  # +inf: an untracked tank
            total = jnp.sum(mdot * on, axis=-1)
            empty = total > left

            def use(tau):  # propellant used by firing every thruster until min(t_j, tau), (n,) for tau (n,)
                return jnp.sum(mdot * jnp.minimum(on, tau[:, None]), axis=-1)

            U = jax.vmap(use, in_axes=1, out_axes=1)(on)  # (n, J): use at each on-time
            left_f = jnp.where(empty, left, 0.0)
            tau_lo = jnp.max(jnp.where(U <= left_f[:, None], on, 0.0), axis=-1, initial=0.0)
            rate = jnp.sum(jnp.where(on > tau_lo[:, None], mdot, 0.0), axis=-1)
            tau_star = tau_lo + (left_f - use(tau_lo)) / jnp.where(empty, rate, 1.0)
            on = jnp.where(empty[:, None], jnp.minimum(on, tau_star[:, None]), on)
        pulse_end = t + on
        wheel_end = m.wheel_end
        if hw.wheels:
            u, I, w_max = m.wheel_u, hw.wheel_inertia_kg_m2, hw.wheel_max_speed_rad_s
            rate = u / I
            room = jnp.where(u > 0, w_max - m.wheel_speed, w_max + m.wheel_speed)
            until = jnp.where(u == 0, jnp.inf, jnp.maximum(room, 0.0) / jnp.where(u == 0, 1.0, jnp.abs(rate)))
            wheel_end = t + until
        return eqx.tree_at(
            lambda m: (m.apply_next, m.window, m.act_force, m.act_torque, m.pulse_end, m.act_wheel_u, m.wheel_end),
            m, (jnp.full_like(t, jnp.inf), t, m.force, m.torque, pulse_end, m.wheel_u, wheel_end))

    def _maneuvers(self, t, y, m: Memory, params):
        """The manoeuvres due at ``t``: a velocity jump each, the rocket equation's propellant spent (limited to
        what is left: the burn is cut short with an empty tank)."""
        hw = self.fsw.hardware
        M = hw.maneuvers
        prm = self.model(params)
        for _ in range(M):  # several may be due at one instant, one per pass
            due = t >= m.maneuver_next  # (n,)
            idx = jnp.minimum(m.maneuver_count, M - 1).astype(jnp.int32)
            pick = jax.vmap(lambda a, i: a[i])
            dv, body, isp = pick(hw.maneuver_dv_m_s, idx), pick(hw.maneuver_body, idx), pick(hw.maneuver_isp_s, idx)
            ys, _, _ = self.view(y, params)
            dv = jnp.where(body[:, None] > 0.5, jax.vmap(quat_rotate)(_q_l_fb(ys), dv), dv)
            mass = prm.m_f - m.spent
            left = jnp.maximum(hw.propellant_kg - m.spent, 0.0)
            size = jnp.linalg.norm(dv, axis=-1)
            c = isp * G0  # +inf: no propellant counted
            finite = jnp.isfinite(c) & jnp.isfinite(left)
            c_f = jnp.where(finite, c, 1.0)
            most = jnp.where(finite, c_f * jnp.log(mass / jnp.where(finite, mass - left, 1.0)), jnp.inf)
            size_eff = jnp.minimum(size, most)
            scale = jnp.where(size > 0, size_eff / jnp.where(size > 0, size, 1.0), 0.0)
            dv = jnp.where(due[:, None], dv * scale[:, None], 0.0)
            used = jnp.where(due & jnp.isfinite(c), mass * (1.0 - jnp.exp(-size_eff / c_f)), 0.0)
            y = self.kick(y, dv, params)
            count = m.maneuver_count + jnp.where(due, 1.0, 0.0)
            nxt_idx = jnp.minimum(count, M - 1).astype(jnp.int32)
            nxt = jnp.where(count < M, pick(hw.maneuver_t_s, nxt_idx), jnp.inf)
            m = eqx.tree_at(lambda m: (m.spent, m.delta_v, m.maneuver_count, m.maneuver_next), m,
                            (m.spent + used, m.delta_v + jnp.where(due, size_eff, 0.0), count,
                             jnp.where(due, nxt, m.maneuver_next)))
        return y, m


class FlightSolver(DelegatingSolver):
    """``solver`` stepping the loop (module docstring): the mode of each step's start in ``args``, the events at
    its end processed."""

    loop: Loop

    def _args(self, t, y, args):
        return args, self.loop.mode(t, y[1])

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, self._args(t0, y0, args))

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, self._args(t0, y0, args)), jnp.zeros((), bool)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, restart = solver_state
        jump = jnp.asarray(made_jump) | restart
        mode0 = self.loop.mode(t0, y0[1])
        y1, y_error, dense_info, inner, result = self.solver.step(terms, t0, t1, y0, (args, mode0), inner, jump)
        y1, happened = self.loop.process(t1, y1, args)
        mode1 = self.loop.mode(t1, y1[1])
        changed = happened | jnp.any(mode1.thrust != mode0.thrust) | jnp.any(mode1.wheel != mode0.wheel)
        return y1, y_error, dense_info, (inner, changed), result


class EventClip(diffrax.AbstractAdaptiveStepSizeController):
    """A step-size controller whose steps end at the loop's next event at the latest (module docstring)."""

    controller: diffrax.AbstractAdaptiveStepSizeController
    loop: Loop

    @property
    def rtol(self):
        return self.controller.rtol

    @property
    def atol(self):
        return self.controller.atol

    @property
    def norm(self):
        return self.controller.norm

    def wrap(self, direction):
        return EventClip(self.controller.wrap(direction), self.loop)

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        t1_, state = self.controller.init(terms, t0, t1, y0, dt0, args, func, error_order)
        return jnp.minimum(t1_, self.loop.next_event(t0, y0[1])), state

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        keep, next_t0, next_t1, made_jump, state, result = self.controller.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state)
        # the events of the memory the next step starts with: after this step's events where it is kept, else the
        # memory it started with (the events at t0 were processed when the step before it ended)
        m = jax.tree.map(lambda a, b: jnp.where(keep, a, b), y1_candidate[1], y0[1])
        next_t1 = jnp.minimum(next_t1, self.loop.next_event(next_t0, m))
        return keep, next_t0, next_t1, made_jump, state, result
