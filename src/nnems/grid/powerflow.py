"""Exact steady state of the islanded droop microgrid (the "droop power flow").

An islanded microgrid has no slack bus: every grid-forming inverter ``i`` on bus ``k_i``
follows its droop lines

    P_inv_i = (f_n_i - f) / m_p,        Q_inv_i = (V_n_i - V_{k_i}) / n_q,

and the common frequency ``f`` settles where the inverters together supply the load and the
line losses. The unknowns are ``f``, all bus voltage magnitudes and all angles but bus 0's
(the reference, 0 rad); the equations are the active and reactive power balance of every bus
with the frequency-dependent admittance ``y_l(f) = 1 / (R_l + j X_l f)``: 2N equations in 2N
unknowns. They are solved by Newton's method with the analytic Jacobian, including the
derivative of the admittance with respect to ``f`` and the droop terms.

Everything is in per unit on the ``Network``'s bases; frequencies are in p.u. of
``f_base_hz``. Powers are positive when an inverter delivers them to the network and when a
load consumes them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from nnems.grid.droop_newton import (
    NEWTON_CONVERGED,
    NEWTON_NO_CONVERGENCE,
    NEWTON_NON_POSITIVE_VOLTAGE,
    NEWTON_NOT_FINITE,
    NEWTON_SINGULAR,
    solve_droop_newton,
    solve_droop_newton_rows,
)
from nnems.grid.network import Network, incidence

__all__ = [
    "DroopParams",
    "DroopSolution",
    "LoadModel",
    "PowerFlowDidNotConverge",
    "droop_mismatch_jacobian",
    "droop_power_flow_batch",
    "solve_droop_power_flow",
]


def _scalar_or_tuple(value: float | Sequence[float] | np.ndarray) -> float | tuple[float, ...]:
    return float(value) if np.isscalar(value) else tuple(float(v) for v in np.ravel(value))


@dataclass(frozen=True)
class DroopParams:
    """Droop slopes and no-load voltages of the grid-forming inverters, in per unit.

    Each value is one for all DGs (a float) or one per DG (a tuple). Per-DG slopes follow
    the DGs' ratings (:meth:`from_physical`): ``m_p,i = m_p S_ref / S_i``, so that the
    inverters share a load change in proportion to their ratings.

    Parameters
    ----------
    m_p : float or tuple of float
        Frequency droop, p.u. frequency per p.u. active power [p.u./p.u.].
    n_q : float or tuple of float
        Voltage droop, p.u. voltage per p.u. reactive power [p.u./p.u.].
    v_n : float or tuple of float
        No-load voltage set-point [p.u.].
    """

    m_p: float | tuple[float, ...]
    n_q: float | tuple[float, ...]
    v_n: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        for name in ("m_p", "n_q", "v_n"):
            object.__setattr__(self, name, _scalar_or_tuple(getattr(self, name)))
        if not (np.all(np.asarray(self.m_p) > 0) and np.all(np.asarray(self.n_q) > 0)):
            raise ValueError(f"droop slopes must be positive: m_p={self.m_p}, n_q={self.n_q}")

    @property
    def equal_slopes(self) -> bool:
        """True when every DG has the same slopes (one float each)."""
        return np.isscalar(self.m_p) and np.isscalar(self.n_q)

    def m_p_per_dg(self, n_dg: int) -> np.ndarray:
        """The frequency droop of each DG [p.u./p.u.], shape (n_dg,)."""
        return per_dg(self.m_p, n_dg, "m_p", copy=True)

    def n_q_per_dg(self, n_dg: int) -> np.ndarray:
        """The voltage droop of each DG [p.u./p.u.], shape (n_dg,)."""
        return per_dg(self.n_q, n_dg, "n_q", copy=True)

    @classmethod
    def from_physical(
        cls,
        m_p_rad_s_per_kw: float = 0.005,
        n_q_v_per_kvar: float = 0.1,
        *,
        v_n_pu: float | Sequence[float] = 1.0,
        s_base_kva: float = 100.0,
        v_base_v: float = 400.0,
        f_base_hz: float = 50.0,
        rating_kva: float | Sequence[float] | None = None,
        rating_ref_kva: float | None = None,
    ) -> DroopParams:
        """Convert the paper's droop slopes to per unit, scaled by the DGs' ratings.

        Parameters
        ----------
        m_p_rad_s_per_kw : float
            Frequency droop of a DG of ``rating_ref_kva`` [rad/s per kW]; the paper: 0.005.
        n_q_v_per_kvar : float
            Voltage droop, line-to-line RMS, of the same DG [V per kvar]; the paper: 0.1.
        v_n_pu : float or sequence of float
            No-load voltage set-point(s) [p.u.].
        s_base_kva : float
            Three-phase power base [kVA].
        v_base_v : float
            Line-to-line voltage base [V].
        f_base_hz : float
            Frequency base [Hz].
        rating_kva : float or sequence of float, optional
            Rating of each DG [kVA]; DG ``i`` gets ``m_p S_ref / S_i`` and ``n_q S_ref / S_i``
            (proportional sharing). None, or every rating equal to ``rating_ref_kva``: the
            slopes as given, one for all DGs.
        rating_ref_kva : float, optional
            The rating the given slopes are for [kVA]; required with ``rating_kva``.

        Returns
        -------
        DroopParams
            With the defaults, ``m_p = 0.005 * 100 / (2 pi 50) = 1.5915e-3`` and
            ``n_q = 0.1 * 100 / 400 = 0.025``.
        """
        omega_base_rad_s = 2.0 * np.pi * f_base_hz
        m_p = m_p_rad_s_per_kw * s_base_kva / omega_base_rad_s
        n_q = n_q_v_per_kvar * s_base_kva / v_base_v
        if rating_kva is not None:
            if rating_ref_kva is None or not rating_ref_kva > 0:
                raise ValueError("rating_ref_kva (> 0) is needed to scale the slopes by rating")
            ratings = np.atleast_1d(np.asarray(rating_kva, dtype=float))
            if not np.all(ratings > 0):
                raise ValueError(f"DG ratings must be positive, got {ratings.tolist()}")
            if not np.all(ratings == rating_ref_kva):
                ratio = float(rating_ref_kva) / ratings
                if np.all(ratio == ratio[0]):
                    m_p, n_q = m_p * float(ratio[0]), n_q * float(ratio[0])
                else:
                    m_p, n_q = tuple(m_p * ratio), tuple(n_q * ratio)
        v_n = v_n_pu if np.isscalar(v_n_pu) else tuple(float(v) for v in v_n_pu)
        return cls(m_p=m_p, n_q=n_q, v_n=v_n)


@dataclass(frozen=True)
class LoadModel:
    """Exponential, frequency-dependent load model.

    ``P = P0 V**a_p (1 + k_pf (f - 1))`` and ``Q = Q0 V**a_q (1 + k_qf (f - 1))``, with ``V``
    and ``f`` in p.u.; all zeros (the default) give constant power.

    Parameters
    ----------
    a_p, a_q : float
        Voltage exponents of active and reactive load [-] (2 = constant impedance).
    k_pf, k_qf : float
        Frequency sensitivities of active and reactive load [p.u./p.u.].
    """

    a_p: float = 0.0
    a_q: float = 0.0
    k_pf: float = 0.0
    k_qf: float = 0.0


@dataclass
class DroopSolution:
    """A solved operating point of the droop microgrid.

    Attributes
    ----------
    f : float
        Common frequency [p.u.].
    v : numpy.ndarray, shape (n_bus,)
        Bus voltage magnitudes [p.u.].
    theta : numpy.ndarray, shape (n_bus,)
        Bus voltage angles relative to bus 0 (``theta[0] = 0``) [rad].
    p_inv, q_inv : numpy.ndarray, shape (n_dg,)
        Inverter outputs, positive into the network [p.u.].
    p_load, q_load : numpy.ndarray, shape (n_bus,)
        Load consumed at the solved voltages and frequency [p.u.].
    p_loss, q_loss : float
        Active and reactive line losses, the sums of all bus injections [p.u.].
    iterations : int
        Newton steps taken.
    mismatch : float
        Largest absolute power mismatch at the solution [p.u.].
    f_n : numpy.ndarray, shape (n_dg,)
        No-load frequency set-points that produced this point [p.u.].
    s_base_kva, f_base_hz : float
        Bases used by the unit-converting properties [kVA], [Hz].
    """

    f: float
    v: np.ndarray
    theta: np.ndarray
    p_inv: np.ndarray
    q_inv: np.ndarray
    p_load: np.ndarray
    q_load: np.ndarray
    p_loss: float
    q_loss: float
    iterations: int
    mismatch: float
    f_n: np.ndarray
    s_base_kva: float = 100.0
    f_base_hz: float = 50.0

    @property
    def f_hz(self) -> float:
        """Common frequency [Hz]."""
        return self.f * self.f_base_hz

    @property
    def p_inv_kw(self) -> np.ndarray:
        """Inverter active outputs [kW]."""
        return self.p_inv * self.s_base_kva

    @property
    def q_inv_kvar(self) -> np.ndarray:
        """Inverter reactive outputs [kvar]."""
        return self.q_inv * self.s_base_kva

    @property
    def p_loss_kw(self) -> float:
        """Active line losses [kW]."""
        return self.p_loss * self.s_base_kva

    @property
    def q_loss_kvar(self) -> float:
        """Reactive line losses [kvar]."""
        return self.q_loss * self.s_base_kva

    @property
    def p_load_kw(self) -> float:
        """Total active load consumed [kW]."""
        return float(self.p_load.sum() * self.s_base_kva)

    @property
    def q_load_kvar(self) -> float:
        """Total reactive load consumed [kvar]."""
        return float(self.q_load.sum() * self.s_base_kva)

    @property
    def v_min(self) -> float:
        """Lowest bus voltage [p.u.]."""
        return float(self.v.min())

    @property
    def v_max(self) -> float:
        """Highest bus voltage [p.u.]."""
        return float(self.v.max())


class PowerFlowDidNotConverge(RuntimeError):
    """Newton's method found no droop steady state within its iteration budget.

    Attributes
    ----------
    iterations : int
        Newton steps taken.
    mismatch : float
        Largest absolute power mismatch at the last iterate [p.u.] (``nan`` if it diverged).
    f_n : numpy.ndarray
        No-load frequency set-points [p.u.].
    load_scale : float
        Load scale of the operating point [-].
    f_last : float
        Frequency of the last iterate [p.u.].
    """

    def __init__(
        self,
        *,
        iterations: int,
        mismatch: float,
        tol: float,
        f_n: np.ndarray,
        load_scale: float,
        p_load_total_pu: float,
        f_last: float,
        reason: str = "",
    ) -> None:
        self.iterations = iterations
        self.mismatch = mismatch
        self.f_n = np.asarray(f_n)
        self.load_scale = load_scale
        self.f_last = f_last
        f_n_text = ", ".join(f"{value:.6f}" for value in self.f_n)
        super().__init__(
            f"droop power flow did not converge after {iterations} Newton iterations"
            f"{' (' + reason + ')' if reason else ''}: max mismatch {mismatch:.3e} p.u. "
            f"(tolerance {tol:.1e}) at f_n = [{f_n_text}] p.u., load scale {load_scale:g} "
            f"(nominal total load {p_load_total_pu:.4f} p.u.), last f = {f_last:.6f} p.u."
        )


@dataclass(frozen=True, eq=False)
class _Static:
    """What the Newton iteration needs from a ``Network``, computed once per network."""

    n_bus: int
    n_dg: int
    r: np.ndarray
    x: np.ndarray
    incidence: np.ndarray
    dg_bus: np.ndarray
    # dg_to_bus[k, i] = 1 if DG i sits on bus k: maps per-DG outputs to bus injections.
    dg_to_bus: np.ndarray
    # Number of DGs on each bus (more than one DG may share a bus).
    dgs_per_bus: np.ndarray
    # Each branch's end buses, for the compiled Newton iteration (int64 for numba).
    from_bus: np.ndarray
    to_bus: np.ndarray


@lru_cache(maxsize=32)
def _static(net: Network) -> _Static:
    n_bus = net.n_bus
    dg_to_bus = np.zeros((n_bus, net.n_dg))
    dg_to_bus[net.dg_bus, np.arange(net.n_dg)] = 1.0
    return _Static(
        n_bus=n_bus,
        n_dg=net.n_dg,
        r=np.asarray(net.r_pu, dtype=float),
        x=np.asarray(net.x_pu, dtype=float),
        incidence=incidence(net),
        dg_bus=np.asarray(net.dg_bus, dtype=np.int64),
        dg_to_bus=dg_to_bus,
        dgs_per_bus=dg_to_bus.sum(axis=1),
        from_bus=np.asarray(net.from_bus, dtype=np.int64),
        to_bus=np.asarray(net.to_bus, dtype=np.int64),
    )


@dataclass(frozen=True, eq=False)
class _DroopArrays:
    """A ``DroopParams`` laid out for the Newton iteration on one network, computed once."""

    # As _evaluate takes them: floats when every DG has the same slopes, else (n_dg,) arrays.
    m_p: float | np.ndarray
    n_q: float | np.ndarray
    # Per DG, contiguous float64, for the compiled kernel.
    m_p_per_dg: np.ndarray
    n_q_per_dg: np.ndarray
    v_n: np.ndarray
    # 1/m_p and 1/n_q summed over each bus's DGs (the Jacobian's droop terms).
    droop_p_bus: np.ndarray
    droop_q_bus: np.ndarray


@lru_cache(maxsize=64)
def _droop_arrays(net: Network, droop: DroopParams) -> _DroopArrays:
    static = _static(net)
    m_p, n_q = _slopes(droop, net.n_dg)
    droop_p_bus, droop_q_bus = _droop_bus_terms(static, m_p, n_q)
    return _DroopArrays(
        m_p=m_p,
        n_q=n_q,
        m_p_per_dg=per_dg(m_p, net.n_dg, "m_p", copy=True),
        n_q_per_dg=per_dg(n_q, net.n_dg, "n_q", copy=True),
        v_n=per_dg(droop.v_n, net.n_dg, "v_n", copy=True),
        droop_p_bus=droop_p_bus,
        droop_q_bus=droop_q_bus,
    )


def per_dg(
    value: float | Sequence[float] | np.ndarray, n_dg: int, what: str, *, copy: bool = False
) -> np.ndarray:
    """One value per DG from a scalar or an ``(n_dg,)`` sequence; ``what`` names it in the
    error. ``copy``: never a view of ``value`` (for callers that keep the array); the power
    flow's hot path reads it only."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        return np.full(n_dg, float(array))
    if array.shape != (n_dg,):
        raise ValueError(f"{what} needs one value or {n_dg} values (one per DG), got {array}")
    return array.copy() if copy else array


