"""One integration step of the reduced-order droop-inverter model, compiled (numba).

:func:`nnems.closed_loop.dynamics.simulate` advances the model by fixed steps; each RK4 step
evaluates the right-hand side four times, and each evaluation solves the load buses. In
Python that is four calls of ``_Plant.rhs`` with their array temporaries, 102-108 us a step
(``benchmarks/bench_dynamics.py``), of which the load-bus iteration itself is a small part.
:func:`plant_step` does the whole step in one call: the stages' states, each stage's
frequencies, DG voltages, load-bus solve
(:func:`nnems.closed_loop.load_bus_iteration.solve_load_buses`) and derivatives, and their
combination. ``_Plant.rhs`` with the numpy load-bus iteration stays the tested reference
(``SimulationParameters(network_kernel="numpy")``).

The arithmetic is the reference's, operation for operation and in its order (the common
frequency is summed as numpy sums, :func:`numpy_sum`, for up to :data:`MAX_DG` DGs), so that the
two agree to rounding;
IEEE double without fast-math, ``error_model="numpy"`` (a division by zero gives inf or NaN,
which the load-bus iteration reports as not converged).

Two things are left to the caller, in Python, because they need numpy's LAPACK or an
exception: refactorising ``Z_0`` when a stage's frequency is more than ``refactor_df`` from the
factorised one (the step stops before that stage's solve and reports it; the caller
refactorises at that frequency and resumes the step from the same stage, so the solves are
the reference's), and raising when a solve does not converge.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nnems.closed_loop import load_bus_iteration
from nnems.closed_loop.load_bus_iteration import solve_load_buses
from nnems.numba_cache import cache_depends_on

__all__ = [
    "MAX_DG",
    "STEP_DONE",
    "STEP_NOT_CONVERGED",
    "STEP_REFACTORISE",
    "numpy_sum",
    "plant_step",
]

#: :func:`plant_step` finished every stage (and the state update, when asked).
STEP_DONE = 0
#: A stage's frequency is too far from the factorised one: refactorise, resume at the stage.
STEP_REFACTORISE = 1
#: A stage's load-bus solve did not converge.
STEP_NOT_CONVERGED = 2

#: Most DGs :func:`numpy_sum` adds in numpy's order (one block of numpy's pairwise
#: summation; above it numpy recurses, which a cached numba function must not).
MAX_DG = 128


@njit(cache=True)
def numpy_sum(values, n):  # noqa: ANN001, ANN201 - numba
    """``values[:n].sum()`` in numpy's order of additions, for ``n <= MAX_DG``.

    Below 8 terms numpy adds in sequence; up to 128 it keeps 8 running sums and adds them as
    a tree (its pairwise summation's block). The same order gives the same rounding, so a
    compiled mean equals numpy's bit for bit.
    """
    if n < 8:
        total = 0.0
        for i in range(n):
            total += values[i]
        return total
    partial = np.empty(8)
    for j in range(8):
        partial[j] = values[j]
    i = 8
    while i < n - n % 8:
        for j in range(8):
            partial[j] += values[i + j]
        i += 8
    total = ((partial[0] + partial[1]) + (partial[2] + partial[3])) + (
        (partial[4] + partial[5]) + (partial[6] + partial[7])
    )
    while i < n:
        total += values[i]
        i += 1
    return total


@njit(cache=True, error_model="numpy")
def plant_step(
    x, f_n, p_mppt_kw, p0, q0, dt, n_stages, advance, stage_from,
    stage_rates, stage_f, v_l, z_ll0, y_ll0, f_factor, refactor_df,
    s_dg_first, v_l_first, x_next,
    m_p, n_q, v_n, omega_base, omega_c, tau_pv, s_base_kva,
    rate_per_cell_kw, eta_charge, eta_discharge,
    from_bus, to_bus, is_dg, position, r, x_line, others, dg_bus,
    a_p, a_q, k_pf, k_qf, constant_power, tol, max_iter,
):  # fmt: skip
    """One RK4 step (``n_stages`` 4) or forward-Euler step (1) of the droop-inverter model.

    States are the rows of ``x`` (5, n_dg): 0 delta [rad], 1 P_f [p.u.], 2 Q_f [p.u.],
    3 P_pv [kW], 4 SoC [%]; the set-points ``f_n`` [p.u.], the MPPT powers [kW] and the
    nominal loads ``p0``, ``q0`` [p.u. per bus] are held over the step.

    Parameters
    ----------
    x, f_n, p_mppt_kw, p0, q0 : numpy.ndarray
        The state at the step's start and the inputs held over it; not modified.
    dt : float
        Step [s].
    n_stages : int
        4 (RK4) or 1 (the right-hand side at ``x`` only: forward Euler, or the last
        sample, which is not advanced).
    advance : bool
        Write the state at the step's end to ``x_next``.
    stage_from : int
        First stage to evaluate: 0, or the stage a :data:`STEP_REFACTORISE` stopped at (the
        earlier stages' rates are in ``stage_rates``).
    stage_rates : numpy.ndarray, shape (4, 5, n_dg)
        Each stage's derivatives [rad/s], [p.u./s], [p.u./s], [kW/s], [%/s]; written.
    stage_f : numpy.ndarray, shape (4,)
        Each stage's common frequency ``mean_i omega_i`` [p.u.]; written.
    v_l : numpy.ndarray of complex
        Warm start of the load-bus voltages; replaced by each stage's solution.
    z_ll0, y_ll0, f_factor : the factorised ``Z_0``, the ``Y_LL`` it inverts, and its
        frequency [p.u.].
    refactor_df : float
        Largest ``|f - f_factor|`` solved with this ``Z_0`` [p.u.].
    s_dg_first, v_l_first : numpy.ndarray of complex
        Written with the first stage's DG powers and load-bus voltages (the step's sample).
    x_next : numpy.ndarray, shape (5, n_dg)
        Written with the state at the step's end when ``advance``.
    m_p, n_q, v_n : numpy.ndarray, shape (n_dg,)
        Droop slopes [p.u./p.u.] and no-load voltages [p.u.].
    omega_base, omega_c, tau_pv, s_base_kva : float
        ``2 pi f_base`` [rad/s], the measurement filters' cut-off [rad/s], the PV time
        constant [s], the power base [kVA].
    rate_per_cell_kw : numpy.ndarray, shape (n_dg,)
        SoC rate per kW drawn from the cells (``Battery.soc_rate_per_cell_kw``) [%/s per kW];
        the cells give ``P_bat / eta_discharge`` when ``P_bat > 0`` (discharging) and take
        ``P_bat eta_charge`` when charging, as ``Battery.cell_power_kw``.
    eta_charge, eta_discharge : float
        Converter efficiencies.
    from_bus ... max_iter
        The network and the load-bus iteration, as :func:`solve_load_buses`.

    Returns
    -------
    status : int
        :data:`STEP_DONE`, :data:`STEP_REFACTORISE` or :data:`STEP_NOT_CONVERGED`.
    stage : int
        The stage that stopped the step (``n_stages`` when done); its frequency is
        ``stage_f[stage]``.
    change : float
        The last change of a solve that did not converge [p.u.]; 0 otherwise.
    """
    n_dg = x.shape[1]
    state = np.empty_like(x)
    omega = np.empty(n_dg)
    v_d = np.empty(n_dg, dtype=np.complex128)
    for stage in range(stage_from, n_stages):
        # The stage's state, as the reference forms x + 0.5 dt k1, x + 0.5 dt k2, x + dt k3.
        if stage == 0:
            state[:, :] = x
        else:
            weight = dt if stage == 3 else 0.5 * dt
            for row in range(5):
                for i in range(n_dg):
                    state[row, i] = x[row, i] + weight * stage_rates[stage - 1, row, i]
        for i in range(n_dg):
            omega[i] = f_n[i] - m_p[i] * state[1, i]
        f = numpy_sum(omega, n_dg) / n_dg
        stage_f[stage] = f
        if abs(f - f_factor) > refactor_df:
            return STEP_REFACTORISE, stage, 0.0
        for i in range(n_dg):
            e = v_n[i] - n_q[i] * state[2, i]
            v_d[i] = e * np.exp(1j * state[0, i])
        converged, change, s_dg, v_l_new = solve_load_buses(
            from_bus, to_bus, is_dg, position, r, x_line, f, z_ll0, y_ll0, v_d, v_l,
            others, dg_bus, p0, q0, a_p, a_q, k_pf, k_qf, constant_power, tol, max_iter,
        )  # fmt: skip
        if not converged:
            return STEP_NOT_CONVERGED, stage, change
        v_l[:] = v_l_new
        if stage == 0:
            s_dg_first[:] = s_dg
            v_l_first[:] = v_l_new
        for i in range(n_dg):
            p_bat_kw = s_dg[i].real * s_base_kva - state[3, i]
            if p_bat_kw > 0:
                p_cell_kw = p_bat_kw / eta_discharge
            else:
                p_cell_kw = p_bat_kw * eta_charge
            stage_rates[stage, 0, i] = omega_base * (omega[i] - f)
            stage_rates[stage, 1, i] = omega_c * (s_dg[i].real - state[1, i])
            stage_rates[stage, 2, i] = omega_c * (s_dg[i].imag - state[2, i])
            stage_rates[stage, 3, i] = (p_mppt_kw[i] - state[3, i]) / tau_pv
            stage_rates[stage, 4, i] = -rate_per_cell_kw[i] * p_cell_kw
    if advance:
        if n_stages == 4:
            sixth = dt / 6.0
            for row in range(5):
                for i in range(n_dg):
                    x_next[row, i] = x[row, i] + sixth * (
                        stage_rates[0, row, i]
                        + 2.0 * stage_rates[1, row, i]
                        + 2.0 * stage_rates[2, row, i]
                        + stage_rates[3, row, i]
                    )
        else:
            for row in range(5):
                for i in range(n_dg):
                    x_next[row, i] = x[row, i] + dt * stage_rates[0, row, i]
    return STEP_DONE, n_stages, 0.0


# plant_step's cached code contains the load-bus solve of the other module: an edit there must
# recompile it too, which numba alone does not see (nnems.numba_cache).
cache_depends_on(plant_step, load_bus_iteration)
