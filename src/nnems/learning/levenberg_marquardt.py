"""Full-batch Levenberg-Marquardt on a flat parameter vector, with MATLAB trainlm's damping.

For residuals ``r(p)`` (model minus target) and their Jacobian ``J = dr/dp``, one step
solves

.. math:: (J^T J + \\mu I) \\, \\delta p = -J^T r

by Cholesky. MATLAB's ``trainlm`` schedule: ``mu`` starts at 1e-3; a step that lowers the
sum of squares is accepted and ``mu`` is multiplied by 0.1; a step that does not is
rejected, ``mu`` is multiplied by 10 and the solve is repeated with the same Jacobian,
until a step is accepted or ``mu`` exceeds ``mu_max = 1e10``.

Jacobians come from ``torch.func``: :func:`residual_jacobian` for any residual function,
:func:`model_residuals` for a module's per-sample Jacobian (``vmap(jacrev)``); the two-layer
networks of the NN-EMS use the closed form :func:`two_layer_jacobian`, checked against it, and
train on :func:`two_layer_normal_equations`, which forms ``J^T J`` and ``J^T r`` from the
Jacobian's structure without the Jacobian itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, jacfwd, jacrev, vmap

__all__ = [
    "MU_DEC",
    "MU_INC",
    "MU_INIT",
    "MU_MAX",
    "LMResult",
    "LMStep",
    "flatten_parameters",
    "levenberg_marquardt",
    "lm_step",
    "load_flat_parameters",
    "model_residuals",
    "residual_jacobian",
    "two_layer_jacobian",
    "two_layer_normal_equations",
    "two_layer_residuals",
]

MU_INIT = 1e-3  # MATLAB trainlm defaults
MU_DEC = 0.1
MU_INC = 10.0
MU_MAX = 1e10

ResidualFn = Callable[[torch.Tensor], torch.Tensor]
JacobianFn = Callable[[torch.Tensor], torch.Tensor]
# p, r -> (J^T J, J^T r) at parameters p with residuals r = residual_fn(p).
NormalFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass(frozen=True)
class LMStep:
    """The outcome of one Levenberg-Marquardt epoch.

    Attributes
    ----------
    params : torch.Tensor
        Parameters after the step (unchanged if no step was accepted).
    sse : float
        Sum of squared residuals at ``params``.
    mu : float
        Damping for the next step.
    accepted : bool
        A step lowered the sum of squares; False means ``mu`` passed ``mu_max``.
    solves : int
        Linear solves tried (1 + number of rejected steps).
    grad_norm : float
        Norm of the gradient ``J^T r`` at the start of the step.
    residuals : torch.Tensor
        The residuals at ``params``, shape (m,): the next step's start, so that it need not
        evaluate them again.
    """

    params: torch.Tensor
    sse: float
    mu: float
    accepted: bool
    solves: int
    grad_norm: float
    residuals: torch.Tensor


@dataclass(frozen=True)
class LMResult:
    """The outcome of :func:`levenberg_marquardt`."""

    params: torch.Tensor
    sse: float
    mu: float
    iterations: int
    converged: bool
    reason: str


def residual_jacobian(residual_fn: ResidualFn, mode: str = "auto") -> JacobianFn:
    """Jacobian function of a residual function, by ``torch.func``.

    Parameters
    ----------
    residual_fn : callable
        ``p (k,) -> r (m,)``.
    mode : {"auto", "rev", "fwd"}
        ``jacrev`` costs one vector-Jacobian product per residual, ``jacfwd`` one
        Jacobian-vector product per parameter; "auto" picks ``jacfwd`` when there are
        fewer parameters than residuals (decided at the first call).

    Returns
    -------
    callable
        ``p (k,) -> J (m, k)``.
    """
    if mode == "rev":
        return jacrev(residual_fn)
    if mode == "fwd":
        return jacfwd(residual_fn)
    if mode != "auto":
        raise ValueError(f"mode must be 'auto', 'rev' or 'fwd', got {mode!r}")

    def jacobian(p: torch.Tensor) -> torch.Tensor:
        m = residual_fn(p).numel()
        return (jacfwd if p.numel() < m else jacrev)(residual_fn)(p)

    return jacobian


def lm_step(
    residual_fn: ResidualFn,
    params: torch.Tensor,
    mu: float = MU_INIT,
    *,
    jacobian_fn: JacobianFn | None = None,
    normal_fn: NormalFn | None = None,
    mu_dec: float = MU_DEC,
    mu_inc: float = MU_INC,
    mu_max: float = MU_MAX,
    residuals: torch.Tensor | None = None,
) -> LMStep:
    """One Levenberg-Marquardt epoch: one Jacobian, solves until a step is accepted.

    Parameters
    ----------
    residual_fn : callable
        ``p (k,) -> r (m,)``, residuals as model minus target.
    params : torch.Tensor
        Current parameters, shape (k,).
    mu : float
        Current damping [-].
    jacobian_fn : callable, optional
        ``p -> dr/dp (m, k)``; default :func:`residual_jacobian` of ``residual_fn``.
    normal_fn : callable, optional
        ``(p, r) -> (J^T J, J^T r)`` without the Jacobian (:func:`two_layer_normal_equations`);
        replaces ``jacobian_fn`` when given.
    mu_dec, mu_inc, mu_max : float
        Damping schedule (MATLAB trainlm's defaults).
    residuals : torch.Tensor, optional
        ``residual_fn(params)`` when already known (the previous step's ``residuals``): the
        same values, one model evaluation fewer.

    Returns
    -------
    LMStep
    """
    if residuals is None:
        with torch.no_grad():
            residuals = residual_fn(params)
    r = residuals.reshape(-1)
    sse = float(r @ r)
    if normal_fn is not None:
        with torch.no_grad():
            jtj, grad = normal_fn(params, r)
    else:
        jacobian_fn = jacobian_fn or residual_jacobian(residual_fn)
        jac = jacobian_fn(params).reshape(r.numel(), params.numel()).detach()
        jtj = jac.T @ jac
        grad = jac.T @ r
    eye = torch.eye(params.numel(), dtype=params.dtype, device=params.device)
    solves = 0
    while mu <= mu_max:
        solves += 1
        chol, info = torch.linalg.cholesky_ex(jtj + mu * eye)
        # info > 0: not positive definite at this mu, a failed step like a worse one.
        if int(info) == 0:
            step = torch.cholesky_solve(-grad[:, None], chol)[:, 0]
            candidate = params + step
            with torch.no_grad():
                r_new = residual_fn(candidate).reshape(-1)
            sse_new = float(r_new @ r_new)
            if sse_new < sse:
                return LMStep(
                    candidate.detach(),
                    sse_new,
                    mu * mu_dec,
                    True,
                    solves,
                    float(grad.norm()),
                    r_new,
                )
        mu *= mu_inc
    return LMStep(params, sse, mu, False, solves, float(grad.norm()), r)


def levenberg_marquardt(
    residual_fn: ResidualFn,
    params: torch.Tensor,
    *,
    max_iter: int = 100,
    mu: float = MU_INIT,
    sse_goal: float = 0.0,
    min_grad: float = 1e-12,
    jacobian_fn: JacobianFn | None = None,
    normal_fn: NormalFn | None = None,
) -> LMResult:
    """Minimise ``sum(r(p)**2)`` by repeated :func:`lm_step` (no validation set).

    Parameters
    ----------
    residual_fn : callable
        ``p (k,) -> r (m,)``.
    params : torch.Tensor
        Starting point, shape (k,).
    max_iter : int
        Epochs at most.
    mu : float
        Initial damping.
    sse_goal : float
        Stop once the sum of squares is at or below this.
    min_grad : float
        Stop once the gradient norm ``|J^T r|`` is below this (trainlm's ``min_grad``).
    jacobian_fn, normal_fn : callable, optional
        As in :func:`lm_step`.

    Returns
    -------
    LMResult
        ``converged`` is True when the goal or the gradient criterion was met.
    """
    if normal_fn is None:
        jacobian_fn = jacobian_fn or residual_jacobian(residual_fn)
    with torch.no_grad():
        r = residual_fn(params).reshape(-1)
    sse = float(r @ r)
    for iteration in range(1, max_iter + 1):
        if sse <= sse_goal:
            return LMResult(params, sse, mu, iteration - 1, True, "sse_goal")
        step = lm_step(
            residual_fn, params, mu, jacobian_fn=jacobian_fn, normal_fn=normal_fn, residuals=r
        )
        if step.grad_norm < min_grad:
            return LMResult(params, sse, mu, iteration - 1, True, "min_grad")
        params, sse, mu, r = step.params, step.sse, step.mu, step.residuals
        if not step.accepted:
            return LMResult(params, sse, mu, iteration, False, "mu_max")
    return LMResult(params, sse, mu, max_iter, sse <= sse_goal, "max_iter")


# -- modules as flat parameter vectors --------------------------------------------------


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """The module's trainable parameters as one detached vector (named-parameter order)."""
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()]).clone()


def _unflatten(module: nn.Module, flat: torch.Tensor) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    start = 0
    for name, p in module.named_parameters():
        out[name] = flat[start : start + p.numel()].reshape(p.shape)
        start += p.numel()
    return out


def load_flat_parameters(module: nn.Module, flat: torch.Tensor) -> None:
    """Copy a flat vector (as from :func:`flatten_parameters`) into the module in place."""
    with torch.no_grad():
        for name, value in _unflatten(module, flat).items():
            module.get_parameter(name).copy_(value)


def model_residuals(
    module: nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    forward: str = "forward",
) -> tuple[ResidualFn, JacobianFn]:
    """Residual and Jacobian functions of ``module`` on a data set.

    Parameters
    ----------
    module : torch.nn.Module
        The model; its buffers are held fixed.
    x : torch.Tensor
        Inputs, shape (n, k_in).
    y : torch.Tensor
        Targets in the space of ``getattr(module, forward)``, shape (n, k_out).
    forward : str
        Name of the method that maps ``x`` to the predictions (for example
        ``"forward_scaled"`` to fit in the scaled output space).

    Returns
    -------
    residual_fn : callable
        ``p -> (prediction - y).reshape(-1)``, shape (n * k_out,).
    jacobian_fn : callable
        ``p -> J``, shape (n * k_out, n_params), from per-sample ``vmap(jacrev)``: each
        sample's few outputs need few vector-Jacobian products.
    """
    adapter = _MethodAdapter(module, getattr(type(module), forward))
    buffers = {f"inner.{k}": v for k, v in module.named_buffers()}

    def predict(p: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        params = {f"inner.{k}": v for k, v in _unflatten(module, p).items()}
        return functional_call(adapter, {**params, **buffers}, (inputs,))

    def residual_fn(p: torch.Tensor) -> torch.Tensor:
        return (predict(p, x) - y).reshape(-1)

    def one_sample(p: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        return predict(p, xi[None, :])[0]

    per_sample = vmap(jacrev(one_sample), in_dims=(None, 0))

    def jacobian_fn(p: torch.Tensor) -> torch.Tensor:
        return per_sample(p, x).reshape(-1, p.numel())

    return residual_fn, jacobian_fn


def _two_layer_shapes(hidden: nn.Linear, output: nn.Linear) -> tuple[int, int, int, tuple]:
    """``H``, ``I``, ``O`` and the flat vector's block sizes (W1, b1, W2, b2)."""
    n_hidden, n_in = hidden.weight.shape
    n_out = output.weight.shape[0]
    return n_hidden, n_in, n_out, (n_hidden * n_in, n_hidden, n_out * n_hidden, n_out)


def two_layer_residuals(
    hidden: nn.Linear, output: nn.Linear, u: torch.Tensor, y: torch.Tensor
) -> ResidualFn:
    """Residuals ``W2 tanh(W1 u + b1) + b2 - y`` of a tanh-linear network on fixed inputs.

    The same values, bit for bit, as :func:`model_residuals`' ``residual_fn`` of a
    :class:`nnems.learning.models.ScaledMLP` on its ``forward_scaled`` with ``u`` its scaled
    inputs: the same two ``linear`` calls on views of the flat vector (in
    :func:`two_layer_jacobian`'s order). Without ``functional_call``'s re-parametrisation of
    the module and the inputs' scaling at every call, which were more than half the cost of a
    residual evaluation, and Levenberg-Marquardt evaluates them at every trial step.

    Parameters
    ----------
    hidden, output : torch.nn.Linear
        The layers (their shapes; the values come from the flat vector).
    u : torch.Tensor
        Inputs as the hidden layer sees them (already scaled), shape (n, k_in).
    y : torch.Tensor
        Targets in the output layer's space, shape (n, k_out).

    Returns
    -------
    callable
        ``p -> r``, shape (n * k_out,), sample-major.
    """
    n_hidden, n_in, n_out, sizes = _two_layer_shapes(hidden, output)

    def residual_fn(p: torch.Tensor) -> torch.Tensor:
        w1, b1, w2, b2 = torch.split(p, sizes)
        h = torch.tanh(nn.functional.linear(u, w1.reshape(n_hidden, n_in), b1))
        return (nn.functional.linear(h, w2.reshape(n_out, n_hidden), b2) - y).reshape(-1)

    return residual_fn


def two_layer_jacobian(hidden: nn.Linear, output: nn.Linear, u: torch.Tensor) -> JacobianFn:
    """Closed-form Jacobian of ``z = W2 tanh(W1 u + b1) + b2`` on fixed inputs ``u``.

    The same matrix as :func:`model_residuals`'s ``vmap(jacrev)`` for a tanh-linear network
    whose parameters are ``hidden.weight, hidden.bias, output.weight, output.bias`` in that
    order (:class:`nnems.learning.models.ScaledMLP`), at a fraction of its cost: LM needs one
    Jacobian per epoch, and reverse mode spent most of the training time on it. For sample
    ``n`` and output ``k`` with ``g_j = W2[k, j] (1 - h_j^2)``:

    .. math:: \\partial z_k / \\partial W1_{ji} = g_j u_i, \\quad
              \\partial z_k / \\partial b1_j = g_j, \\quad
              \\partial z_k / \\partial W2_{k'j} = \\delta_{kk'} h_j, \\quad
              \\partial z_k / \\partial b2_{k'} = \\delta_{kk'}.

    Parameters
    ----------
    hidden, output : torch.nn.Linear
        The layers (their shapes; the values come from the flat vector).
    u : torch.Tensor
        Inputs as the hidden layer sees them (already scaled), shape (n, k_in).

    Returns
    -------
    callable
        ``p -> J``, shape (n * k_out, n_params), rows ordered sample-major as the residuals.
    """
    n_hidden, n_in, n_out, sizes = _two_layer_shapes(hidden, output)
    n = u.shape[0]
    # The Jacobian is written into one buffer, blocks in place: the parts that do not depend
    # on the weights (the output bias's identity, the zeros of the other outputs' weights)
    # once, the rest at every call. The values are the same as concatenating the blocks, which
    # copied a matrix of n * O * P entries at every epoch.
    starts = np.cumsum((0, *sizes))
    jac = torch.zeros(n, n_out, int(starts[-1]), dtype=u.dtype, device=u.device)
    jac[:, :, starts[3] :] = torch.eye(n_out, dtype=u.dtype, device=u.device)
    w1_block = jac[:, :, starts[0] : starts[1]].view(n, n_out, n_hidden, n_in)
    b1_block = jac[:, :, starts[1] : starts[2]]
    w2_blocks = [
        jac[:, k, starts[2] + k * n_hidden : starts[2] + (k + 1) * n_hidden] for k in range(n_out)
    ]

    def jacobian_fn(p: torch.Tensor) -> torch.Tensor:
        w1, b1, w2, _ = torch.split(p, sizes)
        w1, w2 = w1.reshape(n_hidden, n_in), w2.reshape(n_out, n_hidden)
        h = torch.tanh(u @ w1.T + b1)  # (n, H)
        g = w2[None, :, :] * (1.0 - h * h)[:, None, :]  # (n, O, H)
        torch.mul(g[:, :, :, None], u[:, None, None, :], out=w1_block)
        b1_block.copy_(g)
        for block in w2_blocks:
            block.copy_(h)
        return jac.view(n * n_out, -1)

    return jacobian_fn


def two_layer_normal_equations(hidden: nn.Linear, output: nn.Linear, u: torch.Tensor) -> NormalFn:
    """``J^T J`` and ``J^T r`` of :func:`two_layer_jacobian`'s Jacobian, without forming it.

    With ``s_j = 1 - h_j^2``, ``u~ = [u, 1]`` and ``h^ = [h, 1]`` per sample, and the hidden
    layer's parameters taken as pairs ``(j, c)`` (``W1[j, c]``, the bias at ``c = I``), the
    Jacobian's rows are ``W2[k, j] s_j u~_c`` (hidden) and ``delta_kk' h^_j'`` (output ``k'``).
    Summing over samples and outputs:

    .. math:: (J^T J)_{(j,c),(j',c')} = (W_2^T W_2)_{jj'} \\sum_n s_j s_{j'} u~_c u~_{c'},
              \\quad (J^T J)_{(j,c),(k,j')} = W2_{kj} \\sum_n s_j u~_c h^_{j'},
              \\quad (J^T J)_{(k,j),(k',j')} = \\delta_{kk'} \\sum_n h^_j h^_{j'},

    and ``(J^T r)_{(j,c)} = sum_n s_j (r W2)_j u~_c``, ``(J^T r)_{(k,j)} = sum_n r_k h^_j``.
    That is about a sixth of the products of ``J^T J`` from the ``(n O) x P`` Jacobian (the
    output blocks are shared by the outputs, the hidden block by the outputs' sum), and the
    Jacobian is never written. The same matrices to rounding (``tests/test_learning.py``); the
    parameters in :func:`two_layer_jacobian`'s order.

    The arguments are :func:`two_layer_jacobian`'s. Returns ``(p, r) -> (J^T J, J^T r)``,
    with ``r`` the residuals, sample-major, shape (n * k_out,).
    """
    n_hidden, n_in, n_out, sizes = _two_layer_shapes(hidden, output)
    n = u.shape[0]
    ones = torch.ones(n, 1, dtype=u.dtype, device=u.device)
    u_tilde = torch.cat([u, ones], dim=1)  # (n, I + 1)
    width = n_in + 1
    n_hid = n_hidden * width  # hidden pairs (j, c)
    n_params = n_hid + n_out * (n_hidden + 1)
    # Parameter order of two_layer_jacobian, as positions in the pair layout: W1[j, i] is
    # (j, i), b1[j] is (j, I); W2[k, j] is output pair (k, j), b2[k] is (k, H).
    j, i = np.divmod(np.arange(n_hidden * n_in), n_in)
    order = np.concatenate(
        [
            j * width + i,
            np.arange(n_hidden) * width + n_in,
            n_hid
            + np.arange(n_out * n_hidden) // n_hidden * (n_hidden + 1)
            + np.arange(n_out * n_hidden) % n_hidden,
            n_hid + np.arange(n_out) * (n_hidden + 1) + n_hidden,
        ]
    )
    order_t = torch.as_tensor(order, device=u.device)
    block = torch.ones(width, width, dtype=u.dtype, device=u.device)
    # The two (n, H, I + 1) products are written into buffers allocated once, and the
    # gradient's factor (r W2)_j is broadcast over c instead of repeated: the same products,
    # summed by the same reduction, so the same bits as fresh tensors, at about half the time
    # of those two lines (a buffer of n H (I + 1) values is tens of MB for the month).
    z_buffer = torch.empty(n, n_hidden, width, dtype=u.dtype, device=u.device)
    grad_buffer = torch.empty_like(z_buffer)

    def normal_fn(p: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w1, b1, w2, _ = torch.split(p, sizes)
        w1, w2 = w1.reshape(n_hidden, n_in), w2.reshape(n_out, n_hidden)
        h = torch.tanh(u @ w1.T + b1)  # (n, H)
        s = 1.0 - h * h
        h_hat = torch.cat([h, ones], dim=1)  # (n, H + 1)
        z = torch.mul(s[:, :, None], u_tilde[:, None, :], out=z_buffer).view(n, n_hid)
        residual = r.reshape(n, n_out)
        full = torch.empty(n_params, n_params, dtype=u.dtype, device=u.device)
        full[:n_hid, :n_hid] = torch.kron(w2.T @ w2, block) * (z.T @ z)
        cross = z.T @ h_hat  # (H (I + 1), H + 1)
        # W2[k, j] per hidden pair (j, c): each output's cross block scales the rows of j.
        w2_rows = w2.repeat_interleave(width, dim=1)  # (O, H (I + 1))
        cross_k = (w2_rows[:, :, None] * cross[None, :, :]).permute(1, 0, 2)
        full[:n_hid, n_hid:] = cross_k.reshape(n_hid, n_out * (n_hidden + 1))
        full[n_hid:, :n_hid] = full[:n_hid, n_hid:].T
        full[n_hid:, n_hid:] = torch.kron(
            torch.eye(n_out, dtype=u.dtype, device=u.device), h_hat.T @ h_hat
        )
        grad = torch.cat(
            [
                torch.mul(z_buffer, (residual @ w2)[:, :, None], out=grad_buffer)
                .view(n, n_hid)
                .sum(dim=0),
                (residual.T @ h_hat).reshape(-1),
            ]
        )
        return full[order_t][:, order_t], grad[order_t]

    return normal_fn


class _MethodAdapter(nn.Module):
    """Wraps ``module`` so that ``forward`` calls one of its other methods."""

    def __init__(self, module: nn.Module, method: Callable) -> None:
        super().__init__()
        self.inner = module
        self.method = method

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return self.method(self.inner, inputs)
