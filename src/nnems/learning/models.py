"""The learned controllers: two-layer feed-forward networks with their scaling built in.

The paper trains MATLAB's fitting network: inputs -> ``hidden`` tanh neurons -> linear
outputs, with ``mapminmax`` pre- and post-processing, i.e. every input and every target is
mapped affinely so that its training minimum and maximum land on -1 and +1. The modules
here hold that scaling as buffers, so they take raw physical inputs and return raw
no-load frequencies:

- inputs, in this order: ``P_pv_1 .. P_pv_N`` [kW] (PV power used), then ``f`` [p.u.];
- outputs: ``f_n_1 .. f_n_N`` [p.u. of 50 Hz].

Three formulations of the target (constructor option ``target``):

- ``"f_n"``: the network learns the no-load frequencies directly (the paper);
- ``"power_setpoint"``: the network learns the power the droop law implies,
  ``P_set_i = (f_n_i - f) / m_p * S_base`` [kW], and the module converts back,
  ``f_n_i = f + m_p * P_set_i / S_base``. The f_n labels of the DGs sit within about
  1e-4 p.u. of each other (6 kW of droop power), so in the f_n formulation the
  information that matters is a tiny difference between large, nearly equal numbers;
  the set-point is kW-sized and carries that information at order one. This tests the
  paper's explanation of its decentralised failure.
- ``"battery_share"``: the network learns DG i's battery power beyond its rated share of
  the batteries' total, ``dP_bat_i = P_bat_i - w_i sum_j P_bat_j`` [kW] (``w_i = S_i /
  sum_j S_j``, by the droop slopes), and the module returns
  ``f_n_i = f_ref + m_p,i (P_pv_i + dP_bat_i) / S_base``. Through the droop law
  ``P_inv_i = (f_n_i - f) S_base / m_p,i`` the battery then gives
  ``P_bat_i = P_inv_i - P_pv_i = (f_ref - f) S_base / m_p,i + dP_bat_i``: the batteries
  share their total by rating plus what the network adds, whatever the PV and the load,
  and the common frequency becomes the signal of the batteries' total power (``f_ref`` at
  none). ``f`` is not an input, so the loop ``f -> f_n -> f`` has no gain. The first
  ``n_outputs`` inputs must be ``P_pv_1..N`` (of a decentralised net: its own ``P_pv_i``).
  The OPF's labels are converted to this frame by
  :func:`nnems.learning.formulations.battery_share_labels`
  (docs/model/learned_controller.md, "The battery-share formulation").

Everything is float64: the labels need a resolution of about 1e-7 p.u. (0.6 kW moves
1e-5 p.u.), float32's spacing at 1.0 is 1.2e-7 p.u. (7.5 W of droop power), and
Levenberg-Marquardt solves the normal equations, which square the Jacobian's condition
number.

:class:`NumpyMLP` (:mod:`nnems.learning.folded_mlp`) re-implements a trained module in plain
numpy for single decisions, where torch's per-call overhead dominates.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from torch import nn

from nnems.grid.powerflow import DroopParams
from nnems.learning.folded_mlp import NumpyMLP

__all__ = [
    "DTYPE",
    "F_REF_PU",
    "M_P_PU",
    "S_BASE_KVA",
    "DecentralisedEMS",
    "NumpyMLP",
    "ScaledMLP",
    "Target",
    "mapminmax_params",
]

DTYPE = torch.float64
# Defaults only: the stage passes the configured droop slope and power base (train_model).
S_BASE_KVA = 100.0  # [kVA] docs/model/bases.md
M_P_PU = DroopParams.from_physical(s_base_kva=S_BASE_KVA).m_p  # [p.u./p.u.] 1.5915e-3

Target = Literal["f_n", "power_setpoint", "battery_share"]
TARGETS: tuple[str, ...] = ("f_n", "power_setpoint", "battery_share")
#: The frequency at which a battery-share controller's batteries give no power in total
#: [p.u.]: the nominal frequency, so that f's deviation from it reads their total power.
F_REF_PU = 1.0


def mapminmax_params(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gain and offset of MATLAB's ``mapminmax`` to [-1, 1], per column.

    ``scaled = gain * (x - x_min) - 1`` with ``gain = 2 / (x_max - x_min)``.

    Parameters
    ----------
    values : torch.Tensor
        Training data, shape (n, k), in physical units.

    Returns
    -------
    gain : torch.Tensor
        Shape (k,) [1/unit]. A constant column gets gain 1 (as MATLAB does), so it maps
        to ``x - x_min - 1 = -1`` instead of dividing by zero.
    x_min : torch.Tensor
        Shape (k,) [unit].
    """
    values = torch.as_tensor(values, dtype=DTYPE)
    x_min = values.min(dim=0).values
    span = values.max(dim=0).values - x_min
    gain = torch.where(span > 0, 2.0 / torch.where(span > 0, span, 1.0), 1.0)
    return gain, x_min


