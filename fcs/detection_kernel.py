"""The per-step arithmetic of actuator failure detection (:mod:`fcs.detection`) as two kernels (one source,
compiled or interpreted: docs/decisions/solver.md SOL-10): the onboard actuator model's step, and one sample's
residuals, peaks and evidence counters. Declarations, locks, probing and clearing stay in Python: they happen a few
times a flight.

Every operation is the scalar formula of :mod:`fcs.detection`'s docstring in the order written, so the compiled and
the interpreted paths, and the lists-of-floats form this replaced, compute the same IEEE operations.

Layouts (rows of float64 arrays, one column per actuator, ordered as u):

- the model's ``coefficients`` (:data:`COEFFICIENT_ROWS`): a11 a12 a21 a22 b1 b2 (the ZOH discretisation),
  rate, -rate, rate * dt, -(rate * dt), u_min, u_max;
- the model's ``state``: predicted position, predicted rate;
- the detector's ``thresholds`` (:data:`THRESHOLD_ROWS`): still (|change| per sample), stuck residual, slow
  residual, OFF's largest reading and OFF's least prediction (the last two for the thrusts, the first n columns);
- the detector's ``memory`` (:data:`MEMORY_ROWS`): last reading, last residual, largest |residual| (healthy, armed,
  settled samples), healthy (1.0) or declared (0.0);
- the detector's ``counts`` (int64, :data:`COUNT_ROWS`): OFF (first n columns), STUCK, SLOW evidence counters.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from plumbing import compiled

__all__ = ["COEFFICIENT_ROWS", "COUNT_ROWS", "MEMORY_ROWS", "THRESHOLD_ROWS", "model_step", "observe", "run_model_step",
           "run_observe", "warm_up"]

COEFFICIENT_ROWS = 12
THRESHOLD_ROWS = 5
STILL, STUCK_RESIDUAL, SLOW_RESIDUAL, OFF_MEASURED_MAX, OFF_PREDICTED_MIN = range(THRESHOLD_ROWS)
MEMORY_ROWS = 4
MEASURED, RESIDUAL, PEAK, HEALTHY = range(MEMORY_ROWS)
COUNT_ROWS = 3
OFF, STUCK, SLOW = range(COUNT_ROWS)


def model_step(coefficients: Any, state: Any, command: Any) -> None:
    """One control period of the onboard model with ``command`` held: per actuator ``x+ = a11 x + a12 v + b1 u``,
    ``v+ = a21 x + a22 v + b2 u``, v+ clipped to the rate, the position change to rate * dt; when any position
    leaves its limits, every position is clipped into them and the rate of each one that left is zeroed (a value
    on a bound stays as it is)."""
    m = len(command)
    clamped = False
    for j in range(m):
        x = state[0][j]
        v = state[1][j]
        u = command[j]
        x_new = coefficients[0][j] * x + coefficients[1][j] * v + coefficients[4][j] * u
        v_new = coefficients[2][j] * x + coefficients[3][j] * v + coefficients[5][j] * u
        if v_new < coefficients[7][j]:
            v_new = coefficients[7][j]
        elif v_new > coefficients[6][j]:
            v_new = coefficients[6][j]
        change = x_new - x
        if change < coefficients[9][j]:
            change = coefficients[9][j]
        elif change > coefficients[8][j]:
            change = coefficients[8][j]
        x_new = x + change
        if x_new < coefficients[10][j] or x_new > coefficients[11][j]:
            clamped = True
        state[0][j] = x_new
        state[1][j] = v_new
    if clamped:
        for j in range(m):
            if state[0][j] < coefficients[10][j]:
                state[0][j] = coefficients[10][j]
                state[1][j] = 0.0
            elif state[0][j] > coefficients[11][j]:
                state[0][j] = coefficients[11][j]
                state[1][j] = 0.0


def observe(values: Any, settled: bool, n: int, samples: Any, model_state: Any, thresholds: Any, memory: Any,
            counts: Any) -> int:
    """One armed sample of readings ``values``: residual = reading - prediction, the change since the last
    reading, the peaks (when ``settled``), the OFF / STUCK / SLOW counters (+1 while their condition holds, else
    0). Returns 1 when a counter reached its ``samples`` (OFF, STUCK, SLOW) on a settled sample, 0 when not, and
    -1, changing nothing, when a reading is not finite."""
    m = len(values)
    for j in range(m):
        if not math.isfinite(values[j]):
            return -1
    reached = False
    for j in range(m):
        reading = values[j]
        predicted = model_state[0][j]
        residual = reading - predicted
        change = reading - memory[MEASURED][j]
        memory[MEASURED][j] = reading
        memory[RESIDUAL][j] = residual
        abs_residual = abs(residual)
        if settled:
            weighted = abs_residual * memory[HEALTHY][j]
            if weighted > memory[PEAK][j]:
                memory[PEAK][j] = weighted
        if j < n:
            if reading <= thresholds[OFF_MEASURED_MAX][j] and predicted >= thresholds[OFF_PREDICTED_MIN][j]:
                counts[OFF][j] += 1
            else:
                counts[OFF][j] = 0
            if counts[OFF][j] >= samples[OFF]:
                reached = True
        still = abs(change) <= thresholds[STILL][j]
        if abs_residual > thresholds[STUCK_RESIDUAL][j] and still:
            counts[STUCK][j] += 1
        else:
            counts[STUCK][j] = 0
        chasing = not still and (change > 0.0) == (residual < 0.0)
        if abs_residual > thresholds[SLOW_RESIDUAL][j] and chasing:
            counts[SLOW][j] += 1
        else:
            counts[SLOW][j] = 0
        if counts[STUCK][j] >= samples[STUCK] or counts[SLOW][j] >= samples[SLOW]:
            reached = True
    return 1 if settled and reached else 0


_kernels: dict[str, Any] = {}


def _load() -> dict[str, Any]:
    """The compiled kernels (loaded from numba's cache, or compiled, on the first call; specialised once for the
    argument types the detector passes, writable C float64 / int64 arrays, then closed to compilation), or an empty
    dict on the interpreted path."""
    if not _kernels and compiled.enabled():
        m = 4
        state = np.zeros((2, m))
        model = compiled.compile_kernel(model_step)
        model(np.zeros((COEFFICIENT_ROWS, m)), state, np.zeros(m))
        sample = compiled.compile_kernel(observe)
        sample(np.zeros(m), True, 2, np.ones(COUNT_ROWS, dtype=np.int64), state, np.zeros((THRESHOLD_ROWS, m)),
               np.zeros((MEMORY_ROWS, m)), np.zeros((COUNT_ROWS, m), dtype=np.int64))
        for kernel in (model, sample):
            kernel.disable_compile()  # another argument type would be a compile in a step: a TypeError instead
        _kernels.update(model_step=model, observe=sample)
    return _kernels


def run_model_step(coefficients: np.ndarray, coefficient_values: list[list[float]], state: np.ndarray,
                   command: np.ndarray) -> None:
    """:func:`model_step` on float64 arrays, ``state`` written in place: compiled, or the function itself on lists of
    Python floats (``coefficient_values``: the coefficients as lists, made once by the caller)."""
    kernels = _load()
    if kernels:
        kernels["model_step"](coefficients, state, command)
        return
    values = state.tolist()
    model_step(coefficient_values, values, command.tolist())
    state[:] = values


def run_observe(values: np.ndarray, settled: bool, n: int, samples: np.ndarray, model_state: np.ndarray,
                thresholds: np.ndarray, memory: np.ndarray, counts: np.ndarray) -> int:
    """:func:`observe` on the arrays (``memory`` and ``counts`` written in place): compiled, or the function itself on
    lists of Python numbers."""
    kernels = _load()
    if kernels:
        return int(kernels["observe"](values, settled, n, samples, model_state, thresholds, memory, counts))
    memory_values, count_values = memory.tolist(), counts.tolist()
    reached = observe(values.tolist(), settled, n, samples.tolist(), model_state.tolist(), thresholds.tolist(),
                      memory_values, count_values)
    memory[:] = memory_values
    counts[:] = count_values
    return reached


def warm_up() -> str:
    """Load the kernels now (:func:`_load`), so no control step pays for it; returns ``"compiled"`` or
    ``"python"``."""
    return "compiled" if _load() else "python"