def _slopes(droop: DroopParams, n_dg: int) -> tuple[float | np.ndarray, float | np.ndarray]:
    """The droop slopes as the power flow uses them: floats when equal, else (n_dg,) arrays."""
    if droop.equal_slopes:
        return droop.m_p, droop.n_q  # type: ignore[return-value]
    return droop.m_p_per_dg(n_dg), droop.n_q_per_dg(n_dg)


def _per_bus(value: np.ndarray | Sequence[float], n_bus: int, what: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (n_bus,):
        raise ValueError(f"{what} needs {n_bus} values (one per bus), got shape {array.shape}")
    return array


def _droop_bus_terms(
    static: _Static, m_p: float | np.ndarray, n_q: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The droop lines' derivatives summed per bus, 1/m_p and 1/n_q over the bus's DGs;
    equal slopes: the count of DGs on the bus over the slope."""
    if np.ndim(m_p) == 0:
        return static.dgs_per_bus / m_p, static.dgs_per_bus / n_q
    return static.dg_to_bus @ (1.0 / m_p), static.dg_to_bus @ (1.0 / n_q)


def _evaluate(
    static: _Static,
    f: float,
    v: np.ndarray,
    theta: np.ndarray,
    f_n: np.ndarray,
    v_n: np.ndarray,
    m_p: float | np.ndarray,
    n_q: float | np.ndarray,
    p0: np.ndarray,
    q0: np.ndarray,
    load_model: LoadModel,
    with_jacobian: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """Mismatch (and Jacobian) of the droop power flow at one iterate.

    The mismatch is ``S_network + S_load - S_inverter`` per bus, active rows first; the
    state is ``[theta[1:], v, f]``. Also returns the complex network injections and the
    loads, which the caller needs for the solution.
    """
    n_bus = static.n_bus
    a = static.incidence
    exp_theta = np.exp(1j * theta)
    v_complex = v * exp_theta
    y_line = 1.0 / (static.r + 1j * static.x * f)
    # Bus injections through the branch currents, I_bus = A diag(y) A^T V, without forming Y.
    branch_voltage = v_complex @ a
    i_bus = a @ (y_line * branch_voltage)
    s_network = v_complex * np.conj(i_bus)

    frequency_factor_p = 1.0 + load_model.k_pf * (f - 1.0)
    frequency_factor_q = 1.0 + load_model.k_qf * (f - 1.0)
    v_power_p = v**load_model.a_p
    v_power_q = v**load_model.a_q
    p_load = p0 * v_power_p * frequency_factor_p
    q_load = q0 * v_power_q * frequency_factor_q

    p_inv = (f_n - f) / m_p
    q_inv = (v_n - v[static.dg_bus]) / n_q
    mismatch = np.empty(2 * n_bus)
    mismatch[:n_bus] = s_network.real + p_load - static.dg_to_bus @ p_inv
    mismatch[n_bus:] = s_network.imag + q_load - static.dg_to_bus @ q_inv
    if not with_jacobian:
        return mismatch, None, s_network, p_load, q_load

    # Polar derivatives of S = V conj(Y V) (MATPOWER's dSbus_dV), written through the one
    # shared term W = diag(V) conj(Y) diag(conj(V)):
    #   dS/dtheta = j (diag(S) - W),   dS/d|V| = (W + diag(S)) diag(1 / |V|).
    y_bus = (a * y_line) @ a.T
    shared = np.conj(y_bus) * np.outer(v_complex, np.conj(v_complex))
    shared_re = shared.real
    shared_im = shared.imag
    diagonal = np.diag_indices(n_bus)
    jacobian = np.empty((2 * n_bus, 2 * n_bus))
    dp_dtheta = jacobian[:n_bus, : n_bus - 1]
    dq_dtheta = jacobian[n_bus:, : n_bus - 1]
    dp_dv = jacobian[:n_bus, n_bus - 1 : 2 * n_bus - 1]
    dq_dv = jacobian[n_bus:, n_bus - 1 : 2 * n_bus - 1]
    dp_dtheta[...] = shared_im[:, 1:]
    dq_dtheta[...] = -shared_re[:, 1:]
    dp_dv[...] = shared_re / v
    dq_dv[...] = shared_im / v
    # The diagonal terms; bus 0's angle is not a state, so its theta column is absent.
    rows = diagonal[0][1:]
    cols = rows - 1
    jacobian[rows, cols] -= s_network.imag[1:]
    jacobian[rows + n_bus, cols] += s_network.real[1:]
    dp_dv[diagonal] += s_network.real / v
    dq_dv[diagonal] += s_network.imag / v
    # d y / d f = -j X / (R + j X f)^2 = -j X y^2, again through the branches.
    ds_df = v_complex * np.conj(a @ (-1j * static.x * y_line * y_line * branch_voltage))

    # Load voltage terms; v > 0 in any physical iterate, so V**(a-1) is finite.
    dp_dv[diagonal] += load_model.a_p * p0 * v ** (load_model.a_p - 1.0) * frequency_factor_p
    # Q_inv = (V_n - V_k) / n_q and P_inv = (f_n - f) / m_p enter with a minus sign.
    droop_p_bus, droop_q_bus = _droop_bus_terms(static, m_p, n_q)
    dq_dv[diagonal] += (
        load_model.a_q * q0 * v ** (load_model.a_q - 1.0) * frequency_factor_q + droop_q_bus
    )
    jacobian[:n_bus, -1] = ds_df.real + p0 * v_power_p * load_model.k_pf + droop_p_bus
    jacobian[n_bus:, -1] = ds_df.imag + q0 * v_power_q * load_model.k_qf
    return mismatch, jacobian, s_network, p_load, q_load


def _nominal_loads(
    net: Network,
    load_scale: float,
    p_load_pu: np.ndarray | Sequence[float] | None,
    q_load_pu: np.ndarray | Sequence[float] | None,
) -> tuple[np.ndarray, np.ndarray]:
    p0 = (
        net.p_load_rated_pu * load_scale
        if p_load_pu is None
        else _per_bus(p_load_pu, net.n_bus, "p_load_pu")
    )
    q0 = (
        net.q_load_rated_pu * load_scale
        if q_load_pu is None
        else _per_bus(q_load_pu, net.n_bus, "q_load_pu")
    )
    return p0, q0


def droop_mismatch_jacobian(
    net: Network,
    f: float,
    v: np.ndarray,
    theta: np.ndarray,
    f_n: float | Sequence[float] | np.ndarray,
    *,
    droop: DroopParams,
    load_scale: float = 1.0,
    p_load_pu: np.ndarray | None = None,
    q_load_pu: np.ndarray | None = None,
    load_model: LoadModel = LoadModel(),
) -> tuple[np.ndarray, np.ndarray]:
    """Power mismatch of the droop power flow and its analytic Jacobian at a given state.

    Parameters
    ----------
    net : Network
        The network.
    f : float
        Frequency [p.u.].
    v : numpy.ndarray, shape (n_bus,)
        Voltage magnitudes [p.u.].
    theta : numpy.ndarray, shape (n_bus,)
        Voltage angles [rad]; ``theta[0]`` is the reference and not a state variable.
    f_n : float or array_like, shape (n_dg,)
        No-load frequency set-points [p.u.].
    droop : DroopParams
        Droop slopes and no-load voltages.
    load_scale : float
        Multiplier of the rated loads [-].
    p_load_pu, q_load_pu : numpy.ndarray, shape (n_bus,), optional
        Nominal loads that replace ``load_scale`` times the rated ones [p.u.].
    load_model : LoadModel
        Voltage and frequency dependence of the loads.

    Returns
    -------
    mismatch : numpy.ndarray, shape (2 n_bus,)
        ``P_network + P_load - P_inverter`` per bus, then the same for Q [p.u.].
    jacobian : numpy.ndarray, shape (2 n_bus, 2 n_bus)
        Derivative of ``mismatch`` with respect to the state ``[theta[1:], v, f]``.
    """
    static = _static(net)
    arrays = _droop_arrays(net, droop)
    p0, q0 = _nominal_loads(net, load_scale, p_load_pu, q_load_pu)
    mismatch, jacobian, _, _, _ = _evaluate(
        static,
        float(f),
        np.asarray(v, dtype=float),
        np.asarray(theta, dtype=float),
        per_dg(f_n, net.n_dg, "f_n"),
        arrays.v_n,
        arrays.m_p,
        arrays.n_q,
        p0,
        q0,
        load_model,
        with_jacobian=True,
    )
    assert jacobian is not None
    return mismatch, jacobian


_NEWTON_FAILURES = {
    NEWTON_NOT_FINITE: "the iterate is not finite",
    NEWTON_NO_CONVERGENCE: "",
    NEWTON_SINGULAR: "singular Jacobian",
    NEWTON_NON_POSITIVE_VOLTAGE: "a voltage magnitude became non-positive",
}


def _newton_numpy(
    static: _Static,
    droop: _DroopArrays,
    f_n: np.ndarray,
    p0: np.ndarray,
    q0: np.ndarray,
    load_model: LoadModel,
    v: np.ndarray,
    theta: np.ndarray,
    f: float,
    tol: float,
    max_iter: int,
) -> tuple[int, int, float, float, np.ndarray, np.ndarray, float, float]:
    """The Newton iteration on the numpy formulation (:func:`_evaluate`), the reference of
    the compiled one; same steps, same outcomes (``NEWTON_*``), same return values."""
    n_bus = static.n_bus
    iterations = 0
    status = NEWTON_CONVERGED
    while True:
        need_step = iterations < max_iter
        mismatch, jacobian, s_network, p_load, q_load = _evaluate(
            static,
            f,
            v,
            theta,
            f_n,
            droop.v_n,
            droop.m_p,
            droop.n_q,
            p0,
            q0,
            load_model,
            with_jacobian=need_step,
        )
        largest = float(np.abs(mismatch).max())
        if not np.isfinite(largest):
            status = NEWTON_NOT_FINITE
            break
        if largest < tol:
            break
        if not need_step:
            status = NEWTON_NO_CONVERGENCE
            break
        try:
            step = np.linalg.solve(jacobian, -mismatch)
        except np.linalg.LinAlgError:
            status = NEWTON_SINGULAR
            break
        theta[1:] += step[: n_bus - 1]
        v += step[n_bus - 1 : 2 * n_bus - 1]
        f += float(step[-1])
        iterations += 1
        if np.any(v <= 0.0):
            status = NEWTON_NON_POSITIVE_VOLTAGE
            break
    p_loss, q_loss = float(s_network.real.sum()), float(s_network.imag.sum())
    return status, iterations, largest, f, p_load, q_load, p_loss, q_loss


def _newton_compiled(
    static: _Static,
    droop: _DroopArrays,
    f_n: np.ndarray,
    p0: np.ndarray,
    q0: np.ndarray,
    load_model: LoadModel,
    v: np.ndarray,
    theta: np.ndarray,
    f: float,
    tol: float,
    max_iter: int,
) -> tuple[int, int, float, float, np.ndarray, np.ndarray, float, float]:
    """The Newton iteration compiled (:func:`nnems.grid.droop_newton.solve_droop_newton`)."""
    status, iterations, largest, f, p_load, q_load, p_loss, q_loss = solve_droop_newton(
        static.from_bus,
        static.to_bus,
        static.r,
        static.x,
        static.dg_bus,
        np.ascontiguousarray(f_n, dtype=float),
        droop.v_n,
        droop.m_p_per_dg,
        droop.n_q_per_dg,
        np.ascontiguousarray(p0, dtype=float),
        np.ascontiguousarray(q0, dtype=float),
        float(load_model.a_p),
        float(load_model.a_q),
        float(load_model.k_pf),
        float(load_model.k_qf),
        droop.droop_p_bus,
        droop.droop_q_bus,
        v,
        theta,
        float(f),
        float(tol),
        int(max_iter),
    )
    return int(status), int(iterations), float(largest), float(f), p_load, q_load, p_loss, q_loss


def solve_droop_power_flow(
    net: Network,
    f_n: float | Sequence[float] | np.ndarray,
    *,
    droop: DroopParams,
    load_scale: float = 1.0,
    p_load_pu: np.ndarray | Sequence[float] | None = None,
    q_load_pu: np.ndarray | Sequence[float] | None = None,
    load_model: LoadModel = LoadModel(),
    x0: DroopSolution | None = None,
    tol: float = 1e-10,
    max_iter: int = 20,
    kernel: str = "compiled",
) -> DroopSolution:
    """Solve the islanded droop microgrid's steady state by Newton's method.

    Parameters
    ----------
    net : Network
        The network.
    f_n : float or array_like, shape (n_dg,)
        No-load frequency set-point of each DG [p.u.].
    droop : DroopParams
        Droop slopes and no-load voltages.
    load_scale : float
        Multiplier of the rated loads (the load profile's value) [-].
    p_load_pu, q_load_pu : array_like, shape (n_bus,), optional
        Nominal load of each bus; replaces ``load_scale`` times the rated load (for a load
        step at one bus) [p.u.].
    load_model : LoadModel
        Voltage and frequency dependence of the loads; default constant power.
    x0 : DroopSolution, optional
        Warm start (voltages, angles); its frequency is corrected for the new set-points
        and loads through the droop law. Default: flat start, ``V = 1``, ``theta = 0`` and
        ``f = mean(f_n) - m_p P_load / n_dg``.
    tol : float
        Largest admissible absolute power mismatch [p.u.].
    max_iter : int
        Most Newton steps.
    kernel : {"compiled", "numpy"}
        The Newton iteration used: the compiled one (:mod:`nnems.grid.droop_newton`), or the
        numpy formulation it is tested against (the reference; a solve takes 5-6 times as long,
        ``benchmarks/bench_powerflow.py``). Both take the same steps; they agree to rounding.

    Returns
    -------
    DroopSolution
        The operating point.

    Raises
    ------
    PowerFlowDidNotConverge
        If the mismatch is not below ``tol`` after ``max_iter`` steps, the iterate stops
        being finite, the Jacobian is singular, or a voltage magnitude becomes non-positive.
    """
    return droop_power_flow_at(
        net,
        droop=droop,
        load_scale=load_scale,
        p_load_pu=p_load_pu,
        q_load_pu=q_load_pu,
        load_model=load_model,
        x0=x0,
        tol=tol,
        max_iter=max_iter,
        kernel=kernel,
    )(f_n)


def droop_power_flow_at(
    net: Network,
    *,
    droop: DroopParams,
    load_scale: float = 1.0,
    p_load_pu: np.ndarray | Sequence[float] | None = None,
    q_load_pu: np.ndarray | Sequence[float] | None = None,
    load_model: LoadModel = LoadModel(),
    x0: DroopSolution | None = None,
    tol: float = 1e-10,
    max_iter: int = 20,
    kernel: str = "compiled",
) -> Callable[[float | Sequence[float] | np.ndarray], DroopSolution]:
    """:func:`solve_droop_power_flow` at fixed loads and start, as a function of ``f_n``.

    ``droop_power_flow_at(net, ..., x0=x0)(f_n)`` is ``solve_droop_power_flow(net, f_n, ...,
    x0=x0)``, the same operations (the latter calls the former). What does not depend on
    the set-points (the nominal loads, the demand at the start's voltages, the checks) is
    done once: the month's loop solves several set-points per step from one start at one
    load, and that part was about a third of each solve's Python work (py-spy, the month of
    ``nn_decentral_soc``).

    The parameters are :func:`solve_droop_power_flow`'s but ``f_n``; the returned function
    raises as it does.
    """
    static = _static(net)
    arrays = _droop_arrays(net, droop)
    p0, q0 = _nominal_loads(net, load_scale, p_load_pu, q_load_pu)
    n_bus, n_dg = static.n_bus, static.n_dg

    if x0 is None:
        v0 = theta0 = None
        p_demand = float(p0.sum())
    else:
        if np.shape(x0.v) != (n_bus,):
            raise ValueError(f"x0 has {np.size(x0.v)} bus voltages, the network {n_bus} buses")
        v0, theta0 = x0.v, x0.theta
        # The new demand at the old voltages: the droop law then predicts f almost exactly.
        # Constant power (the default) multiplies p0 by exactly 1.0 twice; skipping the
        # products gives the same sum, bit for bit, at a fifth of this line's cost.
        if load_model.a_p == 0.0 and load_model.k_pf == 0.0:
            p_demand = x0.p_loss + float(p0.sum())
        else:
            v_start = np.array(v0, dtype=float)
            p_demand = x0.p_loss + float(
                (p0 * v_start**load_model.a_p * (1.0 + load_model.k_pf * (x0.f - 1.0))).sum()
            )
    m_p, n_q = arrays.m_p, arrays.n_q
    equal_slopes = getattr(m_p, "ndim", 0) == 0
    if kernel not in ("compiled", "numpy"):
        raise ValueError(f"kernel must be 'compiled' or 'numpy', got {kernel!r}")
    newton = _newton_numpy if kernel == "numpy" else _newton_compiled

    def solve(f_n: float | Sequence[float] | np.ndarray) -> DroopSolution:
        f_n_array = per_dg(f_n, n_dg, "f_n")
        if v0 is None:
            v = np.ones(n_bus)
            theta = np.zeros(n_bus)
        else:
            # Copies: the Newton iteration updates its iterate in place.
            v = np.array(v0, dtype=float)
            theta = np.array(theta0, dtype=float)
        # Equal slopes (a float, _slopes). sum / n for the mean: np.mean's result to the bit,
        # without its overhead, which this line paid per solve.
        if equal_slopes:
            f = float(f_n_array.sum() / n_dg - m_p * p_demand / n_dg)
        else:
            # Where the droop lines meet the demand: sum_i (f_n_i - f) / m_p_i = P.
            f = float(((f_n_array / m_p).sum() - p_demand) / (1.0 / m_p).sum())
        status, iterations, largest, f, p_load, q_load, p_loss, q_loss = newton(
            static, arrays, f_n_array, p0, q0, load_model, v, theta, f, tol, max_iter
        )
        if status != NEWTON_CONVERGED:
            raise PowerFlowDidNotConverge(
                iterations=iterations,
                mismatch=largest,
                tol=tol,
                f_n=f_n_array,
                load_scale=load_scale,
                p_load_total_pu=float(p0.sum()),
                f_last=f,
                reason=_NEWTON_FAILURES[status],
            )
        return DroopSolution(
            f=f,
            v=v,
            theta=theta,
            p_inv=(f_n_array - f) / m_p,
            q_inv=(arrays.v_n - v[static.dg_bus]) / n_q,
            p_load=p_load,
            q_load=q_load,
            p_loss=p_loss,
            q_loss=q_loss,
            iterations=iterations,
            mismatch=largest,
            f_n=f_n_array.copy(),
            s_base_kva=net.s_base_kva,
            f_base_hz=net.f_base_hz,
        )

    return solve


def droop_power_flow_batch(
    net: Network,
    f_n_rows: np.ndarray,
    load_scale_rows: np.ndarray,
    droop: DroopParams,
    *,
    load_model: LoadModel = LoadModel(),
    tol: float = 1e-10,
    max_iter: int = 20,
    compiled_loop: bool = True,
) -> dict[str, np.ndarray]:
    """Solve many operating points in sequence, each warm-started from the last success.

    A row that fails from the warm start is retried from a flat start; a row that fails
    both ways is reported (``converged`` False, NaN results, ``reason`` filled), not raised.

    Parameters
    ----------
    net : Network
        The network.
    f_n_rows : numpy.ndarray, shape (n, n_dg)
        No-load frequency set-points per row [p.u.].
    load_scale_rows : numpy.ndarray, shape (n,)
        Multiplier of the rated loads per row [-].
    droop : DroopParams
        Droop slopes and no-load voltages.
    load_model : LoadModel
        Voltage and frequency dependence of the loads.
    tol : float
        Largest admissible absolute power mismatch [p.u.].
    max_iter : int
        Most Newton steps per attempt.
    compiled_loop : bool
        Loop over the rows in compiled code (:func:`_compiled_batch`) where the loads allow
        it; False: one :func:`solve_droop_power_flow` per row, the reference it is tested
        against. Both give the same results to the bit.

    Returns
    -------
    dict of str to numpy.ndarray
        ``f`` (n,) [p.u.]; ``p_inv``, ``q_inv`` (n, n_dg) [p.u.]; ``v_min``, ``v_max`` (n,)
        [p.u.]; ``p_loss`` (n,) [p.u.]; ``iterations`` (n,) int (of the successful attempt,
        -1 on failure); ``converged`` (n,) bool; ``reason`` (n,) str, empty on success.
    """
    f_n_rows = np.asarray(f_n_rows, dtype=float)
    load_scale_rows = np.asarray(load_scale_rows, dtype=float)
    n_rows = load_scale_rows.shape[0]
    if f_n_rows.shape != (n_rows, net.n_dg):
        raise ValueError(f"f_n_rows must have shape ({n_rows}, {net.n_dg}), got {f_n_rows.shape}")
    result: dict[str, np.ndarray] = {
        "f": np.full(n_rows, np.nan),
        "p_inv": np.full((n_rows, net.n_dg), np.nan),
        "q_inv": np.full((n_rows, net.n_dg), np.nan),
        "v_min": np.full(n_rows, np.nan),
        "v_max": np.full(n_rows, np.nan),
        "p_loss": np.full(n_rows, np.nan),
        "iterations": np.full(n_rows, -1, dtype=np.int64),
        "converged": np.zeros(n_rows, dtype=bool),
        "reason": np.full(n_rows, "", dtype=object),
    }
    if compiled_loop and load_model.a_p == 0.0 and load_model.k_pf == 0.0:
        _compiled_batch(net, f_n_rows, load_scale_rows, droop, load_model, tol, max_iter, result)
        return result
    previous: DroopSolution | None = None
    for row in range(n_rows):
        solution: DroopSolution | None = None
        starts = (previous, None) if previous is not None else (None,)
        for start in starts:
            try:
                solution = solve_droop_power_flow(
                    net,
                    f_n_rows[row],
                    droop=droop,
                    load_scale=float(load_scale_rows[row]),
                    load_model=load_model,
                    x0=start,
                    tol=tol,
                    max_iter=max_iter,
                )
                break
            except PowerFlowDidNotConverge as error:
                result["reason"][row] = str(error)
        if solution is None:
            continue
        result["reason"][row] = ""
        result["f"][row] = solution.f
        result["p_inv"][row] = solution.p_inv
        result["q_inv"][row] = solution.q_inv
        result["v_min"][row] = solution.v_min
        result["v_max"][row] = solution.v_max
        result["p_loss"][row] = solution.p_loss
        result["iterations"][row] = solution.iterations
        result["converged"][row] = True
        previous = solution
    return result


def _compiled_batch(
    net: Network,
    f_n_rows: np.ndarray,
    load_scale_rows: np.ndarray,
    droop: DroopParams,
    load_model: LoadModel,
    tol: float,
    max_iter: int,
    result: dict[str, np.ndarray],
) -> None:
    """:func:`droop_power_flow_batch`'s loop in one compiled call, into ``result``.

    For loads whose active power depends on neither the voltage nor the frequency, the start's
    demand is the last solution's losses plus the nominal load, and each row is what
    :func:`solve_droop_power_flow` gives it: the same start (the sums numpy takes are taken
    here, by numpy, per row), the same Newton iteration, the same outputs computed the same way
    (``tests/test_powerflow.py`` compares them to the bit, failures included). Its Python
    around each solve was about a third of a training job's physics check.
    """
    static = _static(net)
    arrays = _droop_arrays(net, droop)
    n_rows, n_dg = f_n_rows.shape
    m_p, n_q = arrays.m_p, arrays.n_q
    equal_slopes = getattr(m_p, "ndim", 0) == 0
    f_n_checked = np.empty((n_rows, n_dg))
    p0_rows = net.p_load_rated_pu[None, :] * load_scale_rows[:, None]
    q0_rows = net.q_load_rated_pu[None, :] * load_scale_rows[:, None]
    p0_sums = np.empty(n_rows)
    f_terms = np.empty(n_rows)
    for row in range(n_rows):
        f_n_array = per_dg(f_n_rows[row], n_dg, "f_n")
        f_n_checked[row] = f_n_array
        p0_sums[row] = float(p0_rows[row].sum())
        # As solve_droop_power_flow's start: f_n.sum() / N, or (f_n / m_p).sum().
        f_terms[row] = f_n_array.sum() / n_dg if equal_slopes else (f_n_array / m_p).sum()
    status, iterations, largest, f, v, p_loss = solve_droop_newton_rows(
        static.from_bus,
        static.to_bus,
        static.r,
        static.x,
        static.dg_bus,
        f_n_checked,
        arrays.v_n,
        arrays.m_p_per_dg,
        arrays.n_q_per_dg,
        p0_rows,
        q0_rows,
        p0_sums,
        f_terms,
        equal_slopes,
        float(m_p) if equal_slopes else 0.0,
        0.0 if equal_slopes else float((1.0 / m_p).sum()),
        float(load_model.a_p),
        float(load_model.a_q),
        float(load_model.k_pf),
        float(load_model.k_qf),
        arrays.droop_p_bus,
        arrays.droop_q_bus,
        float(tol),
        int(max_iter),
    )
    ok = status == NEWTON_CONVERGED
    result["converged"][:] = ok
    result["f"][ok] = f[ok]
    result["p_inv"][ok] = (f_n_checked[ok] - f[ok, None]) / m_p
    result["q_inv"][ok] = (arrays.v_n - v[ok][:, static.dg_bus]) / n_q
    result["v_min"][ok] = v[ok].min(axis=1)
    result["v_max"][ok] = v[ok].max(axis=1)
    result["p_loss"][ok] = p_loss[ok]
    result["iterations"][ok] = iterations[ok]
    for row in np.flatnonzero(~ok):
        result["reason"][row] = str(
            PowerFlowDidNotConverge(
                iterations=int(iterations[row]),
                mismatch=float(largest[row]),
                tol=tol,
                f_n=f_n_checked[row],
                load_scale=float(load_scale_rows[row]),
                p_load_total_pu=float(p0_sums[row]),
                f_last=float(f[row]),
                reason=_NEWTON_FAILURES[int(status[row])],
            )
        )
