"""The controllers of the closed loop by name: one registry for the 40 s cases and the month.

A controller is named in the configuration (``simulation.cases.<case>.controllers``, their
``ems``, ``simulation.month.controllers``) and built here. Each :class:`ControllerEntry` has
two builders, one for a dynamic case (a :class:`~nnems.closed_loop.controllers.Controller`
sampled as the case's EMS samples) and one for the month (a :class:`MonthDriver`, which runs
the quasi-static month with it). The configuration schema's controller names must be the
registry's (``tests/test_registry.py`` holds them equal).

Adding a controller is one class (in :mod:`nnems.closed_loop.controllers`, implementing
``reset`` and ``setpoints``) and one entry::

    REGISTRY["my_controller"] = ControllerEntry(
        name="my_controller",
        description="what it does, which measurements it needs",
        build_case=lambda ctx: SampledController(MyPolicy(...), ctx.ems["sample_period_s"]),
        build_month=lambda ctx: policy_month(ctx, MyPolicy(...)),
    )

plus its name in the ``controller_name`` list (and ``ems_name``) of
``workflow/schemas/config.schema.yaml``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.controllers import (
    Controller,
    FixedDroop,
    NamedInputPolicy,
    OpfInTheLoop,
    PvFeedforwardDroop,
    SampledController,
    SocAdaptiveDroop,
)
from nnems.closed_loop.dynamics import Case
from nnems.grid.microgrid import Microgrid

__all__ = [
    "REGISTRY",
    "CaseContext",
    "ControllerEntry",
    "MonthContext",
    "MonthDriver",
    "build_case_controller",
    "build_month_driver",
    "controller_names",
    "judged_month",
    "policy_month",
]

#: Runs the month with a controller: ``driver(profiles) -> frame`` (nnems.closed_loop.
#: quasi_static's columns).
MonthDriver = Callable[[pd.DataFrame], pd.DataFrame]


@dataclass(frozen=True)
class CaseContext:
    """What a case builder reads.

    Attributes
    ----------
    case : Case
        The case: its fixed ``f_n``, initial SoC, enable time.
    microgrid : Microgrid
        The case's microgrid (with the case's battery capacity).
    controllers : mapping
        ``simulation.controllers`` (``ems``, ``soc_adaptive_droop``, ``opf``, ``models``).
    model_file : str or None
        The exported network of an NN controller.
    config : mapping
        The scenario's model sections (the OPF in the loop reads ``opf``).
    """

    case: Case
    microgrid: Microgrid
    controllers: Mapping[str, Any]
    model_file: str | None
    config: Mapping[str, Any]

    @property
    def ems(self) -> Mapping[str, Any]:
        """``simulation.controllers.ems``: sample period and delay of the central EMS."""
        return self.controllers["ems"]

    @property
    def enable_t_s(self) -> float:
        """When the controller takes over [s] (0 without an enable event)."""
        return self.case.enable_t_s if self.case.enable_t_s is not None else 0.0


@dataclass(frozen=True)
class MonthContext:
    """What a month builder reads.

    Attributes
    ----------
    microgrid : Microgrid
        The scenario's microgrid (real capacities).
    controllers : mapping
        ``simulation.controllers``.
    month : mapping
        ``simulation.month`` (step, fixed-droop set-point, SoC reference, fixed point).
    model_file : str or None
        The exported network of an NN controller.
    config : mapping
        The scenario's model sections.
    soc_initial : numpy.ndarray
        Starting SoC per DG [%].
    """

    microgrid: Microgrid
    controllers: Mapping[str, Any]
    month: Mapping[str, Any]
    model_file: str | None
    config: Mapping[str, Any]
    soc_initial: np.ndarray


@dataclass(frozen=True)
class ControllerEntry:
    """One controller: its name, what it needs, and its two builders.

    Attributes
    ----------
    name : str
        The configuration's name.
    description : str
        One line for the README and the model cards: what it measures, where it runs.
    build_case : callable
        ``CaseContext -> Controller`` for the 40 s dynamic cases.
    build_month : callable
        ``MonthContext -> MonthDriver`` for the quasi-static month.
    needs_model : bool
        An exported network is required (``simulation.controllers.models[name]``).
    """

    name: str
    description: str
    build_case: Callable[[CaseContext], Controller]
    build_month: Callable[[MonthContext], MonthDriver]
    needs_model: bool = False


# -- shared pieces of the builders ------------------------------------------------------------


def _nn_policy(model_file: str | None, name: str, *, local: bool) -> NamedInputPolicy:
    """The exported network of ``name``, fed by the input names its file lists."""
    from nnems.learning.export import load_controller

    if model_file is None:
        raise ValueError(
            f"controller {name} needs an exported model (simulation.controllers.models)"
        )
    joint = load_controller(model_file, backend="numpy")
    if local and joint.local_index is None:
        raise ValueError(f"controller {name} runs locally, but {model_file} is a central network")
    return NamedInputPolicy(joint, joint.input_names, local=local, band=joint.band)


def policy_month(
    ctx: MonthContext, controller: Controller, *, loop_gain: bool, local: bool = False
) -> MonthDriver:
    """The month driven by a set-point controller (:func:`nnems.closed_loop.quasi_static.
    closed_loop_month`); ``loop_gain``: measure the EMS loop's gain at every step.

    A central controller samples as the central EMS does (``ems.sample_period_s``) and its
    set-points arrive ``ems.delay_s`` later; a ``local`` one samples at
    ``ems.decentral_sample_period_s`` without delay, as in the 40 s cases.
    """
    from nnems.closed_loop.quasi_static import LoopSettings, MonthPlant, closed_loop_month

    fixed_point = ctx.month["fixed_point"]
    ems = ctx.controllers["ems"]
    period = ems["decentral_sample_period_s"] if local else ems["sample_period_s"]
    delay_s = 0.0 if local else ems["delay_s"]
    delay = round(delay_s / period)
    if abs(delay * period - delay_s) > 1e-9:
        raise ValueError(
            f"simulation.controllers.ems.delay_s ({delay_s} s) is not a whole number of "
            f"sample periods ({period} s)"
        )
    loop = LoopSettings(
        sample_period_s=period,
        tol_pu=fixed_point["tol_pu"],
        max_iter=fixed_point["max_iter"],
        fd_step_pu=fixed_point["fd_step_pu"],
        loop_gain=loop_gain,
        delay_samples=delay,
    )

    def drive(profiles: pd.DataFrame, *, label: str = "month", progress_every: int = 0):
        return closed_loop_month(
            profiles,
            controller,
            MonthPlant(ctx.microgrid),
            ctx.microgrid.battery,
            ctx.soc_initial,
            loop=loop,
            f_n_initial=ctx.month["fixed_droop_f_n_pu"],
            progress_every=progress_every,
            label=label,
        )

    return drive


def _opf_month(ctx: MonthContext) -> MonthDriver:
    from nnems.closed_loop.quasi_static import opf_month
    from nnems.opf.bands import step_bands
    from nnems.opf.step import StepSolver

    month = ctx.month
    solver = StepSolver.from_config(
        ctx.config, ctx.microgrid, step_hours=month["step_minutes"] / 60.0
    )

    def drive(profiles: pd.DataFrame, *, label: str = "month opf", progress_every: int = 0):
        lower, upper = step_bands(
            profiles["load_pu"].to_numpy(), month["opf_steps"], ctx.config["opf"]["fn_band"]
        )
        return opf_month(
            profiles,
            solver,
            lower,
            upper,
            ctx.microgrid.battery,
            ctx.soc_initial,
            f_n_initial=month["fixed_droop_f_n_pu"],
            progress_every=progress_every,
            label=label,
        )

    return drive


def _opf_case(ctx: CaseContext) -> Controller:
    from nnems.opf.step import StepSolver

    cfg = ctx.controllers["opf"]
    band = ctx.config["opf"]["fn_band"]
    period = cfg["sample_period_s"]
    solver = StepSolver.from_config(ctx.config, ctx.microgrid, step_hours=period / 3600.0)
    policy = OpfInTheLoop(
        solver,
        cfg["steps"],
        band["low_pu"],
        band["high_pu"],
        band["higher_load_lower_band"],
        cfg["load_norm_pu"],
    )
    return SampledController(policy, period, ctx.ems["delay_s"], ctx.enable_t_s)


def _soc_droop(f_n0: float, soc_ref_pct: float, settings: Mapping[str, Any]) -> SocAdaptiveDroop:
    return SocAdaptiveDroop(
        f_n0,
        k_soc_pu_per_pct=settings["k_soc_pu_per_pct"],
        soc_ref_pct=soc_ref_pct,
        f_n_min=settings["f_n_min_pu"],
        f_n_max=settings["f_n_max_pu"],
    )


def _pv_feedforward_droop(
    microgrid: Microgrid, soc_ref_pct: float, settings: Mapping[str, Any]
) -> PvFeedforwardDroop:
    droop = microgrid.droop
    return PvFeedforwardDroop(
        droop.m_p if droop.equal_slopes else droop.m_p_per_dg(microgrid.n_dg),
        microgrid.s_base_kva,
        f_ref_pu=settings["f_ref_pu"],
        k_soc_pu_per_pct=settings["k_soc_pu_per_pct"],
        soc_ref_pct=soc_ref_pct,
        f_n_min=settings["f_n_min_pu"],
        f_n_max=settings["f_n_max_pu"],
    )


def _nn_case(ctx: CaseContext, name: str, *, local: bool) -> Controller:
    policy = _nn_policy(ctx.model_file, name, local=local)
    if local:
        # Local: each DG samples its own frequency, no communication delay (config.yaml).
        return SampledController(policy, ctx.ems["decentral_sample_period_s"], 0.0, ctx.enable_t_s)
    return SampledController(policy, ctx.ems["sample_period_s"], ctx.ems["delay_s"], ctx.enable_t_s)


def _nn_entry(name: str, description: str, *, local: bool) -> ControllerEntry:
    """A learned controller: its exported network run centrally (sampled every T_s, with
    the communication delay) or locally on each DG."""
    return ControllerEntry(
        name=name,
        description=description,
        build_case=lambda ctx: _nn_case(ctx, name, local=local),
        build_month=lambda ctx: policy_month(
            ctx, _nn_policy(ctx.model_file, name, local=local), loop_gain=True, local=local
        ),
        needs_model=True,
    )


REGISTRY: dict[str, ControllerEntry] = {
    "fixed_droop": ControllerEntry(
        name="fixed_droop",
        description="conventional droop: constant f_n (the paper's baseline)",
        build_case=lambda ctx: FixedDroop(ctx.case.f_n),
        build_month=lambda ctx: policy_month(
            ctx, FixedDroop(ctx.month["fixed_droop_f_n_pu"]), loop_gain=False, local=True
        ),
    ),
    "nn_central": _nn_entry(
        "nn_central",
        "the centralised NN-EMS (P_pv_i, f) -> f_n_i, sampled every T_s with the "
        "communication delay",
        local=False,
    ),
    "nn_decentral": _nn_entry(
        "nn_decentral",
        "the paper's decentralised NN, (P_pv_i, f_i) -> f_n_i on each DG, no link",
        local=True,
    ),
    "nn_decentral_best": _nn_entry(
        "nn_decentral_best",
        "the learning stage's best decentralised variant, local like nn_decentral",
        local=True,
    ),
    "nn_central_soc": _nn_entry(
        "nn_central_soc",
        "a central-soc network (P_pv_i, SoC_dev_i, f) -> f_n_i (learned as the droop "
        "set-point), sampled every T_s with the communication delay: the paper's EMS that "
        "also sees the SoC balance",
        local=False,
    ),
    "nn_central_load": _nn_entry(
        "nn_central_load",
        "a central-load network (P_pv_i, P_load, fn_lower, SoC_dev_i) -> f_n_i, sampled "
        "every T_s with the communication delay: the measured load and its f_n band in "
        "place of f",
        local=False,
    ),
    "nn_decentral_soc": _nn_entry(
        "nn_decentral_soc",
        "a decentral-soc network on each DG, (P_pv_i, SoC_i - mean SoC) -> f_n_i, the "
        "battery share with P_pv fed forward; the mean SoC is the one broadcast value",
        local=True,
    ),
    "soc_adaptive_droop": ControllerEntry(
        name="soc_adaptive_droop",
        description="communication-free SoC droop (Lu et al. 2015): each DG shifts its f_n "
        "with its own SoC",
        build_case=lambda ctx: _soc_droop(
            ctx.case.f_n,
            float(np.mean(ctx.case.soc_pct)),
            ctx.controllers["soc_adaptive_droop"],
        ),
        build_month=lambda ctx: policy_month(
            ctx,
            _soc_droop(
                ctx.month["fixed_droop_f_n_pu"],
                ctx.month["soc_ref_pct"],
                ctx.controllers["soc_adaptive_droop"],
            ),
            loop_gain=False,
            local=True,  # each DG's own law, no communication
        ),
    ),
    "pv_feedforward_droop": ControllerEntry(
        name="pv_feedforward_droop",
        description="communication-free droop with each DG's PV power fed forward (every "
        "battery its rated part of the total) and an SoC term: decentral-soc's structure "
        "without the learned share",
        build_case=lambda ctx: _pv_feedforward_droop(
            ctx.microgrid,
            float(np.mean(ctx.case.soc_pct)),
            ctx.controllers["pv_feedforward_droop"],
        ),
        build_month=lambda ctx: policy_month(
            ctx,
            _pv_feedforward_droop(
                ctx.microgrid, ctx.month["soc_ref_pct"], ctx.controllers["pv_feedforward_droop"]
            ),
            loop_gain=False,
            local=True,  # each DG's own law, no communication
        ),
    ),
    "opf": ControllerEntry(
        name="opf",
        description="the MILP step OPF solved at each EMS sample (the reference)",
        build_case=_opf_case,
        build_month=_opf_month,
    ),
}


def controller_names() -> list[str]:
    """Every registered controller's name, in registry order."""
    return list(REGISTRY)


