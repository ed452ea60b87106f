"""The droop power flow's Newton iteration, compiled (numba).

The same equations as :func:`nnems.grid.powerflow._evaluate`, the numpy formulation that
stays the tested reference: the power mismatch ``S_network + S_load - S_inverter`` of every
bus, active rows first, and its analytic Jacobian with respect to ``[theta[1:], v, f]``. Here
they are written as loops over the branches and buses of one network, without numpy's
per-call overhead: a warm-started solve of the CIGRE feeder (18 buses, 36 unknowns) took
107 us against 679 us (``benchmarks/bench_powerflow.py``, both in one run). Why it matters:
the closed-loop month solves about 7.5 power flows a step, and the learning stage checks
every learned set-point through one.

The arithmetic is IEEE double without fast-math, so results are deterministic; they equal the
numpy formulation's to rounding (sums are taken in another order), which the tests bound.
``cache=True`` keeps the compiled code in ``__pycache__`` beside this file, so only the first
process after a change pays the compilation (a few seconds). ``error_model="numpy"``: a
division by zero gives inf or NaN as in numpy (a zero voltage in a warm start ends as a
singular or non-finite iterate, reported as such), instead of raising ZeroDivisionError.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "NEWTON_CONVERGED",
    "NEWTON_NOT_FINITE",
    "NEWTON_NO_CONVERGENCE",
    "NEWTON_SINGULAR",
    "NEWTON_NON_POSITIVE_VOLTAGE",
    "droop_mismatch_jacobian_compiled",
    "solve_droop_newton",
    "solve_droop_newton_rows",
]

# Outcomes of solve_droop_newton; the caller turns every one but the first into an error.
NEWTON_CONVERGED = 0
NEWTON_NOT_FINITE = 1
NEWTON_NO_CONVERGENCE = 2
NEWTON_SINGULAR = 3
NEWTON_NON_POSITIVE_VOLTAGE = 4


@njit(cache=True, error_model="numpy")
def _mismatch(
    from_bus, to_bus, r, x, dg_bus, f, v, theta, f_n, v_n, m_p, n_q, p0, q0,
    a_p, a_q, k_pf, k_qf, mismatch, v_complex, branch_voltage, y_line, s_network, p_load, q_load,
):  # fmt: skip
    """Fill ``mismatch`` (2 n_bus) and the work arrays at one iterate."""
    n_bus = v.shape[0]
    for k in range(n_bus):
        v_complex[k] = v[k] * complex(np.cos(theta[k]), np.sin(theta[k]))
    i_bus = np.zeros(n_bus, dtype=np.complex128)
    for line in range(r.shape[0]):
        y_line[line] = 1.0 / complex(r[line], x[line] * f)
        branch_voltage[line] = v_complex[from_bus[line]] - v_complex[to_bus[line]]
        current = y_line[line] * branch_voltage[line]
        i_bus[from_bus[line]] += current
        i_bus[to_bus[line]] -= current
    frequency_factor_p = 1.0 + k_pf * (f - 1.0)
    frequency_factor_q = 1.0 + k_qf * (f - 1.0)
    for k in range(n_bus):
        s_network[k] = v_complex[k] * np.conj(i_bus[k])
        p_load[k] = p0[k] * v[k] ** a_p * frequency_factor_p
        q_load[k] = q0[k] * v[k] ** a_q * frequency_factor_q
        mismatch[k] = s_network[k].real + p_load[k]
        mismatch[n_bus + k] = s_network[k].imag + q_load[k]
    for i in range(dg_bus.shape[0]):
        k = dg_bus[i]
        mismatch[k] -= (f_n[i] - f) / m_p[i]
        mismatch[n_bus + k] -= (v_n[i] - v[k]) / n_q[i]


@njit(cache=True, error_model="numpy")
def _jacobian(
    from_bus, to_bus, x, f, v, p0, q0, a_p, a_q, k_pf, k_qf, droop_p_bus, droop_q_bus,
    v_complex, branch_voltage, y_line, s_network, jacobian,
):  # fmt: skip
    """Fill ``jacobian`` (2 n_bus x 2 n_bus) from the work arrays of ``_mismatch``.

    Polar derivatives of S = V conj(Y V) through W = diag(V) conj(Y) diag(conj(V)):
    dS/dtheta = j (diag(S) - W), dS/d|V| = (W + diag(S)) diag(1 / |V|); the frequency column
    through dy/df = -j X y^2 per branch; the loads' voltage and frequency terms; the droop
    terms per bus."""
    n_bus = v.shape[0]
    y_bus = np.zeros((n_bus, n_bus), dtype=np.complex128)
    d_current_df = np.zeros(n_bus, dtype=np.complex128)
    for line in range(x.shape[0]):
        a, b = from_bus[line], to_bus[line]
        y = y_line[line]
        y_bus[a, a] += y
        y_bus[b, b] += y
        y_bus[a, b] -= y
        y_bus[b, a] -= y
        dy_current = -1j * x[line] * y * y * branch_voltage[line]
        d_current_df[a] += dy_current
        d_current_df[b] -= dy_current
    frequency_factor_p = 1.0 + k_pf * (f - 1.0)
    frequency_factor_q = 1.0 + k_qf * (f - 1.0)
    last = 2 * n_bus - 1
    for row in range(n_bus):
        for col in range(n_bus):
            shared = np.conj(y_bus[row, col]) * (v_complex[row] * np.conj(v_complex[col]))
            if col > 0:
                jacobian[row, col - 1] = shared.imag
                jacobian[n_bus + row, col - 1] = -shared.real
            jacobian[row, n_bus - 1 + col] = shared.real / v[col]
            jacobian[n_bus + row, n_bus - 1 + col] = shared.imag / v[col]
        if row > 0:
            jacobian[row, row - 1] -= s_network[row].imag
            jacobian[n_bus + row, row - 1] += s_network[row].real
        diagonal = n_bus - 1 + row
        jacobian[row, diagonal] += s_network[row].real / v[row]
        jacobian[n_bus + row, diagonal] += s_network[row].imag / v[row]
        jacobian[row, diagonal] += a_p * p0[row] * v[row] ** (a_p - 1.0) * frequency_factor_p
        jacobian[n_bus + row, diagonal] += (
            a_q * q0[row] * v[row] ** (a_q - 1.0) * frequency_factor_q + droop_q_bus[row]
        )
        ds_df = v_complex[row] * np.conj(d_current_df[row])
        jacobian[row, last] = ds_df.real + p0[row] * v[row] ** a_p * k_pf + droop_p_bus[row]
        jacobian[n_bus + row, last] = ds_df.imag + q0[row] * v[row] ** a_q * k_qf


@njit(cache=True, error_model="numpy")
def _solve_in_place(matrix, rhs):
    """Solve ``matrix @ step = rhs`` by LU with partial pivoting, overwriting both; the
    step is left in ``rhs``. Returns False on an exactly zero pivot (as LAPACK's gesv)."""
    n = rhs.shape[0]
    for col in range(n):
        pivot = col
        largest = abs(matrix[col, col])
        for row in range(col + 1, n):
            if abs(matrix[row, col]) > largest:
                largest = abs(matrix[row, col])
                pivot = row
        if largest == 0.0:
            return False
        if pivot != col:
            for k in range(n):
                matrix[col, k], matrix[pivot, k] = matrix[pivot, k], matrix[col, k]
            rhs[col], rhs[pivot] = rhs[pivot], rhs[col]
        inverse_pivot = 1.0 / matrix[col, col]
        for row in range(col + 1, n):
            factor = matrix[row, col] * inverse_pivot
            if factor != 0.0:
                for k in range(col + 1, n):
                    matrix[row, k] -= factor * matrix[col, k]
                rhs[row] -= factor * rhs[col]
    for row in range(n - 1, -1, -1):
        total = rhs[row]
        for k in range(row + 1, n):
            total -= matrix[row, k] * rhs[k]
        rhs[row] = total / matrix[row, row]
    return True


@njit(cache=True, error_model="numpy")
def _work_arrays(n_bus, n_line):
    """The arrays ``_mismatch`` and ``_jacobian`` fill: mismatch, Jacobian, complex bus
    voltages, branch voltages, branch admittances, network injections, P and Q loads."""
    return (
        np.empty(2 * n_bus),
        np.empty((2 * n_bus, 2 * n_bus)),
        np.empty(n_bus, dtype=np.complex128),
        np.empty(n_line, dtype=np.complex128),
        np.empty(n_line, dtype=np.complex128),
        np.empty(n_bus, dtype=np.complex128),
        np.empty(n_bus),
        np.empty(n_bus),
    )


@njit(cache=True, error_model="numpy")
def droop_mismatch_jacobian_compiled(
    from_bus, to_bus, r, x, dg_bus, f, v, theta, f_n, v_n, m_p, n_q, p0, q0,
    a_p, a_q, k_pf, k_qf, droop_p_bus, droop_q_bus,
):  # fmt: skip
    """Mismatch (2 n_bus,) and Jacobian (2 n_bus, 2 n_bus) at one iterate, as
    :func:`nnems.grid.powerflow._evaluate` returns them (for the tests' comparison)."""
    n_bus = v.shape[0]
    mismatch, jacobian, v_complex, branch_voltage, y_line, s_network, p_load, q_load = _work_arrays(
        n_bus, r.shape[0]
    )
    _mismatch(
        from_bus, to_bus, r, x, dg_bus, f, v, theta, f_n, v_n, m_p, n_q, p0, q0,
        a_p, a_q, k_pf, k_qf, mismatch, v_complex, branch_voltage, y_line, s_network,
        p_load, q_load,
    )  # fmt: skip
    _jacobian(
        from_bus, to_bus, x, f, v, p0, q0, a_p, a_q, k_pf, k_qf, droop_p_bus, droop_q_bus,
        v_complex, branch_voltage, y_line, s_network, jacobian,
    )  # fmt: skip
    return mismatch, jacobian


@njit(cache=True, error_model="numpy")
def solve_droop_newton(
    from_bus, to_bus, r, x, dg_bus, f_n, v_n, m_p, n_q, p0, q0, a_p, a_q, k_pf, k_qf,
    droop_p_bus, droop_q_bus, v, theta, f, tol, max_iter,
):  # fmt: skip
    """Newton's method from ``(v, theta, f)``; ``v`` and ``theta`` are updated in place.

    The loop of :func:`nnems.grid.powerflow.solve_droop_power_flow`, step for step: evaluate;
    stop on a non-finite mismatch, on one below ``tol``, or after ``max_iter`` steps; else
    take the Newton step and stop if a voltage magnitude is no longer positive.

    Returns
    -------
    status : int
        One of the ``NEWTON_*`` outcomes.
    iterations : int
        Newton steps taken.
    largest : float
        Largest absolute mismatch of the last evaluated iterate [p.u.].
    f : float
        Frequency of the last iterate [p.u.].
    p_load, q_load : numpy.ndarray, shape (n_bus,)
        Loads at the last evaluated iterate [p.u.].
    p_loss, q_loss : float
        Sums of the network injections there [p.u.].
    """
    n_bus = v.shape[0]
    mismatch, jacobian, v_complex, branch_voltage, y_line, s_network, p_load, q_load = _work_arrays(
        n_bus, r.shape[0]
    )
    iterations = 0
    status = NEWTON_CONVERGED
    while True:
        _mismatch(
            from_bus, to_bus, r, x, dg_bus, f, v, theta, f_n, v_n, m_p, n_q, p0, q0,
            a_p, a_q, k_pf, k_qf, mismatch, v_complex, branch_voltage, y_line, s_network,
            p_load, q_load,
        )  # fmt: skip
        # The largest |mismatch| as numpy's max gives it: NaN if any entry is NaN, else inf
        # if any is infinite.
        largest = 0.0
        for k in range(2 * n_bus):
            magnitude = abs(mismatch[k])
            if np.isnan(magnitude):
                largest = np.nan
                break
            if magnitude > largest:
                largest = magnitude
        if not np.isfinite(largest):
            status = NEWTON_NOT_FINITE
            break
        if largest < tol:
            break
        if iterations >= max_iter:
            status = NEWTON_NO_CONVERGENCE
            break
        _jacobian(
            from_bus, to_bus, x, f, v, p0, q0, a_p, a_q, k_pf, k_qf, droop_p_bus,
            droop_q_bus, v_complex, branch_voltage, y_line, s_network, jacobian,
        )  # fmt: skip
        for k in range(2 * n_bus):
            mismatch[k] = -mismatch[k]
        if not _solve_in_place(jacobian, mismatch):
            status = NEWTON_SINGULAR
            break
        for k in range(1, n_bus):
            theta[k] += mismatch[k - 1]
        positive = True
        for k in range(n_bus):
            v[k] += mismatch[n_bus - 1 + k]
            if v[k] <= 0.0:
                positive = False
        f += mismatch[2 * n_bus - 1]
        iterations += 1
        if not positive:
            status = NEWTON_NON_POSITIVE_VOLTAGE
            break
    p_loss = 0.0
    q_loss = 0.0
    for k in range(n_bus):
        p_loss += s_network[k].real
        q_loss += s_network[k].imag
    return status, iterations, largest, f, p_load, q_load, p_loss, q_loss


@njit(cache=True, error_model="numpy")
def solve_droop_newton_rows(
    from_bus, to_bus, r, x, dg_bus, f_n_rows, v_n, m_p, n_q, p0_rows, q0_rows, p0_sums,
    f_start_terms, equal_slopes, m_p_mean, slopes_sum, a_p, a_q, k_pf, k_qf, droop_p_bus,
    droop_q_bus, tol, max_iter,
):  # fmt: skip
    """:func:`solve_droop_newton` for many operating points in sequence, each from the last
    success, retried from a flat start where that fails (the batch of
    :func:`nnems.grid.powerflow.droop_power_flow_batch`, for loads whose active power does not
    depend on the voltage or the frequency, so that the start's demand is ``P_loss + sum p0``).

    The per-row sums that numpy takes in its own order are given (``p0_sums``: each row's
    ``p0.sum()``; ``f_start_terms``: ``f_n.sum() / N`` with equal slopes, else
    ``(f_n / m_p).sum()``), so that each row's start is the single solve's to the bit:
    ``f = term - m_p_mean * P / N`` with equal slopes (``m_p_mean`` the scalar slope), else
    ``(term - P) / slopes_sum`` (``slopes_sum = (1 / m_p).sum()``).

    Returns
    -------
    status, iterations : numpy.ndarray of int64, shape (n,)
        The last attempt's outcome and steps (its failure where both attempts failed).
    largest, f : numpy.ndarray, shape (n,)
        The last attempt's largest mismatch and frequency.
    v : numpy.ndarray, shape (n, n_bus)
        The solutions' voltages (the last attempt's iterate where it failed).
    p_loss : numpy.ndarray, shape (n,)
        The solutions' losses.
    """
    n_rows = f_n_rows.shape[0]
    n_bus = p0_rows.shape[1]
    n_dg = f_n_rows.shape[1]
    status = np.zeros(n_rows, dtype=np.int64)
    iterations = np.zeros(n_rows, dtype=np.int64)
    largest = np.zeros(n_rows)
    f_out = np.zeros(n_rows)
    p_loss = np.zeros(n_rows)
    v_out = np.zeros((n_rows, n_bus))
    have_previous = False
    previous_v = np.ones(n_bus)
    previous_theta = np.zeros(n_bus)
    previous_p_loss = 0.0
    v = np.empty(n_bus)
    theta = np.empty(n_bus)
    for row in range(n_rows):
        attempts = 2 if have_previous else 1
        for attempt in range(attempts):
            warm = have_previous and attempt == 0
            if warm:
                v[:] = previous_v
                theta[:] = previous_theta
                p_demand = previous_p_loss + p0_sums[row]
            else:
                v[:] = 1.0
                theta[:] = 0.0
                p_demand = p0_sums[row]
            if equal_slopes:
                f = f_start_terms[row] - m_p_mean * p_demand / n_dg
            else:
                f = (f_start_terms[row] - p_demand) / slopes_sum
            outcome, steps, worst, f, _, _, loss, _ = solve_droop_newton(
                from_bus, to_bus, r, x, dg_bus, f_n_rows[row], v_n, m_p, n_q, p0_rows[row],
                q0_rows[row], a_p, a_q, k_pf, k_qf, droop_p_bus, droop_q_bus, v, theta, f,
                tol, max_iter,
            )  # fmt: skip
            status[row] = outcome
            iterations[row] = steps
            largest[row] = worst
            f_out[row] = f
            v_out[row] = v
            if outcome == NEWTON_CONVERGED:
                p_loss[row] = loss
                previous_v[:] = v
                previous_theta[:] = theta
                previous_p_loss = loss
                have_previous = True
                break
    return status, iterations, largest, f_out, v_out, p_loss
