"""Train the NN-EMS on the OPF dataset: random 80/10/10 split, LM or Adam, early stopping.

The paper trains with MATLAB's fitting tool: random 80/10/10 split, Levenberg-Marquardt,
10 hidden neurons, training stopped after ``max_fail = 6`` consecutive epochs without a
new best validation error, and the best epoch's weights kept. This module does the same
in PyTorch (float64, CPU, deterministic by seed):

- inputs ``P_pv_1..N`` [kW] (PV power used) and ``f`` [p.u.]; outputs ``f_n_1..N`` [p.u.];
- ``kind="central"``: one network, all inputs -> all outputs;
  ``kind="decentral"``: one network per DG, ``(P_pv_i, f) -> f_n_i``, each trained alone on
  the same split;
- the loss is the mean squared error in the network's scaled output space ([-1, 1] over
  the training range of the learned quantity), which is what LM minimises and what the
  validation check watches; the history also records the MSE of ``f_n`` [p.u.^2].

Rows whose ``status`` is not optimal are left out before the split; their number is
returned and logged.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd
import torch

from nnems.learning.data_split import (
    OPTIMAL_STATUSES,
    day_blocked_indices,
    dg_count,
    input_columns,
    output_columns,
    select_optimal,
    split_indices,
    split_positions,
)
from nnems.learning.levenberg_marquardt import (
    MU_INIT,
    flatten_parameters,
    lm_step,
    load_flat_parameters,
    two_layer_jacobian,
    two_layer_normal_equations,
    two_layer_residuals,
)
from nnems.learning.models import (
    DTYPE,
    M_P_PU,
    S_BASE_KVA,
    DecentralisedEMS,
    ScaledMLP,
    Target,
)

__all__ = [
    "OPTIMAL_STATUSES",
    "Kind",
    "TrainedModel",
    "TrainingConfig",
    "dg_count",
    "input_columns",
    "nguyen_widrow_",
    "output_columns",
    "select_optimal",
    "day_blocked_indices",
    "split_indices",
    "train_model",
]

logger = logging.getLogger(__name__)

Kind = Literal["central", "decentral"]


@dataclass(frozen=True)
class TrainingConfig:
    """Settings of one training run.

    Attributes
    ----------
    hidden : int
        Hidden tanh neurons per network (the paper: 10).
    optimiser : {"lm", "adam"}
        Full-batch Levenberg-Marquardt (the paper) or mini-batch Adam.
    max_epochs : int
        LM epochs at most (one Jacobian each).
    max_fail : int
        Consecutive epochs without a new best validation loss before stopping
        (MATLAB's ``max_fail``, "validation checks").
    seed : int
        Seeds the split, the initial weights and Adam's batches.
    split : tuple of float
        Train, validation and test fractions (the paper: random 80/10/10).
    adam_lr : float
        Adam's learning rate.
    adam_epochs : int
        Adam epochs at most (one pass over the training rows each).
    adam_max_fail : int
        As ``max_fail`` for Adam, whose mini-batch noise makes six far too few.
    batch_size : int
        Adam's mini-batch size [rows].
    min_grad : float
        LM stops when the gradient norm of the scaled loss falls below this (trainlm's
        ``min_grad``).
    log_every : int
        Log progress every this many epochs.
    threads : int
        Torch intra-op threads during training (restored afterwards); should equal the
        Snakemake rule's ``threads``. At these sizes (a 7000 x 83 Jacobian) one thread is
        as fast as two on an idle machine and several times faster on a busy one.
    split_scheme : {"random", "day_blocked"}
        ``random``: rows drawn at random (the paper). ``day_blocked``: whole UTC days of the
        rows with a time drawn at random, so that no test row has a training row five
        minutes away (:func:`split_positions`); rows without a time (the envelope's) are
        drawn at random.
    """

    hidden: int = 10
    optimiser: Literal["lm", "adam"] = "lm"
    max_epochs: int = 200
    max_fail: int = 6
    seed: int = 0
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    adam_lr: float = 1e-2
    adam_epochs: int = 500
    adam_max_fail: int = 50
    batch_size: int = 256
    min_grad: float = 1e-10
    log_every: int = 20
    threads: int = 1
    split_scheme: Literal["random", "day_blocked"] = "random"

    def __post_init__(self) -> None:
        if self.split_scheme not in ("random", "day_blocked"):
            raise ValueError(
                f"split_scheme must be 'random' or 'day_blocked', got {self.split_scheme!r}"
            )
        if self.optimiser not in ("lm", "adam"):
            raise ValueError(f"optimiser must be 'lm' or 'adam', got {self.optimiser!r}")
        if len(self.split) != 3 or min(self.split) < 0 or not math.isclose(sum(self.split), 1):
            raise ValueError(
                f"split must be three non-negative fractions summing to 1: {self.split}"
            )
        if self.hidden < 1 or self.max_fail < 1 or self.threads < 1:
            raise ValueError("hidden, max_fail and threads must be at least 1")


@dataclass
class TrainedModel:
    """A trained controller and how it was trained.

    Attributes
    ----------
    module : ScaledMLP or DecentralisedEMS
        Maps ``(n, N+1)`` raw inputs ``(P_pv_1..N [kW], f [p.u.])`` to ``f_n`` [p.u.].
    kind, target : str
        Architecture and formulation.
    config : TrainingConfig
    history : pandas.DataFrame
        One row per epoch and network: ``net``, ``epoch``, ``train_loss``, ``val_loss``
        (scaled space [-]), ``val_mse`` (f_n [p.u.^2]), ``mu``. Epoch 0 is the initial
        weights. The f_n errors of the kept network on every split are
        :mod:`nnems.learning.evaluation`'s.
    best_epoch : tuple of int
        Per network, the epoch whose weights were kept.
    stop_reason : tuple of str
        Per network: ``"max_fail"``, ``"max_epochs"``, ``"mu_max"`` or ``"min_grad"``.
    split : dict of str to numpy.ndarray
        ``"train"``, ``"val"``, ``"test"``: row positions (``iloc``) in the frame given to
        :func:`train_model`.
    n_excluded : int
        Rows left out because their status was not optimal.
    inputs, outputs : list of str
        Column names, in the module's order.
    train_seconds : float
        Wall time of the training [s].
    """

    module: ScaledMLP | DecentralisedEMS
    kind: str
    target: str
    config: TrainingConfig
    history: pd.DataFrame
    best_epoch: tuple[int, ...]
    stop_reason: tuple[str, ...]
    split: dict[str, np.ndarray]
    n_excluded: int
    inputs: list[str]
    outputs: list[str]
    train_seconds: float = field(default=0.0)


# -- initialisation and determinism -----------------------------------------------------


def nguyen_widrow_(net: ScaledMLP, generator: torch.Generator) -> None:
    """Nguyen-Widrow initial weights (MATLAB's ``initnw``) for inputs scaled to [-1, 1].

    Hidden weight rows get random directions of length ``beta = 0.7 H^(1/n_in)`` and
    biases spread over ``[-beta, beta]``, so the tanh active regions tile the input box;
    output weights and biases are uniform in [-1, 1] / sqrt(H).
    """
    hidden, n_in = net.hidden.weight.shape
    beta = 0.7 * hidden ** (1.0 / n_in)
    with torch.no_grad():
        w = 2 * torch.rand(hidden, n_in, generator=generator, dtype=DTYPE) - 1
        w = beta * w / w.norm(dim=1, keepdim=True)
        spread = torch.linspace(-1, 1, hidden, dtype=DTYPE)  # one neuron: [-1]
        net.hidden.weight.copy_(w)
        net.hidden.bias.copy_(beta * spread * torch.sign(w[:, 0]))
        bound = 1.0 / math.sqrt(hidden)
        net.output.weight.copy_(
            bound * (2 * torch.rand(net.output.weight.shape, generator=generator, dtype=DTYPE) - 1)
        )
        net.output.bias.copy_(
            bound * (2 * torch.rand(net.output.bias.shape, generator=generator, dtype=DTYPE) - 1)
        )


def set_deterministic_algorithms(mode: bool) -> None:
    """``torch.use_deterministic_algorithms(mode)`` without importing ``torch._inductor``.

    The public function sets two flags: the kernels' (ATen's, which the training's tensors
    run on) and torch.compile's inductor's, importing inductor and with it ``torch._dynamo``
    to set it: 0.9-1.1 s of every training job's start, for a compiler the training never
    uses. The kernels' flag is set here through the function's own call (``torch._C``'s
    setter in the pinned torch 2.13; ``tests/test_learning.py`` checks the flag while a model
    trains); inductor's only where inductor is already loaded.
    """
    inductor = sys.modules.get("torch._inductor.config")
    if inductor is not None:
        inductor.deterministic = mode
    torch._C._set_deterministic_algorithms(mode, warn_only=False)


@contextmanager
def _deterministic(seed: int, threads: int) -> Iterator[None]:
    """Seed torch, switch on deterministic algorithms, set threads; restore the globals."""
    previous = torch.are_deterministic_algorithms_enabled()
    previous_threads = torch.get_num_threads()
    torch.manual_seed(seed)
    set_deterministic_algorithms(True)
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        set_deterministic_algorithms(previous)
        torch.set_num_threads(previous_threads)


# -- fitting one network ----------------------------------------------------------------


@dataclass
class _Fit:
    history: list[dict]
    best_epoch: int
    stop_reason: str


def _mse(residuals: torch.Tensor) -> float:
    return float((residuals**2).mean()) if residuals.numel() else math.nan


class _Monitor:
    """Early stopping on the validation loss; remembers the best parameters."""

    def __init__(
        self,
        net: ScaledMLP,
        data: dict[str, tuple[torch.Tensor, torch.Tensor]],
        label: str,
        log_every: int,
    ) -> None:
        self.net, self.data, self.label, self.log_every = net, data, label, log_every
        # The targets in the network's scaled space: fixed once the scaling is fitted.
        with torch.no_grad():
            self.scaled = {
                name: net.scale_outputs(net.learned_target(x, fn)) for name, (x, fn) in data.items()
            }
        self.history: list[dict] = []
        self.best_val = math.inf
        self.best_epoch = 0
        self.best_params = flatten_parameters(net)
        self.fails = 0

    def record(self, epoch: int, mu: float, train_residuals: torch.Tensor | None = None) -> None:
        """``train_residuals``: ``forward_scaled(x) - scaled`` on the training rows when the
        optimiser has them (Levenberg-Marquardt's accepted step), in any shape: the same
        elements, so the same loss, without evaluating the network again."""
        row: dict = {"net": self.label, "epoch": epoch, "mu": mu}
        with torch.no_grad():
            if train_residuals is None:
                x = self.data["train"][0]
                train_residuals = self.net.forward_scaled(x) - self.scaled["train"]
            row["train_loss"] = _mse(train_residuals)
            # The validation rows in both spaces from one evaluation of the network. The
            # training rows' f_n error is not recorded per epoch: it cost a network
            # evaluation of every training row at every epoch, for a number nothing read
            # (the kept network's is in its evaluation).
            x, fn = self.data["val"]
            z = self.net.forward_scaled(x)
            row["val_loss"] = _mse(z - self.scaled["val"])
            row["val_mse"] = _mse(self.net.f_n_from_scaled(x, z) - fn)
        self.history.append(row)
        val = row["val_loss"]
        # Without a validation set there is nothing to stop on; keep the latest weights.
        if math.isnan(val) or val < self.best_val:
            self.best_val = val if not math.isnan(val) else math.inf
            self.best_epoch, self.best_params, self.fails = epoch, flatten_parameters(self.net), 0
        else:
            self.fails += 1
        if epoch % self.log_every == 0:
            logger.info(
                "net %s epoch %d: train MSE %.3e, val MSE %.3e [scaled], mu %.1e",
                self.label,
                epoch,
                row["train_loss"],
                val,
                mu,
            )

    def restore(self) -> None:
        load_flat_parameters(self.net, self.best_params)


def _fit_lm(net: ScaledMLP, monitor: _Monitor, config: TrainingConfig) -> str:
    x, scaled = monitor.data["train"][0], monitor.scaled["train"]
    with torch.no_grad():
        # The closed forms of model_residuals' residuals and Jacobian (tests/test_learning.py):
        # the residuals' values bit for bit without functional_call's overhead; reverse mode
        # took most of the training time. With several outputs, J^T J and J^T r come from its
        # structure without forming it, 2.3-3.5 times faster (central shapes, 9000 rows); with
        # one output (a decentralised network) the formed Jacobian is 1.4 times faster.
        u = net.scale_inputs(x)
        residual_fn = two_layer_residuals(net.hidden, net.output, u, scaled)
        several_outputs = net.output.out_features > 1
        normal_fn = (
            two_layer_normal_equations(net.hidden, net.output, u) if several_outputs else None
        )
        jacobian_fn = None if several_outputs else two_layer_jacobian(net.hidden, net.output, u)
    params, mu, residuals = flatten_parameters(net), MU_INIT, None
    monitor.record(0, mu)
    for epoch in range(1, config.max_epochs + 1):
        step = lm_step(
            residual_fn,
            params,
            mu,
            jacobian_fn=jacobian_fn,
            normal_fn=normal_fn,
            residuals=residuals,
        )
        if not step.accepted:
            return "mu_max"
        # The accepted step's residuals are the next step's start and this epoch's loss.
        params, mu, residuals = step.params, step.mu, step.residuals
        load_flat_parameters(net, params)
        monitor.record(epoch, mu, train_residuals=residuals)
        if monitor.fails >= config.max_fail:
            return "max_fail"
        # The loss is a mean; the LM gradient is of the sum: compare like with like.
        if 2 * step.grad_norm / scaled.numel() < config.min_grad:
            return "min_grad"
    return "max_epochs"


def _fit_adam(
    net: ScaledMLP, monitor: _Monitor, config: TrainingConfig, generator: torch.Generator
) -> str:
    x, scaled = monitor.data["train"][0], monitor.scaled["train"]
    optimiser = torch.optim.Adam(net.parameters(), lr=config.adam_lr)
    monitor.record(0, math.nan)
    for epoch in range(1, config.adam_epochs + 1):
        order = torch.randperm(x.shape[0], generator=generator)
        for start in range(0, x.shape[0], config.batch_size):
            batch = order[start : start + config.batch_size]
            optimiser.zero_grad()
            loss = ((net.forward_scaled(x[batch]) - scaled[batch]) ** 2).mean()
            loss.backward()
            optimiser.step()
        monitor.record(epoch, math.nan)
        if monitor.fails >= config.adam_max_fail:
            return "max_fail"
    return "max_epochs"


def _fit_network(
    net: ScaledMLP,
    x: torch.Tensor,
    fn: torch.Tensor,
    split: dict[str, np.ndarray],
    config: TrainingConfig,
    seed: int,
    label: str,
) -> _Fit:
    data = {name: (x[idx], fn[idx]) for name, idx in split.items()}
    net.fit_scaling(*data["train"])
    generator = torch.Generator().manual_seed(seed)
    nguyen_widrow_(net, generator)
    monitor = _Monitor(net, {"train": data["train"], "val": data["val"]}, label, config.log_every)
    if config.optimiser == "lm":
        reason = _fit_lm(net, monitor, config)
    else:
        reason = _fit_adam(net, monitor, config, generator)
    monitor.restore()
    logger.info(
        "net %s stopped (%s) after epoch %d; best epoch %d, val MSE %.3e [scaled]",
        label,
        reason,
        monitor.history[-1]["epoch"],
        monitor.best_epoch,
        monitor.best_val,
    )
    return _Fit(monitor.history, monitor.best_epoch, reason)


def train_model(
    frame: pd.DataFrame,
    *,
    kind: Kind = "central",
    target: Target = "f_n",
    config: TrainingConfig | None = None,
    statuses: Sequence[str] = OPTIMAL_STATUSES,
    m_p: float | Sequence[float] = M_P_PU,
    s_base_kva: float = S_BASE_KVA,
    inputs: Sequence[str] | None = None,
) -> TrainedModel:
    """Train a centralised or decentralised NN-EMS on an OPF dataset.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per step with ``P_pv_1..N`` [kW], ``f`` [p.u.], ``f_n_1..N`` [p.u.] and,
        optionally, ``status``.
    kind : {"central", "decentral"}
        One network for all DGs, or one network per DG on ``(P_pv_i, f)``.
    target : {"f_n", "power_setpoint", "battery_share"}
        Learn ``f_n`` directly, the droop power ``(f_n - f) / m_p * S_base`` [kW], or the
        battery share (:mod:`nnems.learning.models`; the labels must be in its frame,
        :func:`nnems.learning.formulations.battery_share_labels`).
    config : TrainingConfig, optional
        Defaults to ``TrainingConfig()``.
    statuses : sequence of str
        ``status`` values treated as optimal; other rows are excluded and counted.
    m_p : float or sequence of float
        Frequency droop slope, one or one per DG [p.u./p.u.], of the power-setpoint target
        (the microgrid's).
    s_base_kva : float
        Power base [kVA] of the power-setpoint target.
    inputs : sequence of str, optional
        Input columns in the module's order (names of
        :mod:`nnems.learning.formulations`); default the paper's ``P_pv_1..N, f``. A
        decentralised network of DG ``i`` sees its own per-DG inputs and the network-wide
        ones (:func:`nnems.learning.formulations.local_positions`).

    Returns
    -------
    TrainedModel
    """
    from nnems.learning.formulations import local_positions

    config = config or TrainingConfig()
    if kind not in ("central", "decentral"):
        raise ValueError(f"kind must be 'central' or 'decentral', got {kind!r}")
    n_dg = dg_count(frame)
    inputs = list(inputs) if inputs is not None else input_columns(n_dg)
    outputs = output_columns(n_dg)
    if target == "power_setpoint" and inputs[-1] != "f":
        raise ValueError(
            f"the power-setpoint target converts back with f, which must be the last input; "
            f"inputs are {inputs}"
        )
    if target == "battery_share":
        # Each network feeds its first inputs forward as its DGs' P_pv.
        pv = [f"P_pv_{i}" for i in range(1, n_dg + 1)]
        first = (
            inputs[:n_dg]
            if kind == "central"
            else [inputs[row[0]] for row in local_positions(inputs, n_dg)]
        )
        if first != pv:
            raise ValueError(
                f"the battery-share target feeds each DG's P_pv forward, which must come "
                f"first ({pv}); inputs are {inputs}"
            )
    missing = [c for c in inputs + outputs if c not in frame.columns]
    if missing:
        raise ValueError(f"the training rows lack the columns {missing}")
    split, n_excluded = split_positions(
        frame, config.split, config.seed, statuses, config.split_scheme
    )
    if n_excluded:
        logger.warning(
            "excluded %d of %d rows whose status is not in %s",
            n_excluded,
            len(frame),
            list(statuses),
        )
    x = torch.as_tensor(frame[inputs].to_numpy(dtype=np.float64), dtype=DTYPE)
    fn = torch.as_tensor(frame[outputs].to_numpy(dtype=np.float64), dtype=DTYPE)
    fit_split = {"train": split["train"], "val": split["val"]}

    start = time.perf_counter()
    with _deterministic(config.seed, config.threads):
        if kind == "central":
            module: ScaledMLP | DecentralisedEMS = ScaledMLP(
                len(inputs), n_dg, config.hidden, target=target, m_p=m_p, s_base_kva=s_base_kva
            )
            fits = [_fit_network(module, x, fn, fit_split, config, config.seed, "central")]
        else:
            m_p_dg = np.broadcast_to(np.asarray(m_p, dtype=float), (n_dg,))
            local = local_positions(inputs, n_dg)
            nets = [
                ScaledMLP(
                    len(local[i]),
                    1,
                    config.hidden,
                    target=target,
                    m_p=float(m_p_dg[i]),
                    s_base_kva=s_base_kva,
                )
                for i in range(n_dg)
            ]
            module = DecentralisedEMS(nets, local, len(inputs))
            fits = [
                _fit_network(
                    net,
                    module.local_inputs(x, i),
                    fn[:, i : i + 1],
                    fit_split,
                    config,
                    config.seed + i,
                    f"DG{i + 1}",
                )
                for i, net in enumerate(nets)
            ]
    seconds = time.perf_counter() - start
    module.eval()
    logger.info(
        "trained %s/%s (%d hidden, %s) in %.2f s",
        kind,
        target,
        config.hidden,
        config.optimiser,
        seconds,
    )
    return TrainedModel(
        module=module,
        kind=kind,
        target=target,
        config=config,
        history=pd.DataFrame([row for fit in fits for row in fit.history]),
        best_epoch=tuple(fit.best_epoch for fit in fits),
        stop_reason=tuple(fit.stop_reason for fit in fits),
        split=split,
        n_excluded=n_excluded,
        inputs=inputs,
        outputs=outputs,
        train_seconds=seconds,
    )
