"""formation_jax.actuators: Basilisk's thrFiringSchmitt and thrFiringRemainder as functions of a request sequence.

Three references, none of them the JAX code:

- Basilisk's own unit tests (``src/fswAlgorithms/effectorInterfaces/thrFiringSchmitt/_UnitTest/
  test_thrFiringSchmitt.py`` and ``thrFiringRemainder/_UnitTest/test_thrFiringRemainder.py``, AVSLab/basilisk at
  commit babdff7a6, v2.11.0-154): their request sequences and expected on-times, transcribed below, to 1e-12 as
  there;
- a plain-Python transcription of the two modules' C (``Reset_...`` and ``Update_...`` of ``thrFiringSchmitt.c``
  and ``thrFiringRemainder.c``, same commit), line by line, prevCallTime, baseThrustState and all, driven the way
  Basilisk's scheduler drives a module (a call every period from time 0): it is checked against Basilisk's unit
  tests as well, then against the JAX functions on long random sequences;
- invariants: the on-time set, zero requests, the ideal modulator at zero minimum on-time, gradients.

Basilisk's first calls have no control period (the module learns it from the previous call's time, and a first
call at time 0 leaves the second without one as well): its outputs there (0, or 2.0 when off-pulsing) are not
the functions' ticks. The functions' tick k is the module's k-th call with a period (``_with_period``).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from formation_jax import actuators
from formation_jax.actuators import remainder_on_times, schmitt_on_times

# ---- a plain-Python transcription of the C (thrFiringSchmitt.c, thrFiringRemainder.c)

NANO2SEC = 1e-9  # macroDefinitions.h
BOOL_FALSE, BOOL_TRUE = 0, 1


def diffNanoToSec(time1Nano: int, time2Nano: int) -> float:  # macroDefinitions.h
    if time1Nano >= time2Nano:
        return float(time1Nano - time2Nano) * NANO2SEC
    return -float(time2Nano - time1Nano) * NANO2SEC


class ThrFiringSchmitt:
    """thrFiringSchmittConfig with Reset_thrFiringSchmitt and Update_thrFiringSchmitt."""

    def __init__(self, maxThrust, thrMinFireTime, level_on, level_off, baseThrustState=0):
        self.thrMinFireTime = thrMinFireTime
        self.level_on = level_on
        self.level_off = level_off
        self.baseThrustState = baseThrustState
        self.thrusters_maxThrust = list(maxThrust)  # the THRArrayConfigMsg the module reads at Reset
        self.counts = {"on": 0, "off": 0, "hold_on": 0, "hold_off": 0, "saturated": 0, "linear": 0}

    def Reset(self, callTime):
        self.prevCallTime = 0
        self.numThrusters = len(self.thrusters_maxThrust)
        self.maxThrust = [0.0] * self.numThrusters
        self.lastThrustState = [BOOL_FALSE] * self.numThrusters
        for i in range(self.numThrusters):
            self.maxThrust[i] = self.thrusters_maxThrust[i]
            self.lastThrustState[i] = BOOL_FALSE
        return [0.0] * self.numThrusters

    def Update(self, callTime, thrForce):
        OnTimeRequest = [0.0] * self.numThrusters
        if self.prevCallTime == 0:
            self.prevCallTime = callTime
            for i in range(self.numThrusters):
                OnTimeRequest[i] = float(self.baseThrustState) * 2.0
            return OnTimeRequest
        controlPeriod = diffNanoToSec(callTime, self.prevCallTime)
        self.prevCallTime = callTime
        thrForce = [float(x) for x in thrForce]
        onTime = [0.0] * self.numThrusters
        for i in range(self.numThrusters):
            if self.baseThrustState == 1:
                thrForce[i] += self.maxThrust[i]
            if thrForce[i] < 0.0:
                thrForce[i] = 0.0
            onTime[i] = thrForce[i] / self.maxThrust[i] * controlPeriod
            if onTime[i] < self.thrMinFireTime:
                level = onTime[i] / self.thrMinFireTime
                if level >= self.level_on:
                    self.lastThrustState[i] = BOOL_TRUE
                    onTime[i] = self.thrMinFireTime
                    self.counts["on"] += 1
                elif level <= self.level_off:
                    self.lastThrustState[i] = BOOL_FALSE
                    onTime[i] = 0.0
                    self.counts["off"] += 1
                elif self.lastThrustState[i] == BOOL_TRUE:
                    onTime[i] = self.thrMinFireTime
                    self.counts["hold_on"] += 1
                else:
                    onTime[i] = 0.0
                    self.counts["hold_off"] += 1
            elif onTime[i] >= controlPeriod:
                self.lastThrustState[i] = BOOL_TRUE
                onTime[i] = 1.1 * controlPeriod
                self.counts["saturated"] += 1
            else:
                self.lastThrustState[i] = BOOL_TRUE
                self.counts["linear"] += 1
            OnTimeRequest[i] = onTime[i]
        return OnTimeRequest


class ThrFiringRemainder:
    """thrFiringRemainderConfig with Reset_thrFiringRemainder and Update_thrFiringRemainder."""

    def __init__(self, maxThrust, thrMinFireTime, baseThrustState=0):
        self.thrMinFireTime = thrMinFireTime
        self.baseThrustState = baseThrustState
        self.thrusters_maxThrust = list(maxThrust)
        self.counts = {"kept": 0, "fired_with_remainder": 0, "saturated": 0}

    def Reset(self, callTime):
        self.prevCallTime = 0
        self.numThrusters = len(self.thrusters_maxThrust)
        self.maxThrust = [0.0] * self.numThrusters
        self.pulseRemainder = [0.0] * self.numThrusters
        for i in range(self.numThrusters):
            self.maxThrust[i] = self.thrusters_maxThrust[i]
            self.pulseRemainder[i] = 0.0
        return [0.0] * self.numThrusters

    def Update(self, callTime, thrForce):
        OnTimeRequest = [0.0] * self.numThrusters
        if self.prevCallTime == 0:
            self.prevCallTime = callTime
            for i in range(self.numThrusters):
                OnTimeRequest[i] = float(self.baseThrustState) * 2.0
            return OnTimeRequest
        controlPeriod = diffNanoToSec(callTime, self.prevCallTime)
        self.prevCallTime = callTime
        thrForce = [float(x) for x in thrForce]
        onTime = [0.0] * self.numThrusters
        for i in range(self.numThrusters):
            if self.baseThrustState == 1:
                thrForce[i] += self.maxThrust[i]
            if thrForce[i] < 0.0:
                thrForce[i] = 0.0
            onTime[i] = thrForce[i] / self.maxThrust[i] * controlPeriod
            had_remainder = self.pulseRemainder[i] > 0.0
            onTime[i] += self.pulseRemainder[i] * self.thrMinFireTime
            self.pulseRemainder[i] = 0.0
            if onTime[i] < self.thrMinFireTime:
                self.pulseRemainder[i] = onTime[i] / self.thrMinFireTime
                onTime[i] = 0.0
                self.counts["kept"] += self.pulseRemainder[i] > 0.0
            elif onTime[i] >= controlPeriod:
                onTime[i] = 1.1 * controlPeriod
                self.counts["saturated"] += 1
            elif had_remainder:
                self.counts["fired_with_remainder"] += 1
            OnTimeRequest[i] = onTime[i]
        return OnTimeRequest


def run_module(module, period_ns: int, requests, reset_at=None):
    """Basilisk's scheduler and the unit tests' recorder: Reset at 0, an Update every period from time 0 (the
    request of call j is ``requests[j]``), a Reset before the call ``reset_at`` (as ``module.Reset(t)`` between two
    ExecuteSimulation runs). Returns the recorded OnTimeRequest of every call, (calls, thrusters)."""
    module.Reset(0)
    out = []
    for j, request in enumerate(requests):
        if j == reset_at:
            module.Reset(j * period_ns)
        out.append(module.Update(j * period_ns, request))
    return np.array(out)


def _with_period(calls, reset_at=None):
    """The calls of run_module that have a control period: all but the first two (time 0 leaves prevCallTime at its
    "no call yet" 0) and, after a Reset at call j > 0, all but call j."""
    keep = [j for j in range(calls) if j >= 2 and j != reset_at]
    return np.array(keep)


# ---- Basilisk's unit tests, transcribed (0.5 s task rate, 8 thrusters of 0.5 N, thrMinFireTime 0.2 s)

PERIOD_NS = 500_000_000  # macros.sec2nano(0.5)
MAX_THRUST = [0.5] * 8
MIN_FIRE = 0.2

# test_thrFiringSchmitt.py: level_on .75, level_off .25; the request written before each ExecuteSimulation
# (stop times 1.0, 2.0, 2.5, 3.0 s: calls at 0, 0.5, 1.0 | 1.5, 2.0 | 2.5 | 3.0), then Reset(3 s) and a run to
# 5.5 s (calls at 3.5 ... 5.5) on the last request
SCHMITT_REQ = {
    False: [[0.5, 0.05, 0.09, 0.11, 0.16, 0.18, 0.2, 0.49],
            [0.5, 0.05, 0.09, 0.11, 0.16, 0.18, 0.2, 0.11],
            [0.5, 0.05, 0.09, 0.11, 0.16, 0.18, 0.2, 0.01],
            [0.5, 0.05, 0.09, 0.11, 0.16, 0.18, 0.2, 0.11]],
    True: [[0.0, -0.1, -0.2, -0.3, -0.349, -0.351, -0.451, -0.5],
           [0.0, -0.1, -0.2, -0.3, -0.351, -0.351, -0.451, -0.5],
           [0.0, -0.1, -0.2, -0.3, -0.5, -0.351, -0.451, -0.5],
           [0.0, -0.1, -0.2, -0.3, -0.351, -0.351, -0.451, -0.5]],
}
SCHMITT_CALLS = [0, 0, 0, 1, 1, 2, 3]  # which request each call of the first 3 s sees
SCHMITT_TRUE = {  # trueVector with resetCheck (the first 7 rows are the resetCheck=False one)
    False: [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.49],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.2],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.2],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0],
            [0.55, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0]],
    True: [[2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
           [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
           [0.55, 0.4, 0.3, 0.2, 0.2, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.2, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.2, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0],
           [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0],
           [0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0]],
}

# test_thrFiringRemainder.py: one request for the whole run (stop time 3.0 s, then Reset(3 s) and a run to 5.5 s)
REMAINDER_REQ = {
    False: [0.5, 0.05, 0.1, 0.15, 0.19, 0.0, 0.2, 0.49],
    True: [-0.5, 0.0, -0.1, -0.2, -0.3, -0.34, -0.39, -0.44],
}
_R_ON = [[0.0] * 8, [0.0] * 8,
         [0.55, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.49],
         [0.55, 0.0, 0.2, 0.3, 0.38, 0.0, 0.2, 0.49],
         [0.55, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.49],
         [0.55, 0.2, 0.2, 0.3, 0.38, 0.0, 0.2, 0.49],
         [0.55, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.49]]
_R_DV = [[2.0] * 8, [2.0] * 8,
         [0.0, 0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0],
         [0.0, 0.55, 0.4, 0.3, 0.2, 0.32, 0.22, 0.0],
         [0.0, 0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0],
         [0.0, 0.55, 0.4, 0.3, 0.2, 0.32, 0.22, 0.24],
         [0.0, 0.55, 0.4, 0.3, 0.2, 0.0, 0.0, 0.0]]
REMAINDER_TRUE = {False: _R_ON + [[0.0] * 8] + _R_ON[2:6], True: _R_DV + [[2.0] * 8] + _R_DV[2:6]}

UNIT_CASES = [(reset, dv) for reset in (False, True) for dv in (False, True)]  # the tests' parametrize


def _schmitt_unit(reset: bool, dv: bool):
    calls = SCHMITT_CALLS + [3] * (5 if reset else 0)
    requests = np.array([SCHMITT_REQ[dv][c] for c in calls])
    expected = np.array(SCHMITT_TRUE[dv][: len(calls)])
    return requests, expected, (7 if reset else None)


def _remainder_unit(reset: bool, dv: bool):
    calls = 7 + (5 if reset else 0)
    requests = np.array([REMAINDER_REQ[dv]] * calls)
    expected = np.array(REMAINDER_TRUE[dv][:calls])
    return requests, expected, (7 if reset else None)


@pytest.mark.parametrize("reset, dv", UNIT_CASES)
def test_transcription_reproduces_basilisk_unit_tests(reset, dv):
    """The C transcription gives Basilisk's expected outputs, the calls without a period included."""
    requests, expected, reset_at = _schmitt_unit(reset, dv)
    module = ThrFiringSchmitt(MAX_THRUST, MIN_FIRE, 0.75, 0.25, baseThrustState=int(dv))
    np.testing.assert_allclose(run_module(module, PERIOD_NS, requests, reset_at), expected, rtol=0, atol=1e-12)
    requests, expected, reset_at = _remainder_unit(reset, dv)
    module = ThrFiringRemainder(MAX_THRUST, MIN_FIRE, baseThrustState=int(dv))
    np.testing.assert_allclose(run_module(module, PERIOD_NS, requests, reset_at), expected, rtol=0, atol=1e-12)


