"""The learned controllers: two-layer feed-forward networks with their scaling built in.

The paper trains MATLAB's fitting network: inputs -> ``hidden`` tanh neurons -> linear
outputs, with ``mapminmax`` pre- and post-processing, i.e. every input and every target is
mapped affinely so that its training minimum and maximum land on -1 and +1. The modules
here hold that scaling as buffers, so they take raw physical inputs and return raw
no-load frequencies:

- inputs, in this order: ``P_pv_1 .. P_pv_N`` [kW] (PV power used), then ``f`` [p.u.];
- outputs: ``f_n_1 .. f_n_N`` [p.u. of 50 Hz].

Two formulations of the target (constructor option ``target``):

- ``"f_n"``: the network learns the no-load frequencies directly (the paper);
- ``"power_setpoint"``: the network learns the power the droop law implies,
  ``P_set_i = (f_n_i - f) / m_p * S_base`` [kW], and the module converts back,
  ``f_n_i = f + m_p * P_set_i / S_base``. The f_n labels of the DGs sit within about
  1e-4 p.u. of each other (6 kW of droop power), so in the f_n formulation the
  information that matters is a tiny difference between large, nearly equal numbers;
  the set-point is kW-sized and carries that information at order one. This tests the
  paper's explanation of its decentralised failure.

Everything is float64: the labels need a resolution of about 1e-7 p.u. (0.6 kW moves
1e-5 p.u.), float32's spacing at 1.0 is 1.2e-7 p.u. (7.5 W of droop power), and
Levenberg-Marquardt solves the normal equations, which square the Jacobian's condition
number.

:class:`NumpyMLP` re-implements a trained module in plain numpy for single decisions,
where torch's per-call overhead dominates.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from torch import nn

from nnems.grid.powerflow import DroopParams

__all__ = [
    "DTYPE",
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

Target = Literal["f_n", "power_setpoint"]
TARGETS: tuple[str, ...] = ("f_n", "power_setpoint")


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
        Number of inputs; the last one must be the measured frequency ``f`` [p.u.]
        (the ``power_setpoint`` target needs it to convert back).
    n_outputs : int
        Number of outputs ``f_n`` [p.u.].
    hidden : int
        Hidden tanh neurons (the paper: 10).
    target : {"f_n", "power_setpoint"}
        What the network learns; the module returns ``f_n`` [p.u.] in both cases.
    m_p : float or sequence of float
        P-f droop slope, one for all outputs or one per output [p.u./p.u.], used only by
        ``power_setpoint`` (DGs of unequal ratings have unequal slopes).
    s_base_kva : float
        Power base [kVA], used only by ``power_setpoint``.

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
    ) -> None:
        super().__init__()
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        self.n_inputs = n_inputs
        self.n_outputs = n_outputs
        self.hidden_size = hidden
        self.target = target
        self.power_setpoint = target == "power_setpoint"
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
            ``f_n`` [p.u.] or ``P_set = (f_n - f) / m_p * S_base`` [kW], shape (n, n_outputs).
        """
        if self.power_setpoint:
            return (f_n - x[:, -1:]) / self.m_p_out * self.s_base_kva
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
            Shape (n, n_inputs): ``P_pv`` [kW] columns, then ``f`` [p.u.].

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