class ScaledMLP(nn.Module):
    """Two-layer network ``inputs -> tanh(hidden) -> linear`` with mapminmax scaling inside.

    Parameters
    ----------
    n_inputs : int
        Number of inputs. The ``power_setpoint`` target converts back with the last one,
        which must be the measured frequency ``f`` [p.u.]; the ``battery_share`` target
        feeds the first ``n_outputs`` forward, which must be the DGs' ``P_pv`` [kW].
    n_outputs : int
        Number of outputs ``f_n`` [p.u.].
    hidden : int
        Hidden tanh neurons (the paper: 10).
    target : {"f_n", "power_setpoint", "battery_share"}
        What the network learns; the module returns ``f_n`` [p.u.] in every case.
    m_p : float or sequence of float
        P-f droop slope, one for all outputs or one per output [p.u./p.u.], used only by
        ``power_setpoint`` and ``battery_share`` (DGs of unequal ratings have unequal
        slopes).
    s_base_kva : float
        Power base [kVA], used only by ``power_setpoint`` and ``battery_share``.
    f_ref : float
        ``battery_share`` only: the frequency of no battery power in total [p.u.].

    Notes
    -----
    Buffers ``in_gain``, ``in_min`` (inputs) and ``out_gain``, ``out_min`` (learned
    quantity: f_n [p.u.] or P_set [kW]) are set by :meth:`fit_scaling` and saved with the
    state dict and with TorchScript.
    """

    def __init__(
        self,
        n_inputs: int,
        n_outputs: int,
        hidden: int = 10,
        *,
        target: Target = "f_n",
        m_p: float | Sequence[float] = M_P_PU,
        s_base_kva: float = S_BASE_KVA,
        f_ref: float = F_REF_PU,
    ) -> None:
        super().__init__()
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if target == "battery_share" and n_inputs < n_outputs:
            raise ValueError(
                f"the battery-share target feeds the first {n_outputs} inputs (P_pv) forward, "
                f"but the network has {n_inputs} inputs"
            )
        self.n_inputs = n_inputs
        self.n_outputs = n_outputs
        self.hidden_size = hidden
        self.target = target
        self.power_setpoint = target == "power_setpoint"
        self.battery_share = target == "battery_share"
        self.f_ref = float(f_ref)
        m_p_out = torch.as_tensor(
            np.broadcast_to(np.asarray(m_p, dtype=float), (n_outputs,)).copy()
        )
        self.register_buffer("m_p_out", m_p_out.to(DTYPE))
        self.s_base_kva = float(s_base_kva)
        self.hidden = nn.Linear(n_inputs, hidden, dtype=DTYPE)
        self.output = nn.Linear(hidden, n_outputs, dtype=DTYPE)
        self.register_buffer("in_gain", torch.ones(n_inputs, dtype=DTYPE))
        self.register_buffer("in_min", -torch.ones(n_inputs, dtype=DTYPE))  # identity map
        self.register_buffer("out_gain", torch.ones(n_outputs, dtype=DTYPE))
        self.register_buffer("out_min", -torch.ones(n_outputs, dtype=DTYPE))

    # -- the learned quantity ------------------------------------------------------------

    def learned_target(self, x: torch.Tensor, f_n: torch.Tensor) -> torch.Tensor:
        """The quantity the network learns, from raw inputs and f_n labels.

        Parameters
        ----------
        x : torch.Tensor
            Raw inputs, shape (n, n_inputs) [kW, ..., p.u.].
        f_n : torch.Tensor
            No-load frequencies, shape (n, n_outputs) [p.u.].

        Returns
        -------
        torch.Tensor
            ``f_n`` [p.u.], ``P_set = (f_n - f) / m_p * S_base`` [kW] or
            ``dP_bat = (f_n - f_ref) / m_p * S_base - P_pv`` [kW], shape (n, n_outputs).
        """
        if self.power_setpoint:
            return (f_n - x[:, -1:]) / self.m_p_out * self.s_base_kva
        if self.battery_share:
            return (f_n - self.f_ref) / self.m_p_out * self.s_base_kva - x[:, : self.n_outputs]
        return f_n

    def fit_scaling(self, x: torch.Tensor, f_n: torch.Tensor) -> None:
        """Set the mapminmax buffers from training inputs and labels.

        Parameters
        ----------
        x : torch.Tensor
            Raw training inputs, shape (n, n_inputs).
        f_n : torch.Tensor
            Training labels, shape (n, n_outputs) [p.u.].
        """
        x = torch.as_tensor(x, dtype=DTYPE)
        f_n = torch.as_tensor(f_n, dtype=DTYPE)
        self.in_gain, self.in_min = mapminmax_params(x)
        self.out_gain, self.out_min = mapminmax_params(self.learned_target(x, f_n))

    def scale_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """Raw inputs -> [-1, 1] over the training range."""
        return self.in_gain * (x - self.in_min) - 1.0

    def scale_outputs(self, y: torch.Tensor) -> torch.Tensor:
        """Learned quantity (f_n [p.u.] or P_set [kW]) -> [-1, 1] over the training range."""
        return self.out_gain * (y - self.out_min) - 1.0

    def unscale_outputs(self, z: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`scale_outputs`."""
        return (z + 1.0) / self.out_gain + self.out_min

    def forward_scaled(self, x: torch.Tensor) -> torch.Tensor:
        """The network's own output on raw inputs, in the scaled space [-1, 1] [-]."""
        return self.output(torch.tanh(self.hidden(self.scale_inputs(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """No-load frequencies from raw inputs.

        Parameters
        ----------
        x : torch.Tensor
            Shape (n, n_inputs): the raw inputs in the module's order.

        Returns
        -------
        torch.Tensor
            ``f_n`` [p.u.], shape (n, n_outputs).
        """
        return self.f_n_from_scaled(x, self.forward_scaled(x))

    def f_n_from_scaled(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``f_n`` [p.u.] from the raw inputs ``x`` and the network's scaled output ``z``
        (:meth:`forward_scaled`): :meth:`forward` without evaluating the network again."""
        y = self.unscale_outputs(z)
        if self.power_setpoint:
            return x[:, -1:] + self.m_p_out * y / self.s_base_kva
        if self.battery_share:
            return self.f_ref + self.m_p_out * (x[:, : self.n_outputs] + y) / self.s_base_kva
        return y


class DecentralisedEMS(nn.Module):
    """One :class:`ScaledMLP` per DG; DG ``i`` sees only its local inputs.

    Takes the same full input vector as a centralised model and returns the same (n, N_DG)
    output, so both export to one controller interface. By default DG ``i`` sees
    ``(P_pv_i, f)`` of the paper's input ``(P_pv_1..N, f)``.

    Parameters
    ----------
    nets : sequence of ScaledMLP
        Net ``i`` has the inputs ``local_index[i]`` of the full vector and 1 output
        ``f_n_i`` [p.u.].
    local_index : sequence of sequence of int, optional
        Per DG, the positions of its inputs in the full vector
        (:func:`nnems.learning.formulations.local_positions`); every DG the same number.
        Default: ``[i, N]`` (``P_pv_i`` and the last input ``f``).
    n_inputs : int, optional
        Length of the full input vector; default ``N + 1``.
    """

    def __init__(
        self,
        nets: list[ScaledMLP],
        local_index: Sequence[Sequence[int]] | None = None,
        n_inputs: int | None = None,
    ) -> None:
        super().__init__()
        n_dg = len(nets)
        n_inputs = n_dg + 1 if n_inputs is None else int(n_inputs)
        if local_index is None:
            local_index = [[i, n_inputs - 1] for i in range(n_dg)]
        index = torch.as_tensor([list(map(int, row)) for row in local_index], dtype=torch.long)
        if index.shape[0] != n_dg or int(index.min()) < 0 or int(index.max()) >= n_inputs:
            raise ValueError(
                f"local_index must give {n_dg} rows of positions in 0..{n_inputs - 1}, "
                f"got {local_index}"
            )
        for i, net in enumerate(nets):
            if net.n_inputs != index.shape[1] or net.n_outputs != 1:
                raise ValueError(
                    f"decentralised net {i + 1} must map its {index.shape[1]} local inputs "
                    f"to f_n_{i + 1}, got {net.n_inputs} inputs and {net.n_outputs} outputs"
                )
        self.nets = nn.ModuleList(nets)
        self.register_buffer("local_index", index)
        self.n_dg = n_dg
        self.n_inputs = n_inputs
        self.n_outputs = n_dg

    def local_inputs(self, x: torch.Tensor, i: int) -> torch.Tensor:
        """DG ``i``'s own measurements from the full input, shape (n, local inputs)."""
        return x.index_select(1, self.local_index[i])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``f_n`` [p.u.], shape (n, N_DG), from the full input vector, shape (n, inputs)."""
        outputs: list[torch.Tensor] = []
        for i, net in enumerate(self.nets):
            outputs.append(net(self.local_inputs(x, i)))
        return torch.cat(outputs, dim=1)