def _entry(name: str) -> ControllerEntry:
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def build_case_controller(name: str, ctx: CaseContext) -> Controller:
    """The named controller for a 40 s case."""
    return _entry(name).build_case(ctx)


def build_month_driver(name: str, ctx: MonthContext) -> MonthDriver:
    """The month run with the named controller."""
    return _entry(name).build_month(ctx)


def judged_month(
    name: str,
    ctx: MonthContext,
    steps: pd.DataFrame,
    *,
    reference: pd.DataFrame | None,
    label: str = "month",
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The month driven by the named controller over ``steps`` (the resampled profiles), and
    its metrics judged as the pipeline judges every month: by the limits the OPF keeps and
    against ``reference``, the OPF's month from the same start
    (:func:`nnems.closed_loop.month.month_metrics_under_opf_limits`, with ``ctx.config["opf"]``
    and ``ctx.month["rebalancing_threshold_pp"]``)."""
    from nnems.closed_loop.month import month_metrics_under_opf_limits

    frame = build_month_driver(name, ctx)(steps, label=label)
    metrics = month_metrics_under_opf_limits(
        frame,
        battery=ctx.microgrid.battery,
        rating_kva=ctx.microgrid.rating_kva,
        opf=ctx.config["opf"],
        reference=reference,
        rebalancing_threshold_pp=ctx.month["rebalancing_threshold_pp"],
    )
    return frame, metrics