def _segments(requests, expected, reset_at):
    """The runs from a Reset, as the functions see them: only the calls with a period; a Reset starts a new
    sequence (the functions start off, without remainder)."""
    keep = _with_period(len(requests), reset_at)
    cut = len(requests) if reset_at is None else reset_at
    for part in (keep[keep < cut], keep[keep >= cut]):
        if len(part):
            yield requests[part], expected[part]


def _modes(fn, **params):
    """fn with the parameters: called eagerly, under jit with them as constants, and under jit as arguments."""
    return {
        "eager": lambda f: fn(f, **params),
        "jit": jax.jit(lambda f: fn(f, **params)),
        "jit-args": lambda f: jax.jit(lambda f, p: fn(f, **p))(f, params),
    }


@pytest.mark.parametrize("mode", ["eager", "jit", "jit-args"])
@pytest.mark.parametrize("reset, dv", UNIT_CASES)
def test_schmitt_basilisk_unit_test(reset, dv, mode):
    """test_thrFiringSchmitt.py's sequences; off-pulsing (dvOn) as the on-pulsing request f + F_max."""
    run = _modes(schmitt_on_times, max_thrust_N=0.5, period_s=0.5, min_on_time_s=MIN_FIRE, level_on=0.75,
                 level_off=0.25)[mode]
    for requests, expected in _segments(*_schmitt_unit(reset, dv)):
        f = requests + np.array(MAX_THRUST) if dv else requests
        np.testing.assert_allclose(run(f), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["eager", "jit", "jit-args"])