class NumpyMLP:
    """A trained controller as one folded two-layer network in numpy (float64).

    ``f_n = W2 tanh(W1 x + b1) + b2 + c * f``, with the mapminmax scaling folded into the
    weights and biases, ``c_i = 1`` for outputs learned as power set-points (their
    ``m_p / S_base`` folded into ``W2``, ``b2``) and 0 otherwise. A
    :class:`DecentralisedEMS` becomes one block-structured network: DG ``i``'s hidden
    rows have non-zero weights only on ``P_pv_i`` and ``f``, so a single decision costs
    the same few numpy calls as the centralised model. The folding changes the rounding
    only: outputs agree with the module to about 1e-15 p.u.

    Parameters
    ----------
    w1 : numpy.ndarray
        Hidden weights on raw inputs, shape (H, N+1) [1/kW, 1/p.u.].
    b1 : numpy.ndarray
        Hidden biases, shape (H,) [-].
    w2 : numpy.ndarray
        Output weights, shape (N, H) [p.u.].
    b2 : numpy.ndarray
        Output biases, shape (N,) [p.u.].
    f_coeff : numpy.ndarray
        Coefficient of the input ``f`` added to each output, shape (N,) [-].
    """

    def __init__(
        self, w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, f_coeff: np.ndarray
    ) -> None:
        self.w1, self.b1, self.w2, self.b2 = w1, b1, w2, b2
        self.f_coeff = f_coeff
        self.n_inputs = w1.shape[1]
        self.n_outputs = w2.shape[0]
        # Skip the f term when no output needs it (the "f_n" target).
        self._uses_f = bool(np.any(f_coeff != 0))

    @staticmethod
    def _fold(net: ScaledMLP) -> tuple[np.ndarray, ...]:
        def arr(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy().astype(np.float64)

        w1, b1 = arr(net.hidden.weight), arr(net.hidden.bias)
        w2, b2 = arr(net.output.weight), arr(net.output.bias)
        g_in, m_in = arr(net.in_gain), arr(net.in_min)
        g_out, m_out = arr(net.out_gain), arr(net.out_min)
        # z = g_in (x - m_in) - 1  =>  W1 z + b1 = (W1 g_in) x + b1 - W1 (g_in m_in + 1)
        w1_raw = w1 * g_in
        b1_raw = b1 - w1 @ (g_in * m_in + 1.0)
        # y = (u + 1) / g_out + m_out, u = W2 h + b2
        w2_raw = w2 / g_out[:, None]
        b2_raw = (b2 + 1.0) / g_out + m_out
        coeff = np.zeros(w2.shape[0])
        if net.power_setpoint:  # f_n = f + m_p / S_base * y, one slope per output
            scale = arr(net.m_p_out) / float(net.s_base_kva)
            w2_raw, b2_raw = scale[:, None] * w2_raw, scale * b2_raw
            coeff = np.ones(w2.shape[0])
        return w1_raw, b1_raw, w2_raw, b2_raw, coeff

    @classmethod
    def from_module(cls, module: ScaledMLP | DecentralisedEMS) -> NumpyMLP:
        """Fold the weights and scaling of a trained module.

        Parameters
        ----------
        module : ScaledMLP or DecentralisedEMS
            Or either of them loaded from TorchScript.

        Returns
        -------
        NumpyMLP
        """
        # Duck-typed so that a loaded TorchScript module (which is neither class) works too.
        if hasattr(module, "nets"):
            n_in = int(module.n_inputs)
            # children(): a loaded TorchScript ModuleList cannot be iterated directly.
            parts = [cls._fold(net) for net in module.nets.children()]
            local = module.local_index.detach().cpu().numpy()
            hidden = [p[0].shape[0] for p in parts]
            w1 = np.zeros((sum(hidden), n_in))
            w2 = np.zeros((len(parts), sum(hidden)))
            start = 0
            for i, (part, h) in enumerate(zip(parts, hidden, strict=True)):
                w1[start : start + h, local[i]] = part[0]  # DG i's local inputs only
                w2[i, start : start + h] = part[2][0]
                start += h
            b1 = np.concatenate([p[1] for p in parts])
            b2 = np.concatenate([p[3] for p in parts])
            return cls(w1, b1, w2, b2, np.concatenate([p[4] for p in parts]))
        if hasattr(module, "hidden") and hasattr(module, "in_gain"):
            return cls(*cls._fold(module))
        raise TypeError(f"expected ScaledMLP or DecentralisedEMS, got {type(module).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``f_n`` [p.u.] from raw inputs, shape (n, N+1) -> (n, N) or (N+1,) -> (N,)."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            return self.single(x)
        y = np.tanh(x @ self.w1.T + self.b1) @ self.w2.T + self.b2
        return y + self.f_coeff * x[:, -1:] if self._uses_f else y

    def single(self, x: np.ndarray) -> np.ndarray:
        """One decision: ``(N+1,)`` float64 raw inputs -> ``(N,)`` f_n [p.u.].

        No conversion or reshaping, for the few microseconds a controller spends per
        decision.
        """
        y = self.w2 @ np.tanh(self.w1 @ x + self.b1) + self.b2
        return y + self.f_coeff * x[-1] if self._uses_f else y
