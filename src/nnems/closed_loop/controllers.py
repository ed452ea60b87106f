"""Set-point controllers of the closed-loop simulations: who chooses the DGs' f_n.

Every controller follows one interface, ``Controller``: ``reset(n_dg)`` before a run, then
``setpoints(t, measurement)`` once per integration step, returning the no-load frequency
set-point ``f_n`` of each DG [p.u.]. The plug-ins:

- ``FixedDroop``: conventional droop, constant ``f_n``.
- ``PolicyFromCallable``: the learned controller, a function of the NN-EMS inputs
  (centralised ``f_n_1..3 = F(P_pv_1..3, f)``, decentralised ``f_n_i = F_i(P_pv_i, f)``).
- ``SampledController``: wraps any stateless policy in a sampler with zero-order hold and an
  optional communication delay, as a central EMS would run it.
- ``SocAdaptiveDroop``: a communication-free SoC-based droop baseline.
- ``LocalFromJoint``: a decentralised controller exported with the joint interface, run
  on each DG's local measurements.
- ``OpfInTheLoop``: the MILP step OPF solved at each EMS sample (the reference policy;
  the solver is built by the caller, so this module does not import cvxpy).

A *policy* is a stateless callable ``policy(measurement) -> f_n``; ``PolicyFromCallable``
and ``SocAdaptiveDroop`` are policies and controllers both (used directly, they act at every
step).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from nnems.closed_loop.loop import controller_inputs
from nnems.grid.powerflow import per_dg

__all__ = [
    "Controller",
    "FixedDroop",
    "LocalFromJoint",
    "Measurement",
    "NamedInputPolicy",
    "OpfInTheLoop",
    "Policy",
    "PolicyFromCallable",
    "PvFeedforwardDroop",
    "SampledController",
    "SocAdaptiveDroop",
]

# Sample and arrival instants are compared with this slack, so that k * T_s computed in
# floating point does not miss the integration step that falls on it [s].
_T_EPS = 1e-9


@dataclass(frozen=True)
class Measurement:
    """What a local or central controller can measure at one instant.

    Attributes
    ----------
    f : float
        Common network frequency [p.u.].
    f_local : numpy.ndarray, shape (n_dg,)
        Frequency at each DG (its inverter's own frequency) [p.u.].
    p_pv_kw : numpy.ndarray, shape (n_dg,)
        PV power of each DG [kW].
    p_inv_kw : numpy.ndarray, shape (n_dg,)
        Measured (low-pass filtered) inverter active power [kW].
    soc_pct : numpy.ndarray, shape (n_dg,)
        Battery state of charge [%].
    f_n : numpy.ndarray, shape (n_dg,)
        Set-points the inverters currently apply [p.u.].
    load_pu : float, optional
        Total nominal load over the total rated load [-], what a central EMS with a load
        measurement or forecast knows (the OPF in the loop needs it); None if unknown.
    p_load_kw : float, optional
        Total load demand [kW] at nominal voltage and frequency (the OPF datasets'
        ``P_load``; with the default constant-power loads what a meter reads); None if
        unknown.
    """

    f: float
    f_local: np.ndarray
    p_pv_kw: np.ndarray
    p_inv_kw: np.ndarray
    soc_pct: np.ndarray
    f_n: np.ndarray
    load_pu: float | None = None
    p_load_kw: float | None = None


#: A stateless set-point policy: measurement -> f_n [p.u.], shape (n_dg,).
Policy = Callable[[Measurement], np.ndarray]


@runtime_checkable
class Controller(Protocol):
    """The interface of every set-point controller."""

    def reset(self, n_dg: int) -> None:
        """Forget all state before a run with ``n_dg`` DGs."""
        ...

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        """Set-points ``f_n`` [p.u.], shape (n_dg,), to apply from time ``t`` [s] on."""
        ...


class StatelessPolicy:
    """A policy that is also a controller: no state, its set-points at every call."""

    def __call__(self, measurement: Measurement) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def reset(self, n_dg: int) -> None:
        """Nothing to reset: the policy is stateless."""

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        """The policy's set-points at every call [p.u.]."""
        return self(measurement)


class FixedDroop:
    """Conventional droop: constant set-points.

    Parameters
    ----------
    f_n : float or sequence of float
        No-load frequency, one for all DGs or one per DG [p.u.].
    """

    def __init__(self, f_n: float | Sequence[float]) -> None:
        self.f_n = f_n
        self._f_n: np.ndarray | None = None

    def reset(self, n_dg: int) -> None:
        """Broadcast the set-points to ``n_dg`` DGs."""
        self._f_n = per_dg(self.f_n, n_dg, "f_n", copy=True)

    def setpoints_when(self, t: float, measure: Callable[[], Measurement]) -> np.ndarray:
        """:meth:`setpoints`, measuring only before :meth:`reset` (for the DG count)."""
        if self._f_n is None:
            return self.setpoints(t, measure())
        return self._f_n.copy()

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        """The constant set-points [p.u.]."""
        if self._f_n is None:
            self.reset(np.size(measurement.f_n))
        assert self._f_n is not None
        return self._f_n.copy()


class PolicyFromCallable(StatelessPolicy):
    """Adapt a function of the NN-EMS inputs to a policy and a controller.

    Parameters
    ----------
    fn : callable or sequence of callables
        ``inputs="central"``: one callable mapping ``[P_pv_1..n [kW], f [p.u.]]`` (a 1-D
        array of ``n_dg + 1`` floats) to ``f_n`` (``n_dg`` values). ``inputs="decentral"``:
        either one callable mapping an ``(n_dg, 2)`` array of rows ``[P_pv_i, f_i]`` to
        ``n_dg`` values (one shared network evaluated as a batch), or one callable per DG
        mapping ``[P_pv_i, f_i]`` to that DG's ``f_n_i``. ``f_i`` is the frequency measured
        at DG ``i``.
    inputs : {"central", "decentral"}
        Which of the paper's two controller structures ``fn`` is.
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray], object] | Sequence[Callable[[np.ndarray], object]],
        inputs: Literal["central", "decentral"] = "central",
    ) -> None:
        if inputs not in ("central", "decentral"):
            raise ValueError(f"inputs must be 'central' or 'decentral', got {inputs!r}")
        if inputs == "central" and not callable(fn):
            raise ValueError("a central policy is one callable")
        self.fn = fn
        self.inputs = inputs

    def __call__(self, measurement: Measurement) -> np.ndarray:
        """Set-points [p.u.] from the measurement's P_pv [kW] and f [p.u.]."""
        p_pv = np.asarray(measurement.p_pv_kw, dtype=float)
        n_dg = p_pv.size
        if self.inputs == "central":
            assert callable(self.fn)
            values = self.fn(controller_inputs(p_pv, measurement.f))
        elif callable(self.fn):
            rows = np.column_stack([p_pv, np.asarray(measurement.f_local, dtype=float)])
            values = self.fn(rows)
        else:
            if len(self.fn) != n_dg:
                raise ValueError(f"{len(self.fn)} decentral policies for {n_dg} DGs")
            values = [
                np.asarray(policy(np.array([p_pv[i], measurement.f_local[i]]))).item()
                for i, policy in enumerate(self.fn)
            ]
        f_n = np.asarray(values, dtype=float).reshape(-1)
        if f_n.shape != (n_dg,):
            raise ValueError(f"the policy returned {f_n.size} set-points for {n_dg} DGs")
        return f_n


class NamedInputPolicy(StatelessPolicy):
    """A learned controller fed by the names of its inputs.

    The exported network lists its inputs by name (``P_pv_i``, ``f``, ``SoC_dev_i``,
    ``SoC_i``, ``P_inv_i``, ``P_load``, ``fn_lower``; :mod:`nnems.learning.formulations`);
    this policy builds that vector from a :class:`Measurement`. ``fn_lower`` is the band the
    EMS sets for the measured ``load_pu``, by the band rule the exported model carries.
    Run centrally it uses the common frequency ``f``. Run locally (a decentralised
    network), DG ``i`` evaluates the joint model with its own frequency ``f_i`` and keeps
    output ``i``; since output ``i`` depends on DG ``i``'s local inputs only, the other DGs'
    entries of the row do not matter.

    Parameters
    ----------
    joint : callable
        ``(n_inputs,) -> (n_dg,)`` and ``(n, n_inputs) -> (n, n_dg)`` (a loaded controller).
    input_names : sequence of str
        The network's inputs in order.
    local : bool
        Evaluate per DG with its own frequency (decentralised operation).
    band : mapping, optional
        The f_n band rule (:func:`nnems.learning.formulations.band_rule`); required with an
        ``fn_lower`` input.
    """

    def __init__(
        self,
        joint: Callable[[np.ndarray], object],
        input_names: Sequence[str],
        *,
        local: bool,
        band: Mapping[str, Any] | None = None,
    ) -> None:
        from nnems.learning.formulations import InputVector, band_lower_pu

        # Built once (every name must be in the vocabulary): the policy runs at every sample
        # of the loop.
        self._band_lower_pu = band_lower_pu
        self._vector_of = InputVector(input_names)
        if "fn_lower" in input_names and band is None:
            raise ValueError("a controller with an fn_lower input needs the f_n band rule")
        self.joint = joint
        self.input_names = list(input_names)
        self.local = local
        self.band = dict(band) if band is not None else None
        # The band of the last load seen: the load is constant over a month step and a case's
        # hold, while the loop evaluates the network many times there.
        self._band_memo: tuple[float, float] | None = None

    def _vector(self, measurement: Measurement, f: float) -> np.ndarray:
        fn_lower = None
        if self.band is not None:
            if measurement.load_pu is None:
                raise ValueError("input fn_lower needs the measured load_pu; the plant gives none")
            load = float(measurement.load_pu)
            if self._band_memo is None or self._band_memo[0] != load:
                self._band_memo = (load, self._band_lower_pu(load, self.band))
            fn_lower = self._band_memo[1]
        return self._vector_of(
            p_pv_kw=np.asarray(measurement.p_pv_kw, dtype=float),
            f=f,
            soc_pct=np.asarray(measurement.soc_pct, dtype=float),
            p_inv_kw=np.asarray(measurement.p_inv_kw, dtype=float),
            p_load_kw=measurement.p_load_kw,
            fn_lower_pu=fn_lower,
        )

    def __call__(self, measurement: Measurement) -> np.ndarray:
        """Set-points [p.u.] from the measurement."""
        n_dg = np.size(measurement.p_pv_kw)
        if not self.local:
            f_n = np.asarray(self.joint(self._vector(measurement, measurement.f)), dtype=float)
        else:
            # One row per DG, each with that DG's own frequency in place of f: the rows
            # differ in f only, so the vector is built once.
            f_local = np.asarray(measurement.f_local, dtype=float)
            if f_local.shape != (n_dg,):
                raise ValueError(f"{f_local.size} local frequencies measured for {n_dg} DGs")
            vector = self._vector(measurement, float(f_local[0]))
            rows = np.empty((n_dg, vector.size))
            rows[:] = vector  # np.tile's Python overhead was a twentieth of the month
            rows[:, self._vector_of.f_positions] = f_local[:, None]
            out = np.asarray(self.joint(rows), dtype=float).reshape(n_dg, n_dg)
            f_n = np.diag(out).copy()
        f_n = f_n.reshape(-1)
        if f_n.shape != (n_dg,):
            raise ValueError(f"the policy returned {f_n.size} set-points for {n_dg} DGs")
        return f_n

    def at_frequency(self, measurement: Measurement) -> Callable[[float], np.ndarray]:
        """The set-points as a function of the measured frequency, every other input held.

        ``at_frequency(m)(f)`` is ``self(m')`` bit for bit, where ``m'`` is ``m`` with
        ``f = f`` and every DG's ``f_local = f``: the same vector, and so the same network
        call. The month's loop evaluates the policy at many frequencies per step with the PV,
        SoC, inverter powers and load of the step fixed; assembling the vector from the
        measurement at every evaluation cost more than the network (a third of a decision
        of ``nn_decentral_soc``'s month, sampled by py-spy), so it is assembled here once.
        """
        n_dg = np.size(measurement.p_pv_kw)
        # The f entries are overwritten at every call; 0.0 only fills them until then.
        vector = self._vector(measurement, 0.0)
        f_positions = self._vector_of.f_positions
        joint = self.joint
        if not self.local:

            def central(f: float) -> np.ndarray:
                x = vector.copy()
                x[f_positions] = f
                f_n = np.asarray(joint(x), dtype=float).reshape(-1)
                if f_n.shape != (n_dg,):
                    raise ValueError(f"the policy returned {f_n.size} set-points for {n_dg} DGs")
                return f_n

            return central
        template = np.empty((n_dg, vector.size))
        template[:] = vector

        def local(f: float) -> np.ndarray:
            rows = template.copy()
            rows[:, f_positions] = f
            out = np.asarray(joint(rows), dtype=float).reshape(n_dg, n_dg)
            return np.diag(out).copy()

        return local


class SampledController:
    """Run a stateless policy as a sampled controller with zero-order hold and delay.

    The policy is evaluated at the sample instants ``t_k = enable_t_s + k T_s``
    (``k = 0, 1, ...``; at the first call at or after ``t_k``); the set-point computed at
    ``t_k`` reaches the inverters at ``t_k + delay_s`` and is held until the next one
    arrives. Before ``enable_t_s``, and after it until the first set-point arrives, the
    inverters keep the fixed droop set-points.

    Parameters
    ----------
    inner : Policy
        ``inner(measurement) -> f_n`` [p.u.].
    sample_period_s : float
        Sample period ``T_s`` [s].
    delay_s : float
        Communication delay from sample to inverters [s].
    enable_t_s : float
        First sample instant [s].
    fixed_f_n : float or sequence of float, optional
        Set-points before the first arrival [p.u.]; default the measurement's applied
        ``f_n`` at the call (in ``simulate``, the case's fixed droop ``f_n``).
    """

    def __init__(
        self,
        inner: Policy,
        sample_period_s: float,
        delay_s: float = 0.0,
        enable_t_s: float = 0.0,
        fixed_f_n: float | Sequence[float] | None = None,
    ) -> None:
        if not sample_period_s > 0:
            raise ValueError(f"sample_period_s must be positive, got {sample_period_s}")
        if delay_s < 0:
            raise ValueError(f"delay_s must not be negative, got {delay_s}")
        self.inner = inner
        self.sample_period_s = float(sample_period_s)
        self.delay_s = float(delay_s)
        self.enable_t_s = float(enable_t_s)
        self.fixed_f_n = fixed_f_n
        self.reset(0)

    def reset(self, n_dg: int) -> None:
        """Forget held and in-flight set-points; the next sample is at ``enable_t_s``."""
        self._next_k = 0
        self._in_flight: deque[tuple[float, np.ndarray]] = deque()
        self._held: np.ndarray | None = None
        self._n_dg = n_dg
        #: Sample instants [s] and the set-points computed there, for inspection.
        self.samples: list[tuple[float, np.ndarray]] = []

    def _fixed(self, measure: Callable[[], Measurement]) -> np.ndarray:
        if self.fixed_f_n is None:
            return np.array(measure().f_n, dtype=float)
        # The DG count of reset(); measured only where the controller was not reset.
        n_dg = self._n_dg if self._n_dg else np.size(measure().f_n)
        return per_dg(self.fixed_f_n, n_dg, "fixed_f_n", copy=True)

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        """Set-points to apply at ``t`` [s]: the last arrived sample, or the fixed ones."""
        return self.setpoints_when(t, lambda: measurement)

    def setpoints_when(self, t: float, measure: Callable[[], Measurement]) -> np.ndarray:
        """:meth:`setpoints` with the measurement taken only where it is read: ``measure()``
        is called (during this call, at most once) at a sample instant and where the fixed
        set-points come from the measurement. Between samples, most of a case's integration
        steps, nothing is measured; the set-points are the same."""
        if t < self.enable_t_s - _T_EPS:
            return self._fixed(measure)
        t_k = self.enable_t_s + self._next_k * self.sample_period_s
        measurement: Measurement | None = None
        if t >= t_k - _T_EPS:
            measurement = measure()
            value = np.asarray(self.inner(measurement), dtype=float).reshape(-1)
            self._in_flight.append((t_k + self.delay_s, value))
            self.samples.append((t_k, value.copy()))
            # A sparse caller may skip sample instants; the next one is the first after t.
            self._next_k = int(np.floor((t - self.enable_t_s) / self.sample_period_s + _T_EPS))
            self._next_k += 1
        while self._in_flight and self._in_flight[0][0] <= t + _T_EPS:
            self._held = self._in_flight.popleft()[1]
        if self._held is None:
            return self._fixed(measure if measurement is None else lambda: measurement)
        return self._held.copy()


class SocAdaptiveDroop(StatelessPolicy):
    """Communication-free SoC-based droop: each DG shifts its f_n with its own SoC.

    ``f_n_i = f_n0 + k_soc (SoC_i - SoC_ref)``, clipped to ``[f_n_min, f_n_max]``.

    The law is the constant-gain, small-signal form of the double-quadrant SoC-based droop
    of Lu, Sun, Guerrero, Vasquez & Huang (2015), "Double-quadrant state-of-charge-based
    droop control method for distributed energy storage systems in autonomous DC
    microgrids", IEEE Trans. Smart Grid 6(1), 147-157. There the droop coefficient is
    scaled by ``SoC^-n`` when discharging and by ``SoC^n`` when charging; with a fixed
    slope ``m_p`` the same first-order change of the power share is a shift of ``f_n``
    proportional to the SoC deviation, of the same sign in both quadrants: a fuller battery
    raises its f_n, so its inverter takes more of the load, and its battery discharges more
    or charges less. ``SoC_ref`` only shifts all f_n together (the frequency), not the
    sharing.

    Gain: a set-point difference of ``k_soc dSoC`` moves ``k_soc dSoC / m_p`` p.u. between
    DGs; the default 1e-4 p.u./% moves about 6.3 kW per % of SoC difference (m_p =
    1.5915e-3). With battery energy ``E`` [kWh] the SoC differences decay with the time
    constant ``tau = 3600 E m_p / (100 S_base k_soc)`` [s] (lossless; ``S_base`` [kVA], 0.36
    E m_p / k_soc at 100 kVA), 16 s for the cases' 2.75 kWh and 3.9 h for 2475 kWh; a
    persistent PV difference ``dP_pv`` [p.u.] leaves a SoC difference of ``m_p dP_pv / k_soc``
    [%].

    Parameters
    ----------
    f_n0 : float or sequence of float
        Set-point at ``SoC = SoC_ref`` [p.u.].
    k_soc_pu_per_pct : float
        Gain [p.u. per %].
    soc_ref_pct : float
        Reference SoC [%].
    f_n_min, f_n_max : float
        Set-point limits [p.u.].
    """

    def __init__(
        self,
        f_n0: float | Sequence[float],
        k_soc_pu_per_pct: float = 1e-4,
        soc_ref_pct: float = 50.0,
        f_n_min: float = 0.98,
        f_n_max: float = 1.02,
    ) -> None:
        if k_soc_pu_per_pct < 0:
            raise ValueError(f"k_soc_pu_per_pct must not be negative, got {k_soc_pu_per_pct}")
        if not f_n_min < f_n_max:
            raise ValueError(f"need f_n_min < f_n_max, got {f_n_min}, {f_n_max}")
        self.f_n0 = f_n0
        self.k_soc_pu_per_pct = float(k_soc_pu_per_pct)
        self.soc_ref_pct = float(soc_ref_pct)
        self.f_n_min = float(f_n_min)
        self.f_n_max = float(f_n_max)

    def unclipped(self, measurement: Measurement) -> np.ndarray:
        """The set-points before the clip [p.u.]."""
        soc = np.asarray(measurement.soc_pct, dtype=float)
        f_n0 = per_dg(self.f_n0, soc.size, "f_n0", copy=True)
        return f_n0 + self.k_soc_pu_per_pct * (soc - self.soc_ref_pct)

    def __call__(self, measurement: Measurement) -> np.ndarray:
        """Set-points from each DG's own measurements, clipped to the limits [p.u.]."""
        return np.clip(self.unclipped(measurement), self.f_n_min, self.f_n_max)


class PvFeedforwardDroop(SocAdaptiveDroop):
    """Communication-free droop with each DG's PV power fed forward, and an SoC term.

    ``f_n_i = f_ref + m_p,i P_pv_i / S_base + k_soc (SoC_i - SoC_ref)``, clipped to
    ``[f_n_min, f_n_max]``: the battery-share structure of ``decentral-soc``
    (docs/model/learned_controller.md, "The battery-share formulation") with a share of
    ``k_soc (SoC_i - SoC_ref) S_base / m_p,i`` [kW] in place of the learned one, and the
    :class:`SocAdaptiveDroop` with ``f_n0 = f_ref`` and the PV fed forward. Through the
    droop law ``P_bat_i = (f_ref - f) S_base / m_p,i + k_soc (SoC_i - SoC_ref) S_base / m_p,i``
    (``P_bat > 0`` discharges): with ``k_soc = 0`` every battery takes its rated part of the
    batteries' total whatever the PV (equal battery powers at equal ratings), so the SoCs stay
    as balanced as they start; ``k_soc > 0`` rebalances as the SoC-adaptive droop does with the
    same gain. It is the baseline that tells what a learned share adds.

    Parameters
    ----------
    m_p : float or sequence of float
        The DGs' P-f droop slopes [p.u./p.u.].
    s_base_kva : float
        Power base [kVA].
    f_ref_pu : float
        Frequency of no battery power in total [p.u.].
    k_soc_pu_per_pct, soc_ref_pct, f_n_min, f_n_max
        As :class:`SocAdaptiveDroop`'s (``k_soc`` default 0 here).
    """

    def __init__(
        self,
        m_p: float | Sequence[float],
        s_base_kva: float,
        f_ref_pu: float = 1.0,
        k_soc_pu_per_pct: float = 0.0,
        soc_ref_pct: float = 50.0,
        f_n_min: float = 0.98,
        f_n_max: float = 1.02,
    ) -> None:
        if not (np.all(np.asarray(m_p, dtype=float) > 0) and s_base_kva > 0):
            raise ValueError(f"need positive droop slopes and power base, got {m_p}, {s_base_kva}")
        super().__init__(float(f_ref_pu), k_soc_pu_per_pct, soc_ref_pct, f_n_min, f_n_max)
        self.m_p = m_p
        self.s_base_kva = float(s_base_kva)

    @property
    def f_ref_pu(self) -> float:
        """Frequency of no battery power in total [p.u.] (the SoC droop's ``f_n0``)."""
        return float(self.f_n0)

    def unclipped(self, measurement: Measurement) -> np.ndarray:
        """The set-points before the clip, from each DG's own PV power and SoC [p.u.]."""
        p_pv = np.asarray(measurement.p_pv_kw, dtype=float)
        soc = np.asarray(measurement.soc_pct, dtype=float)
        m_p = per_dg(self.m_p, p_pv.size, "m_p", copy=True)
        return (
            self.f_n0
            + m_p * p_pv / self.s_base_kva
            + self.k_soc_pu_per_pct * (soc - self.soc_ref_pct)
        )


class LocalFromJoint:
    """Run a decentralised controller with the joint interface on local measurements.

    An exported decentralised NN-EMS (``nnems.learning.DecentralisedEMS``) takes the
    centralised input ``[P_pv_1..n [kW], f [p.u.]]`` and returns ``f_n_1..n``, output ``i``
    depending on ``(P_pv_i, f)`` only. In operation DG ``i`` feeds it its own frequency
    ``f_i``: this adapter evaluates the model on ``n`` rows, row ``i`` carrying ``f_i``, and
    keeps output ``i`` of row ``i``. Pass it to ``PolicyFromCallable(..., "decentral")``.

    Parameters
    ----------
    joint : callable
        ``(n, n_dg + 1) -> (n, n_dg)`` array function (a loaded controller).
    """

    def __init__(self, joint: Callable[[np.ndarray], object]) -> None:
        self.joint = joint

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        """``f_n_i`` [p.u.] from rows ``[P_pv_i [kW], f_i [p.u.]]``, shape (n_dg, 2)."""
        rows = np.asarray(rows, dtype=float)
        n_dg = rows.shape[0]
        x = np.empty((n_dg, n_dg + 1))
        x[:, :n_dg] = rows[:, 0]
        x[:, n_dg] = rows[:, 1]
        out = np.asarray(self.joint(x), dtype=float).reshape(n_dg, n_dg)
        return np.diag(out).copy()


class OpfInTheLoop:
    """The step OPF as a policy: solve the MILP at the measured state, apply its f_n.

    At each call the OPF step (``nnems.opf.step.StepSolver``) is solved with the measured PV
    power as the available PV, the measured SoC as the previous SoC, the measured load
    (``Measurement.load_pu``) and the f_n band of that load; its ``f_n`` is returned. Its
    other decisions (PV curtailment, load shedding) are recorded in ``log`` but not applied
    by the dynamic model (it has no controllable loads); the quasi-static month applies
    them. Where a step fails (infeasible or a solver failure) the applied set-points are
    held and the failure counted.

    Parameters
    ----------
    solver : nnems.opf.step.StepSolver
        The step OPF; its ``settings.step_hours`` is the horizon over which the SoC moves
        (the EMS sample period in the 40 s cases).
    steps : int
        Number K of f_n bands.
    band_low_pu, band_high_pu : float
        The band range [p.u.].
    higher_load_lower_band : bool
        Direction of the band map.
    load_norm_pu : float
        The load that maps to the top of the band index (the training horizon's maximum
        load) [-]; loads above it are clipped to 1.
    """

    def __init__(
        self,
        solver: object,
        steps: int,
        band_low_pu: float = 0.99,
        band_high_pu: float = 1.01,
        higher_load_lower_band: bool = True,
        load_norm_pu: float = 1.5,
    ) -> None:
        if not load_norm_pu > 0:
            raise ValueError(f"load_norm_pu must be positive, got {load_norm_pu}")
        self.solver = solver
        self.steps = int(steps)
        self.band = (float(band_low_pu), float(band_high_pu), bool(higher_load_lower_band))
        self.load_norm_pu = float(load_norm_pu)
        self.reset(0)

    def reset(self, n_dg: int) -> None:
        """Forget the warm start and the log."""
        self._previous = None
        #: One dict per solved sample: ``f_n``, ``curtail_kw``, ``shed_kw``, ``status``,
        #: ``solve_time_s``, ``objective``; failures as ``{"failed": message}``.
        self.log: list[dict[str, object]] = []

    def __call__(self, measurement: Measurement) -> np.ndarray:
        """The OPF's set-points [p.u.] at the measured state."""
        from nnems.opf.bands import fn_band
        from nnems.opf.step import OpfInfeasible, OpfSolverFailure, StepInputs

        if measurement.load_pu is None:
            raise ValueError("the OPF in the loop needs Measurement.load_pu")
        load = float(measurement.load_pu)
        low, high, direction = self.band
        lower, upper = fn_band(min(load / self.load_norm_pu, 1.0), self.steps, low, high, direction)
        s_base = self.solver.net.s_base_kva
        inputs = StepInputs(
            p_pv_avail=np.asarray(measurement.p_pv_kw, dtype=float) / s_base,
            load_pu=load,
            soc_prev=np.asarray(measurement.soc_pct, dtype=float),
            fn_lower=float(lower),
            fn_upper=float(upper),
        )
        try:
            result = self.solver.solve(inputs, self._previous)
        except (OpfInfeasible, OpfSolverFailure) as error:
            self.log.append({"failed": f"{type(error).__name__}: {error}"})
            return np.array(measurement.f_n, dtype=float)
        self._previous = result.exact
        self.log.append(
            {
                "f_n": result.f_n.tolist(),
                "curtail_kw": result.curtail_kw,
                "shed_kw": result.shed_kw,
                "status": result.status,
                "solve_time_s": result.solve_time_s,
                "objective": result.objective,
            }
        )
        return np.array(result.f_n, dtype=float)

    def setpoints(self, t: float, measurement: Measurement) -> np.ndarray:
        """The OPF's set-points at every call [p.u.] (wrap in ``SampledController``)."""
        return self(measurement)