@pytest.mark.parametrize("reset, dv", UNIT_CASES)
def test_remainder_basilisk_unit_test(reset, dv, mode):
    """test_thrFiringRemainder.py's sequences; off-pulsing (dvOn) as the on-pulsing request f + F_max. The
    second thruster's four quarters of a minimum pulse make exactly one (a tie the C decides as >=)."""
    run = _modes(remainder_on_times, max_thrust_N=np.array(MAX_THRUST), period_s=0.5, min_on_time_s=MIN_FIRE)[mode]
    for requests, expected in _segments(*_remainder_unit(reset, dv)):
        f = requests + np.array(MAX_THRUST) if dv else requests
        np.testing.assert_allclose(run(f), expected, rtol=0, atol=1e-12)


# ---- long random sequences against the transcription


def random_requests(seed: int, ticks: int, max_thrust, min_fire, period_s, levels=(0.75, 0.25)):
    """Requests from below zero to above the maximum thrust, many of them within 1e-9 (relative) of a switching
    point: the Schmitt levels, the minimum on-time, a whole period, and fractions of the minimum on-time (for the
    remainder), plus slow drifts across the hysteresis band."""
    rng = np.random.default_rng(seed)
    F = np.broadcast_to(np.asarray(max_thrust, float), (4,))
    n = F.shape[0]
    f_min = min_fire * F / period_s  # the request whose on-time is the minimum on-time
    near = np.stack([levels[0] * f_min, levels[1] * f_min, f_min, F, f_min / 2, f_min / 3, f_min / 4])
    kind = rng.integers(0, 6, size=(ticks, n))
    uniform = rng.uniform(-0.2, 1.3, size=(ticks, n)) * F
    pick = near[rng.integers(0, near.shape[0], size=(ticks, n)), np.arange(n)]
    close = pick * (1 + 1e-9 * rng.choice([-1.0, 1.0], size=(ticks, n)) * rng.uniform(0.1, 1, size=(ticks, n)))
    small = rng.uniform(0, 1.1, size=(ticks, n)) * f_min
    # a random walk through [0, f_min]: the level crosses level_off and level_on back and forth
    drift = np.abs((np.cumsum(rng.normal(0, 0.08, size=(ticks, n)), axis=0) % 2.0) - 1.0) * f_min
    return np.select([kind == 0, kind == 1, kind == 2, kind == 3, kind == 4],
                     [uniform, close, small, drift, np.zeros((ticks, n))], -uniform)


