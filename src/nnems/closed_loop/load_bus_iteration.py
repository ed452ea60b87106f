"""The dynamic model's algebraic network, compiled (numba): load-bus voltages by the
implicit Z-bus (Gauss) iteration for given DG bus voltages.

The same iteration as the numpy formulation in :class:`nnems.closed_loop.dynamics.
_AlgebraicNetwork` (which stays the tested reference): with ``Z_0 = Y_LL(f_0)^-1`` factorised
at a nearby frequency,

    V_L <- Z_0 (b - conj(S_L(V_L, f) / V_L) - (Y_LL(f) - Y_LL(f_0)) V_L),
    b = -Y_LD(f) V_D,

until the largest change is below the tolerance; then the DG injections
``V_D conj(Y_DL V_L + Y_DD V_D)`` plus each DG bus's own load. Written as loops over the
branches, a solve takes a fraction of the numpy formulation's time; a 40 s case
takes four solves per 1 ms step (RK4), 160,000 in all, each called from the compiled
integration step (:mod:`nnems.closed_loop.droop_inverter_step`). IEEE double without fast-math:
deterministic, and equal to the numpy formulation to rounding. ``error_model="numpy"``: a
division by zero gives inf or NaN, as in numpy, which the iteration then reports as not
converged, instead of raising ZeroDivisionError.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["solve_load_buses"]


@njit(cache=True, error_model="numpy")
def solve_load_buses(
    from_bus, to_bus, is_dg, position, r, x, f, z_ll0, y_ll0, v_d, v_l_start,
    others, dg_bus, p0, q0, a_p, a_q, k_pf, k_qf, constant_power, tol, max_iter,
):  # fmt: skip
    """One solve of the load buses.

    Parameters
    ----------
    from_bus, to_bus : numpy.ndarray of int64, shape (n_line,)
        Each branch's end buses.
    is_dg : numpy.ndarray of bool, shape (n_bus,)
        True at the DG buses.
    position : numpy.ndarray of int64, shape (n_bus,)
        Each bus's index among the DG buses (``is_dg``) or among the others.
    r, x : numpy.ndarray, shape (n_line,)
        Branch resistance and reactance at 1 p.u. frequency [p.u.].
    f : float
        Frequency [p.u.].
    z_ll0, y_ll0 : numpy.ndarray of complex, shape (n_l, n_l)
        The factorised inverse and the admittance it inverts.
    v_d : numpy.ndarray of complex, shape (n_dg,)
        DG bus voltages [p.u.].
    v_l_start : numpy.ndarray of complex, shape (n_l,)
        Warm start [p.u.]; not modified.
    others, dg_bus : numpy.ndarray of int64
        The buses that are not DG buses, and the DG buses, in the order of ``v_l`` and ``v_d``.
    p0, q0 : numpy.ndarray, shape (n_bus,)
        Nominal loads of every bus [p.u.]; read through ``others`` and ``dg_bus``, so that a
        solve (four per RK4 step) copies nothing.
    a_p, a_q, k_pf, k_qf : float
        The exponential load model.
    constant_power : bool
        ``a_p == a_q == 0``: the load does not depend on the voltage.
    tol : float
        Largest change of a voltage between iterations at convergence [p.u.].
    max_iter : int
        Most iterations.

    Returns
    -------
    converged : bool
    change : float
        Largest change of the last iteration [p.u.].
    s_dg : numpy.ndarray of complex, shape (n_dg,)
        Power delivered by each DG, network injection plus its own bus's load [p.u.].
    v_l : numpy.ndarray of complex, shape (n_l,)
        Voltages of the other buses [p.u.].
    """
    n_l = v_l_start.shape[0]
    n_dg = v_d.shape[0]
    n_line = r.shape[0]
    y = np.empty(n_line, dtype=np.complex128)
    # Y_LL(f) - Y_LL(f_0), and b = -Y_LD(f) V_D, from the branches.
    dy_ll = -y_ll0.copy()
    b = np.zeros(n_l, dtype=np.complex128)
    for line in range(n_line):
        y[line] = 1.0 / complex(r[line], x[line] * f)
        a, c = from_bus[line], to_bus[line]
        if not is_dg[a] and not is_dg[c]:
            i, j = position[a], position[c]
            dy_ll[i, i] += y[line]
            dy_ll[j, j] += y[line]
            dy_ll[i, j] -= y[line]
            dy_ll[j, i] -= y[line]
        elif not is_dg[a]:
            # Branch from load bus a to DG bus c: Y_LL gets y at (a, a), Y_LD -y at (a, c).
            dy_ll[position[a], position[a]] += y[line]
            b[position[a]] += y[line] * v_d[position[c]]
        elif not is_dg[c]:
            dy_ll[position[c], position[c]] += y[line]
            b[position[c]] += y[line] * v_d[position[a]]
    ff_p = 1.0 + k_pf * (f - 1.0)
    ff_q = 1.0 + k_qf * (f - 1.0)
    v_l = v_l_start.copy()
    rhs = np.empty(n_l, dtype=np.complex128)
    change = np.inf
    converged = False
    for _ in range(max_iter):
        for i in range(n_l):
            if constant_power:
                s_l = complex(p0[others[i]] * ff_p, q0[others[i]] * ff_q)
            else:
                magnitude = abs(v_l[i])
                s_l = complex(
                    p0[others[i]] * ff_p * magnitude**a_p, q0[others[i]] * ff_q * magnitude**a_q
                )
            total = b[i] - np.conj(s_l / v_l[i])
            for j in range(n_l):
                total -= dy_ll[i, j] * v_l[j]
            rhs[i] = total
        change = 0.0
        v_new = np.empty(n_l, dtype=np.complex128)
        for i in range(n_l):
            total = 0.0j
            for j in range(n_l):
                total += z_ll0[i, j] * rhs[j]
            v_new[i] = total
            step = abs(total - v_l[i])
            # Written so that a NaN step becomes the change: a NaN iterate never converges.
            if not step <= change:
                change = step
        v_l = v_new
        if change < tol:
            converged = True
            break
    # DG currents from the lines: rows D of A diag(y) A^T V.
    i_dg = np.zeros(n_dg, dtype=np.complex128)
    for line in range(n_line):
        a, c = from_bus[line], to_bus[line]
        v_a = v_d[position[a]] if is_dg[a] else v_l[position[a]]
        v_c = v_d[position[c]] if is_dg[c] else v_l[position[c]]
        current = y[line] * (v_a - v_c)
        if is_dg[a]:
            i_dg[position[a]] += current
        if is_dg[c]:
            i_dg[position[c]] -= current
    s_dg = np.empty(n_dg, dtype=np.complex128)
    for i in range(n_dg):
        magnitude = abs(v_d[i])
        s_load = complex(
            p0[dg_bus[i]] * ff_p * magnitude**a_p, q0[dg_bus[i]] * ff_q * magnitude**a_q
        )
        s_dg[i] = v_d[i] * np.conj(i_dg[i]) + s_load
    return converged, change, s_dg, v_l
