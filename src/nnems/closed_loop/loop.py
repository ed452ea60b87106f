"""The closed loop ``f -> controller -> f_n -> plant -> f`` at fixed PV power.

In operation the controller reads the frequency that its own last set-points produced
(docs/model/learned_controller.md). With ``g(f) = plant(controller(P_pv, f))`` the loop
iterates ``f_{k+1} = g(f_k)``; it settles at a fixed point ``f* = g(f*)`` only where the
loop gain ``|g'(f*)|`` is below one (the contraction condition), which the paper leaves
unproven. :func:`iterate_fixed_point` runs the iteration and measures the gain by central
finite differences through controller and plant.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

__all__ = [
    "FixedPoint",
    "controller_inputs",
    "iterate_delayed",
    "iterate_fixed_point",
    "loop_gain",
    "loop_map",
    "samples_to_settle",
    "steffensen",
]

ControllerFn = Callable[[np.ndarray], np.ndarray]
PlantFn = Callable[[np.ndarray], float]


class FixedPoint(NamedTuple):
    """Result of :func:`iterate_fixed_point`.

    Attributes
    ----------
    f_star : float
        Last iterate of the frequency [p.u.] (the fixed point if converged).
    f_n_star : numpy.ndarray
        The controller's set-points at ``f_star`` [p.u.], shape (N,).
    iterations : int
        Controller-plant evaluations made by the iteration.
    converged : bool
        ``|f_{k+1} - f_k| <= tol`` was reached within ``max_iter``.
    loop_gain : float
        ``|d f_next / d f|`` at ``f_star`` [-], central finite difference; NaN if the
        iteration left the finite numbers.
    """

    f_star: float
    f_n_star: np.ndarray
    iterations: int
    converged: bool
    loop_gain: float


def controller_inputs(p_pv: np.ndarray, f: float) -> np.ndarray:
    """``[P_pv_1..N, f]``, a new array: ``np.append``'s values without its overhead (the
    loop builds one at every evaluation of the controller)."""
    x = np.empty(p_pv.size + 1)
    x[:-1] = p_pv
    x[-1] = f
    return x


def loop_map(
    controller: ControllerFn, plant: PlantFn, p_pv: np.ndarray
) -> Callable[[float], float]:
    """``g(f) = plant(controller([P_pv..., f]))`` at fixed PV power.

    Parameters
    ----------
    controller : callable
        ``(N+1,)`` raw inputs ``(P_pv [kW], f [p.u.])`` -> ``(N,)`` f_n [p.u.].
    plant : callable
        ``f_n (N,) [p.u.] -> f [p.u.]``, e.g. the exact droop power flow.
    p_pv : numpy.ndarray
        PV power used per DG [kW], shape (N,).

    Returns
    -------
    callable
        ``f [p.u.] -> f_next [p.u.]``.
    """
    p_pv = np.asarray(p_pv, dtype=np.float64).reshape(-1)

    def g(f: float) -> float:
        return float(plant(np.asarray(controller(controller_inputs(p_pv, f)), dtype=np.float64)))

    return g


def iterate_fixed_point(
    controller: ControllerFn,
    plant: PlantFn,
    p_pv: np.ndarray,
    f0: float,
    tol: float = 1e-9,
    max_iter: int = 50,
    fd_step: float = 1e-6,
) -> FixedPoint:
    """Iterate the closed loop from ``f0`` to its fixed point and measure the loop gain.

    Parameters
    ----------
    controller, plant, p_pv
        As in :func:`loop_map`.
    f0 : float
        Starting frequency [p.u.].
    tol : float
        Convergence when successive frequencies differ by at most this [p.u.].
    max_iter : int
        Iterations at most.
    fd_step : float
        Half-width of the central difference for the gain [p.u.], relative to
        ``max(1, |f|)``. It must exceed the
        plant's own solver tolerance by orders of magnitude, or the gain is noise.

    Returns
    -------
    FixedPoint
    """
    g = loop_map(controller, plant, p_pv)
    p_pv = np.asarray(p_pv, dtype=np.float64).reshape(-1)
    f = float(f0)
    converged = False
    iterations = 0
    for iterations in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        f_next = g(f)
        if not np.isfinite(f_next):
            f = f_next
            break
        step = abs(f_next - f)
        f = f_next
        if step <= tol:
            converged = True
            break
    if np.isfinite(f):
        gain = loop_gain(g, f, fd_step)
        f_n = np.asarray(controller(controller_inputs(p_pv, f)), dtype=np.float64)
    else:
        gain, f_n = float("nan"), np.full(p_pv.size, np.nan)
    return FixedPoint(f, f_n, iterations, converged, float(gain))


def loop_gain(g: Callable[[float], float], f: float, fd_step: float = 1e-6) -> float:
    """``|g'(f)|``, the loop gain at ``f``, by a central difference [-].

    The half-width is ``fd_step max(1, |f|)`` [p.u.]: relative to ``|f|``, since a diverged
    iterate can be far from 1 p.u., where a fixed 1e-6 would be lost to rounding; it must
    exceed the plant's own solver tolerance by orders of magnitude, or the gain is noise.
    """
    h = fd_step * max(1.0, abs(f))
    return abs(g(f + h) - g(f - h)) / (2.0 * h)


def steffensen(
    g: Callable[[float], float], f0: float, tol: float, max_rounds: int = 8
) -> tuple[float, bool]:
    """The fixed point ``f* = g(f*)`` by Steffensen's method from ``f0``.

    Each round takes two evaluations, ``f_b = g(f_a)`` and ``f_c = g(f_b)``, and Aitken's
    extrapolation ``f_a - (f_b - f_a)^2 / (f_c - 2 f_b + f_a)`` (quadratic convergence where
    ``g'(f*) != 1``). Converged when a step or the extrapolation moves by at most ``tol``.

    Returns
    -------
    f_star : float
        The fixed point, or ``f0`` when not converged [p.u.].
    converged : bool
        False after ``max_rounds`` rounds or when ``g`` left the finite numbers.
    """
    f_a = f0
    for _ in range(max_rounds):
        f_b = g(f_a)
        f_c = g(f_b)
        if not (np.isfinite(f_b) and np.isfinite(f_c)):
            break
        if abs(f_b - f_a) <= tol:
            return f_a, True
        denominator = f_c - 2.0 * f_b + f_a
        f_next = f_c if denominator == 0.0 else f_a - (f_b - f_a) ** 2 / denominator
        if abs(f_next - f_a) <= tol:
            return f_next, True
        f_a = f_next
    return f0, False


def samples_to_settle(gain: float, error0: float, tol: float, delay: int = 0) -> float:
    """EMS samples a contraction of gain ``gain`` needs from an error ``error0`` down to
    ``tol``, with set-points that arrive ``delay`` samples after they were computed.

    Without delay the error is ``e_k = g^k e_0``, so ``n_0 = ceil(log(tol / e_0) / log g)``
    samples. With a delay of ``d`` samples the sampled loop is ``e_{k+1} = g e_{k-d}``, and
    for its first ``d`` samples the inverters still hold the set-points of before (error
    ``e_0``, as :func:`iterate_delayed` runs it): every factor ``g`` takes ``d + 1`` samples,
    so ``(d + 1) n_0`` samples. The rate per sample is ``g^(1/(d+1))``; all ``d + 1`` roots of
    ``z^(d+1) = g`` have that modulus, so the loop still converges exactly where ``|g| < 1``.
    1 when already within ``tol``; NaN when ``|g| >= 1`` (no contraction).
    """
    if not abs(gain) < 1.0 or delay < 0:
        return float("nan")
    if error0 <= tol:
        return 1.0
    n0 = float(np.ceil(np.log(tol / error0) / np.log(abs(gain)))) if gain != 0.0 else 1.0
    return (delay + 1) * n0


def iterate_delayed(
    g_of_setpoints: Callable[[np.ndarray], float],
    policy: Callable[[float], np.ndarray],
    f0: float,
    held: np.ndarray,
    samples: int,
    delay: int,
) -> tuple[np.ndarray, float, bool]:
    """Run the sampled loop with delay: the set-points computed at sample ``k`` from the
    frequency then are applied from sample ``k + delay`` on.

    Parameters
    ----------
    g_of_setpoints : callable
        ``f_n (N,) -> f`` [p.u.], the plant at the applied set-points (NaN: no solution).
    policy : callable
        ``f [p.u.] -> f_n (N,)`` [p.u.], the controller at the measured frequency.
    f0 : float
        The frequency at the first sample [p.u.].
    held : numpy.ndarray
        The set-points the inverters apply before the first computed one arrives [p.u.].
    samples : int
        Samples to run.
    delay : int
        Delay in samples (0: applied at once).

    Returns
    -------
    applied : numpy.ndarray
        The set-points in force after the last sample with an operating point [p.u.]
        (``held`` if the first one failed).
    f : float
        Their frequency [p.u.] (``f0`` if the first one failed).
    failed : bool
        The plant had no operating point at some sample; the loop stopped there.
    """
    pending: list[np.ndarray] = [np.asarray(held, dtype=float)] * delay
    f, applied = float(f0), np.asarray(held, dtype=float)
    for _ in range(samples):
        pending.append(np.asarray(policy(f), dtype=float))
        trial = pending.pop(0)
        f_trial = float(g_of_setpoints(trial))
        if not np.isfinite(f_trial):
            return applied, f, True
        applied, f = trial, f_trial
    return applied, f, False