# four thrusters of different maximum thrust and minimum on-time, the period in whole nanoseconds as Basilisk's
RANDOM_CASES = [
    # (seed, period_ns, max_thrust_N, min_on_time_s, level_on, level_off)
    (0, 500_000_000, [0.5, 1.0, 2.0, 22.0], 0.2, 0.75, 0.25),
    (1, 100_000_000, [1.0, 1.0, 1.0, 1.0], 0.02, 0.6, 0.4),
    (2, 1_000_000_000, [4.0, 0.25, 1.0, 10.0], 0.05, 0.75, 0.75),  # no hysteresis band
    (3, 250_000_000, [1.0, 2.0, 3.0, 4.0], 0.3, 0.9, 0.1),  # minimum on-time > period: no linear band
]


@pytest.mark.parametrize("seed, period_ns, max_thrust, min_fire, level_on, level_off", RANDOM_CASES)
def test_schmitt_random_against_transcription(seed, period_ns, max_thrust, min_fire, level_on, level_off):
    ticks = 2000
    period_s = diffNanoToSec(period_ns, 0)
    f = random_requests(seed, ticks, max_thrust, min_fire, period_s, (level_on, level_off))
    module = ThrFiringSchmitt(max_thrust, min_fire, level_on, level_off)
    requests = np.concatenate([np.zeros((2, 4)), f])  # the two calls without a period see some request
    expected = run_module(module, period_ns, requests)[_with_period(ticks + 2)]
    if seed in (0, 1):  # every branch taken many times, the hysteresis both ways
        assert min(module.counts.values()) > 50, module.counts
    got = jax.jit(lambda f: schmitt_on_times(f, max_thrust_N=jnp.asarray(max_thrust), period_s=period_s,
                                             min_on_time_s=min_fire, level_on=level_on, level_off=level_off))(f)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed, period_ns, max_thrust, min_fire, level_on, level_off", RANDOM_CASES)
def test_remainder_random_against_transcription(seed, period_ns, max_thrust, min_fire, level_on, level_off):
    ticks = 2000
    period_s = diffNanoToSec(period_ns, 0)
    f = random_requests(seed, ticks, max_thrust, min_fire, period_s, (level_on, level_off))
    module = ThrFiringRemainder(max_thrust, min_fire)
    requests = np.concatenate([np.zeros((2, 4)), f])
    expected = run_module(module, period_ns, requests)[_with_period(ticks + 2)]
    if seed != 3:  # (with t_min > period a pulse is always a saturated one)
        assert min(module.counts.values()) > 50, module.counts
    got = jax.jit(lambda f: remainder_on_times(f, max_thrust_N=jnp.asarray(max_thrust), period_s=period_s,
                                               min_on_time_s=min_fire))(f)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["eager", "jit", "jit-args"])
@pytest.mark.parametrize("per_thruster", [True, False])
def test_bitwise_the_c_arithmetic(mode, per_thruster):
    """Not an ulp apart from the C, eager or compiled: the same IEEE divisions (XLA would turn a division by a
    constant into a multiplication by its reciprocal) and no fused multiply-add, so the same decision at every
    threshold, ties included."""
    F = [0.3, 0.7, 1.3, 22.0] if per_thruster else [0.3] * 4
    period_ns, min_fire, levels = 300_000_000, 0.07, (0.7, 0.3)
    period_s = diffNanoToSec(period_ns, 0)
    f = random_requests(21, 1000, F, min_fire, period_s, levels)
    requests = np.concatenate([np.zeros((2, 4)), f])
    keep = _with_period(len(requests))
    F_arg = jnp.asarray(F) if per_thruster else 0.3
    schmitt = _modes(schmitt_on_times, max_thrust_N=F_arg, period_s=period_s, min_on_time_s=min_fire,
                     level_on=levels[0], level_off=levels[1])[mode]
    remainder = _modes(remainder_on_times, max_thrust_N=F_arg, period_s=period_s, min_on_time_s=min_fire)[mode]
    np.testing.assert_array_equal(schmitt(f), run_module(ThrFiringSchmitt(F, min_fire, *levels), period_ns,
                                                         requests)[keep])
    np.testing.assert_array_equal(remainder(f), run_module(ThrFiringRemainder(F, min_fire), period_ns,
                                                           requests)[keep])


def test_off_pulsing_is_the_shifted_request():
    """Basilisk's off-pulsing (baseThrustState = 1) equals on-pulsing with f + F_max, as the docstrings say."""
    F = [0.5, 1.0, 2.0, 22.0]
    f = random_requests(7, 500, F, 0.2, 0.5) - np.array(F)
    requests = np.concatenate([np.zeros((2, 4)), f])
    keep = _with_period(len(requests))
    schmitt = run_module(ThrFiringSchmitt(F, 0.2, 0.75, 0.25, baseThrustState=1), PERIOD_NS, requests)[keep]
    remainder = run_module(ThrFiringRemainder(F, 0.2, baseThrustState=1), PERIOD_NS, requests)[keep]
    shifted = f + np.array(F)
    np.testing.assert_allclose(schmitt_on_times(shifted, max_thrust_N=jnp.asarray(F), period_s=0.5,
                                                min_on_time_s=0.2), schmitt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(remainder_on_times(shifted, max_thrust_N=jnp.asarray(F), period_s=0.5,
                                                  min_on_time_s=0.2), remainder, rtol=0, atol=1e-12)


def test_per_thruster_parameters():
    """Per-thruster minimum on-times and levels: each thruster as if alone, with its own scalars."""
    F = np.array([0.5, 1.0, 2.0, 22.0])
    t_min = np.array([0.2, 0.05, 0.0, 0.4])
    l_on, l_off = np.array([0.75, 0.6, 0.9, 0.5]), np.array([0.25, 0.6, 0.1, 0.0])
    f = random_requests(11, 300, F, 0.2, 0.5)
    both = schmitt_on_times(f, max_thrust_N=F, period_s=0.5, min_on_time_s=t_min, level_on=l_on, level_off=l_off)
    rem = remainder_on_times(f, max_thrust_N=F, period_s=0.5, min_on_time_s=t_min)
    for j in range(4):
        alone = schmitt_on_times(f[:, j:j + 1], max_thrust_N=F[j], period_s=0.5, min_on_time_s=t_min[j],
                                 level_on=l_on[j], level_off=l_off[j])
        np.testing.assert_array_equal(both[:, j:j + 1], alone)
        alone = remainder_on_times(f[:, j:j + 1], max_thrust_N=F[j], period_s=0.5, min_on_time_s=t_min[j])
        np.testing.assert_array_equal(rem[:, j:j + 1], alone)


# ---- invariants

MODULATORS = {
    "schmitt": lambda f, **kw: schmitt_on_times(f, level_on=0.75, level_off=0.25, **kw),
    "remainder": remainder_on_times,
}


@pytest.mark.parametrize("name", MODULATORS)
@pytest.mark.parametrize("min_fire", [0.2, 0.5, 0.7])
def test_on_time_set(name, min_fire):
    """On-times are 0, t_min, in [t_min, period) or 1.1 period: never in (0, t_min); at most 1.1 period, except
    the Schmitt trigger's t_min where t_min > 1.1 period (as in Basilisk)."""
    F, period = jnp.array([0.5, 1.0, 2.0, 22.0]), 0.5
    f = random_requests(3, 1000, F, min_fire, period)
    t = np.asarray(MODULATORS[name](f, max_thrust_N=F, period_s=period, min_on_time_s=min_fire))
    zero, full, pulse = t == 0.0, t == 1.1 * period, t == min_fire
    linear = (t >= min_fire) & (t < period)
    assert np.all(zero | full | pulse | linear)
    assert np.all((t >= 0) & (t <= max(1.1 * period, min_fire if name == "schmitt" else 0.0)))
    assert zero.any() and (full.any() or (name == "schmitt" and min_fire > period))
    assert linear.any() == (min_fire < period)


@pytest.mark.parametrize("name", MODULATORS)
def test_zero_and_negative_requests_give_zero(name):
    f = jnp.concatenate([jnp.zeros((50, 3)), -jnp.abs(jnp.asarray(np.random.default_rng(0).normal(size=(50, 3))))])
    t = MODULATORS[name](f, max_thrust_N=1.0, period_s=0.5, min_on_time_s=0.1)
    np.testing.assert_array_equal(t, 0.0)


@pytest.mark.parametrize("name", MODULATORS)
def test_zero_minimum_on_time_is_the_ideal_modulator(name):
    """t_min = 0: period f / F_max below a whole period ("none"), Basilisk's 1.1 period from there on."""
    F, period = jnp.array([0.5, 1.0, 2.0, 22.0]), 0.1
    f = random_requests(5, 1000, F, 0.02, period)
    t = MODULATORS[name](f, max_thrust_N=F, period_s=period, min_on_time_s=0.0)
    ideal = period * np.maximum(f, 0) / np.asarray(F)
    np.testing.assert_allclose(t, np.where(ideal >= period, 1.1 * period, ideal), rtol=1e-15, atol=0)
    g = jax.grad(lambda f: MODULATORS[name](f, max_thrust_N=F, period_s=period, min_on_time_s=0.0).sum())(f)
    assert np.all(np.isfinite(g))


def test_schmitt_holds_between_the_levels():
    """A request between level_off and level_on keeps the last state: on after a firing, off after a stop."""
    f = jnp.array([[0.11], [0.16], [0.11], [0.11], [0.05], [0.11], [0.3], [0.11]])
    t = schmitt_on_times(f, max_thrust_N=0.5, period_s=0.5, min_on_time_s=0.2, level_on=0.75, level_off=0.25)
    np.testing.assert_allclose(t[:, 0], [0.0, 0.2, 0.2, 0.2, 0.0, 0.0, 0.3, 0.2], rtol=0, atol=1e-15)


def test_remainder_carries_to_a_pulse():
    """0.05 N of 0.5 N each 0.5 s is a quarter of a 0.2 s pulse: one pulse every fourth tick, differentiable in
    every request that went into it."""
    f = jnp.full((8, 1), 0.05)

    def on_times(f):
        return remainder_on_times(f, max_thrust_N=0.5, period_s=0.5, min_on_time_s=0.2)

    np.testing.assert_allclose(on_times(f)[:, 0], [0, 0, 0, 0.2, 0, 0, 0, 0.2], rtol=0, atol=1e-15)
    f = f.at[0, 0].add(0.001)  # ticks 0 to 3 then ask for 0.201 s: the pulse at tick 3 spends it all
    g = jax.grad(lambda f: on_times(f)[3, 0])(f)
    np.testing.assert_allclose(g[:, 0], [1.0, 1.0, 1.0, 1.0, 0, 0, 0, 0], rtol=1e-15)  # d t / d f = period / F


@pytest.mark.parametrize("name", MODULATORS)
def test_gradients(name):
    """Between the switching points the on-times are linear in the requests and smooth in the parameters."""
    f = jnp.array([[0.3, 0.04, 0.9], [0.25, 0.3, 0.6], [0.12, 0.06, 0.45], [0.33, 0.07, 0.7]])

    def on_times(f, F, period, t_min):
        return MODULATORS[name](f, max_thrust_N=F, period_s=period, min_on_time_s=t_min)

    check_grads(on_times, (f, jnp.array([1.0, 1.0, 1.0]), jnp.asarray(1.0), jnp.asarray(0.2)), order=1,
                modes=("fwd", "rev"), eps=1e-6)


def test_vmap_and_jit():
    F = jnp.array([0.5, 1.0, 2.0, 22.0])
    f = jnp.stack([random_requests(s, 200, F, 0.2, 0.5) for s in range(3)])
    params = {"max_thrust_N": F, "period_s": 0.5, "min_on_time_s": 0.2}
    for fn in MODULATORS.values():
        batched = jax.jit(jax.vmap(lambda f, fn=fn: fn(f, **params)))(f)
        for b in range(3):  # bitwise: the thrust limit vmap broadcasts is divided by, not multiplied by 1 / F
            np.testing.assert_array_equal(batched[b], fn(f[b], **params))


def test_empty_sequence():
    t = schmitt_on_times(jnp.zeros((0, 4)), max_thrust_N=1.0, period_s=0.5, min_on_time_s=0.2)
    assert t.shape == (0, 4) and t.dtype == jnp.float64


# ---- errors

GOOD = {"max_thrust_N": 1.0, "period_s": 0.5, "min_on_time_s": 0.2}


@pytest.mark.parametrize("name", MODULATORS)
@pytest.mark.parametrize("change, match", [
    ({"max_thrust_N": 0.0}, "max_thrust_N must be > 0"),
    ({"max_thrust_N": jnp.array([1.0, -1.0, 1.0])}, "max_thrust_N must be > 0"),
    ({"max_thrust_N": jnp.array([1.0, 1.0])}, r"max_thrust_N must be a scalar or of shape \(3,\)"),
    ({"period_s": 0.0}, "period_s must be > 0"),
    ({"period_s": float("nan")}, "period_s must be > 0"),
    ({"period_s": jnp.array([0.5, 0.5, 0.5])}, "period_s must be a scalar"),
    ({"min_on_time_s": -0.1}, "min_on_time_s must be >= 0"),
    ({"min_on_time_s": jnp.ones((3, 1))}, "min_on_time_s must be a scalar or of shape"),
])
def test_bad_parameters_raise(name, change, match):
    with pytest.raises(ValueError, match=match):
        MODULATORS[name](jnp.zeros((5, 3)), **(GOOD | change))


@pytest.mark.parametrize("name", MODULATORS)
@pytest.mark.parametrize("shape", [(5,), (5, 3, 1), ()])
def test_bad_force_shape_raises(name, shape):
    with pytest.raises(ValueError, match=r"force_N must be 2-D, \(ticks, thrusters\)"):
        MODULATORS[name](jnp.zeros(shape), **GOOD)


@pytest.mark.parametrize("levels, match", [
    ({"level_on": 0.25, "level_off": 0.75}, "level_off must be <= level_on"),
    ({"level_on": 0.5, "level_off": -0.1}, "level_off must be >= 0"),
    ({"level_on": jnp.array([0.75, 0.3, 0.75]), "level_off": 0.4}, "level_off must be <= level_on"),
])
def test_bad_levels_raise(levels, match):
    with pytest.raises(ValueError, match=match):
        schmitt_on_times(jnp.zeros((5, 3)), **GOOD, **levels)


def test_traced_bad_parameters_raise_at_run_time():
    """Under jit a traced parameter cannot be checked before tracing: equinox.error_if checks it when it runs."""
    run = jax.jit(lambda F, t_min: remainder_on_times(jnp.ones((4, 2)), max_thrust_N=F, period_s=0.5,
                                                      min_on_time_s=t_min))
    np.testing.assert_allclose(run(1.0, 0.2)[1], [0.55, 0.55])
    with pytest.raises(Exception, match="max_thrust_N must be > 0"):
        jax.block_until_ready(run(-1.0, 0.2))
    with pytest.raises(Exception, match="min_on_time_s must be >= 0"):
        jax.block_until_ready(run(1.0, -0.2))
    levels = jax.jit(lambda on, off: schmitt_on_times(jnp.ones((4, 2)), **GOOD, level_on=on, level_off=off))
    with pytest.raises(Exception, match="level_off must be <= level_on"):
        jax.block_until_ready(levels(0.2, 0.3))


def test_module_is_public():
    import formation_jax as fj

    assert fj.actuators is actuators
    assert set(actuators.__all__) == {"schmitt_on_times", "remainder_on_times"}
