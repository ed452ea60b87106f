"""A sound certificate of the NN-EMS loop gain over a whole box of inputs.

The closed loop of the EMS is ``f -> controller -> f_n -> droop network -> f``. At fixed
PV power its derivative, the loop gain, is

    g = sum_j s_j d_j,   d_j = d f_n_j / d f  (the controller),
                         s_j = d f / d f_n_j  (the plant's sensitivity).

For droop DGs of slopes ``m_p,j`` feeding constant-power loads over a lossless network,
``s_j = (1/m_p,j) / sum_k (1/m_p,k)`` exactly; losses and voltage-dependent loads move the
``s_j`` a little, so the caller passes intervals ``[s_lo_j, s_hi_j]`` that hold over the
operating range.

The controller is a folded two-layer network (:class:`nnems.learning.models.NumpyMLP`),
``f_n = W2 tanh(W1 x + b1) + b2 + c x_f`` on raw inputs ``x``. Its Jacobian column of
input ``k`` is

    d f_n_i / d x_k = sum_h W2[i, h] tanh'(z_h) W1[h, k] + c_i [k is f],   z = W1 x + b1,

and interval arithmetic bounds it over a box of inputs: ``z`` by the centre-radius form
``W1 x_c + b1 +- |W1| x_r``, each ``tanh'(z_h) = 1 - tanh(z_h)^2`` by its exact extremes
over ``[z_lo_h, z_hi_h]`` (it is even and decreasing in ``|z|``), the sum term by term.
The per-term hull ignores that all hidden units see the same ``x``, so the bound is sound
but may be loose; partitioning the box into cells tightens it, linearly in the cell size.
The mean-value form (``mean_value=True``: the Jacobian at the box's centre plus bounds of
the second derivatives, with ``tanh''`` by its exact extremes, times the half-widths)
is intersected with it and tightens quadratically where the hidden units' terms cancel.

Soundness includes floating point: every bound is widened outward by an a-priori bound on
its rounding error (Higham's ``gamma_n = n u / (1 - n u)`` times the sum of the absolute
terms, ``u = 2^-53``) and then by one more unit in the last place, so a bound may exceed the
real-arithmetic one by about 1e-15 relative, never fall short of it. The one assumption:
numpy's ``cosh`` and ``tanh`` are accurate to within 32 ulp (they are to a few).

:func:`certify_box` partitions a box into cells (the frequency column is by default not
split, so every cell covers the whole f range, which is what a uniqueness statement needs),
bounds ``d`` and ``g`` per cell and marks the cells where ``sup |g| < 1``: there the loop
map is a contraction in f over the cell's f range for every other input in the cell, so it
has at most one fixed point in that range. Existence is not claimed (that also needs the
map to send the f range into itself). :func:`sampled_jacobian` gives the exact Jacobian at
sample points, for showing that sampled values lie inside the certified intervals; a cell
counts as certified only by the sound bound, never by samples.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "FoldedNetwork",
    "PlantSensitivity",
    "certify_controller",
    "controller_box",
    "affine_interval",
    "certification_summary",
    "certify_box",
    "jacobian_column_bounds",
    "loop_gain_bounds",
    "sampled_cell_gains",
    "tighten_with_sensitivity_sum",
    "sampled_jacobian",
    "tanh_derivative_interval",
    "tanh_second_derivative_interval",
]

logger = logging.getLogger(__name__)

# Unit roundoff of float64 (round to nearest): |fl(a op b) - a op b| <= U |a op b|.
_U = np.finfo(np.float64).eps / 2.0
# Absolute floor of every rounding margin: covers underflow of products to subnormals.
_TINY = np.finfo(np.float64).tiny
# Margin [ulp] on 1/cosh(z)^2: numpy's cosh is accurate to a few ulp, then one square and
# one division; 32 ulp leaves room many times over and is still ~4e-15 relative.
_SECH2_ULPS = 32.0


def _gamma(n: int) -> float:
    """Higham's ``gamma_n = n u / (1 - n u)``: the relative rounding error of a sum or dot
    product of ``n`` terms, in any order, bounded against the sum of the absolute terms."""
    return n * _U / (1.0 - n * _U)


def _outward(
    lo: np.ndarray, hi: np.ndarray, magnitude: np.ndarray, n_ops: int
) -> tuple[np.ndarray, np.ndarray]:
    """Widen a computed interval by its rounding-error bound, then by one ulp each way.

    ``magnitude`` is the (computed) sum of the absolute values of every term that entered
    the interval; the factor 2 covers the rounding of the margin itself and of the final
    additions.
    """
    slack = 2.0 * _gamma(n_ops + 3) * magnitude + n_ops * _TINY
    return np.nextafter(lo - slack, -np.inf), np.nextafter(hi + slack, np.inf)


@dataclass(frozen=True)
class FoldedNetwork:
    """A two-layer tanh network ``f_n = W2 tanh(W1 x + b1) + b2 + f_coeff * x[f_coeff_column]``.

    Parameters
    ----------
    w1 : numpy.ndarray
        Hidden weights on raw inputs, shape (H, n_in) [1/unit of each input].
    b1 : numpy.ndarray
        Hidden biases, shape (H,) [-].
    w2 : numpy.ndarray
        Output weights, shape (N, H) [p.u.].
    b2 : numpy.ndarray
        Output biases, shape (N,) [p.u.].
    f_coeff : numpy.ndarray
        Coefficient of the direct input term per output, shape (N,) [-] (1 for outputs
        learned as power set-points, 0 otherwise).
    f_coeff_column : int
        The input that ``f_coeff`` multiplies (``f``'s column).

    Raises
    ------
    ValueError
        On inconsistent shapes, non-finite weights or a column out of range.
    """

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    f_coeff: np.ndarray
    f_coeff_column: int

    def __post_init__(self) -> None:
        for name in ("w1", "b1", "w2", "b2", "f_coeff"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"network weight {name} has non-finite entries")
            object.__setattr__(self, name, value)
        if self.w1.ndim != 2 or self.w2.ndim != 2:
            raise ValueError(f"w1 and w2 must be 2-D; got shapes {self.w1.shape}, {self.w2.shape}")
        hidden, n_in = self.w1.shape
        n_out = self.w2.shape[0]
        expected = {"b1": (hidden,), "w2": (n_out, hidden), "b2": (n_out,), "f_coeff": (n_out,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"network weight {name} has shape {getattr(self, name).shape}, expected "
                    f"{shape} for w1 of shape {self.w1.shape} and {n_out} outputs"
                )
        column = int(self.f_coeff_column)
        if not 0 <= column < n_in:
            raise ValueError(f"f_coeff_column {column} is not an input column (0..{n_in - 1})")
        object.__setattr__(self, "f_coeff_column", column)

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``n_in``."""
        return self.w1.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs ``N``."""
        return self.w2.shape[0]

    @classmethod
    def from_numpy_mlp(cls, mlp: Any) -> FoldedNetwork:
        """The network of a :class:`~nnems.learning.models.NumpyMLP`, whose direct term
        ``f_coeff * x[-1]`` acts on the last input.

        Raises
        ------
        ValueError
            The network feeds an input forward (a battery-share target), a direct term this
            network does not hold: its bounds would leave that term out.
        """
        if getattr(mlp, "feed_index", None) is not None:
            raise ValueError(
                "the network feeds its inputs "
                f"{np.asarray(mlp.feed_index).tolist()} forward (a battery-share target); "
                "its bounds are not implemented"
            )
        return cls(mlp.w1, mlp.b1, mlp.w2, mlp.b2, mlp.f_coeff, mlp.w1.shape[1] - 1)


def _as_network(network: Any) -> FoldedNetwork:
    if isinstance(network, FoldedNetwork):
        return network
    if all(hasattr(network, name) for name in ("w1", "b1", "w2", "b2", "f_coeff")):
        return FoldedNetwork.from_numpy_mlp(network)
    raise TypeError(f"expected a FoldedNetwork or a NumpyMLP, got {type(network).__name__}")


def _check_box(lower: np.ndarray, upper: np.ndarray, n_in: int) -> tuple[np.ndarray, np.ndarray]:
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if lower.shape != upper.shape or lower.shape[-1:] != (n_in,) or lower.ndim > 2:
        raise ValueError(
            f"box bounds must have shape (n_in,) or (B, n_in) with n_in = {n_in}; got lower "
            f"{lower.shape}, upper {upper.shape}"
        )
    bad = ~(np.isfinite(lower) & np.isfinite(upper) & (lower <= upper))
    if np.any(bad):
        where = np.argwhere(np.atleast_2d(bad))[0]
        box, column = int(where[0]), int(where[1])
        raise ValueError(
            f"box {box}, input column {column}: need finite lower <= upper, got "
            f"[{np.atleast_2d(lower)[box, column]}, {np.atleast_2d(upper)[box, column]}]"
        )
    return lower, upper


def affine_interval(
    w: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of ``W x + b`` over the box ``lower <= x <= upper``.

    Centre-radius form: with ``x_c = (lower + upper) / 2`` and ``x_r = (upper - lower) / 2``,
    ``W x + b`` lies in ``W x_c + b -+ |W| x_r`` (exact in real arithmetic: each row is
    extreme at a corner), widened outward by its rounding-error bound.

    Parameters
    ----------
    w : numpy.ndarray
        Shape (H, n_in) [1/unit].
    b : numpy.ndarray
        Shape (H,) [-].
    lower, upper : numpy.ndarray
        One box, shape (n_in,), or B boxes, shape (B, n_in) [unit of each input].

    Returns
    -------
    lo, hi : numpy.ndarray
        Shape (H,) or (B, H) [-].

    Raises
    ------
    ValueError
        If a bound is not finite or ``lower > upper`` (names the box and the column).
    """
    w = np.asarray(w, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lower, upper = _check_box(lower, upper, w.shape[1])
    centre = 0.5 * (lower + upper)
    # Rounded up, so that [centre - radius, centre + radius] holds the box exactly.
    radius = np.nextafter(np.maximum(upper - centre, centre - lower), np.inf)
    abs_w = np.abs(w)
    z_centre = centre @ w.T + b
    z_radius = radius @ abs_w.T
    magnitude = np.abs(centre) @ abs_w.T + np.abs(b) + z_radius
    return _outward(z_centre - z_radius, z_centre + z_radius, magnitude, w.shape[1] + 1)


def _sech2(z: np.ndarray) -> np.ndarray:
    """``tanh'(z) = 1 - tanh(z)^2 = 1 / cosh(z)^2``, accurate to a few ulp also where it is
    tiny (``1 - tanh^2`` cancels to 0 for |z| > 19); 0 where cosh overflows."""
    with np.errstate(over="ignore"):
        return 1.0 / np.cosh(z) ** 2


def _checked_intervals(z_lo: np.ndarray, z_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The interval ends as float64 arrays; refused unless of one shape, ordered, not NaN."""
    z_lo = np.asarray(z_lo, dtype=np.float64)
    z_hi = np.asarray(z_hi, dtype=np.float64)
    if z_lo.shape != z_hi.shape:
        raise ValueError(f"z_lo has shape {z_lo.shape}, z_hi {z_hi.shape}")
    if not np.all(z_lo <= z_hi):  # also False for NaN
        raise ValueError("need z_lo <= z_hi (and no NaN) in every interval")
    return z_lo, z_hi


def tanh_derivative_interval(z_lo: np.ndarray, z_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact extremes of ``tanh'(z) = 1 - tanh(z)^2`` over ``[z_lo, z_hi]``, elementwise.

    ``tanh'`` is even and strictly decreasing in ``|z|``: its maximum is at the point of the
    interval closest to 0 (1 if the interval holds 0), its minimum at the endpoint farthest
    from 0. Both are then widened by a few ulp for rounding and clipped to [0, 1], the
    range of ``tanh'``.

    Parameters
    ----------
    z_lo, z_hi : numpy.ndarray
        Interval ends, same shape [-].

    Returns
    -------
    lo, hi : numpy.ndarray
        Same shape, ``0 <= lo <= tanh'(z) <= hi <= 1`` for every ``z`` in the interval [-].

    Raises
    ------
    ValueError
        If an end is NaN or ``z_lo > z_hi``.
    """
    z_lo, z_hi = _checked_intervals(z_lo, z_hi)
    nearest = np.where((z_lo <= 0.0) & (z_hi >= 0.0), 0.0, np.minimum(np.abs(z_lo), np.abs(z_hi)))
    farthest = np.maximum(np.abs(z_lo), np.abs(z_hi))
    margin = _SECH2_ULPS * 2.0 * _U
    hi = np.minimum(_sech2(nearest) * (1.0 + margin), 1.0)
    lo = np.maximum(_sech2(farthest) * (1.0 - margin), 0.0)
    return lo, hi


# tanh''(z) = -2 tanh(z) sech(z)^2 is odd, extreme at z = -+atanh(1/sqrt(3)) with the values
# +-4 / (3 sqrt(3)); it decreases on [-z*, z*] and increases outside.
_TANH2_Z_PEAK = float(np.arctanh(1.0 / np.sqrt(3.0)))
_TANH2_PEAK = 4.0 / (3.0 * np.sqrt(3.0))


def tanh_second_derivative_interval(
    z_lo: np.ndarray, z_hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact extremes of ``tanh''(z) = -2 tanh(z) (1 - tanh(z)^2)`` over ``[z_lo, z_hi]``.

    The extremes are at the ends, or the peak ``+-4 / (3 sqrt(3))`` at ``z = -+z*``,
    ``z* = atanh(1 / sqrt(3))`` [-], where the interval holds ``-+z*``. The ends' values are
    widened by a few ulp for rounding; a peak counts as held when the interval comes within
    1e-12 of it, and its value is rounded up, so ``z*``'s own rounding cannot lose it.

    Parameters
    ----------
    z_lo, z_hi : numpy.ndarray
        Interval ends, same shape [-].

    Returns
    -------
    lo, hi : numpy.ndarray
        Same shape [-].
    """
    z_lo, z_hi = _checked_intervals(z_lo, z_hi)

    def value(z: np.ndarray) -> np.ndarray:
        return -2.0 * np.tanh(z) * _sech2(z)

    at_lo, at_hi = value(z_lo), value(z_hi)
    margin = _SECH2_ULPS * 2.0 * _U
    lo = np.minimum(at_lo, at_hi)
    hi = np.maximum(at_lo, at_hi)
    lo, hi = lo - margin * np.abs(lo) - _TINY, hi + margin * np.abs(hi) + _TINY
    peak = _TANH2_PEAK * (1.0 + margin)
    reach = 1e-12
    lo = np.where((z_lo <= _TANH2_Z_PEAK + reach) & (z_hi >= _TANH2_Z_PEAK - reach), -peak, lo)
    hi = np.where((z_lo <= -_TANH2_Z_PEAK + reach) & (z_hi >= -_TANH2_Z_PEAK - reach), peak, hi)
    return lo, hi


def jacobian_column_bounds(
    network: Any,
    lower: np.ndarray,
    upper: np.ndarray,
    column: int,
    *,
    mean_value: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of ``d f_n_i / d x_column`` over every box, for every output ``i``.

    ``d f_n_i / d x_k = sum_h W2[i, h] W1[h, k] tanh'(z_h) + c_i [k == f_coeff_column]``,
    bounded term by term: ``a_ih = W2[i, h] W1[h, k]`` times ``tanh'(z_h)`` in
    ``[t_lo_h, t_hi_h]`` (``t >= 0``) lies in ``[a t_lo, a t_hi]`` for ``a >= 0`` and in
    ``[a t_hi, a t_lo]`` for ``a < 0``; the sum of the term intervals bounds the sum.

    With ``mean_value``, the result is intersected with the mean-value form: for ``x`` in
    the box, ``d_i(x) = d_i(x_c) + grad d_i(xi) . (x - x_c)`` for some ``xi`` in the box, so
    ``d_i(x)`` lies within ``d_i(x_c) -+ sum_m G_im r_m``, where ``x_c``, ``r`` are the box's
    centre and half-widths and ``G_im`` bounds ``|d^2 f_n_i / d x_k d x_m|`` over the box
    (the same term-by-term interval sum, with ``W1[h, m] tanh''(z_h)``). Both forms are
    sound, so their intersection is; the mean-value form shrinks with the square of the
    box size where hidden units' terms cancel, the term-by-term form only linearly.

    Parameters
    ----------
    network : FoldedNetwork or NumpyMLP
        The controller (a NumpyMLP's direct term acts on its last input).
    lower, upper : numpy.ndarray
        Shape (n_in,) or (B, n_in): the boxes [unit of each input].
    column : int
        The input to differentiate by.
    mean_value : bool
        Also apply the mean-value form (tighter on small boxes, about twice the work).

    Returns
    -------
    lo, hi : numpy.ndarray
        Shape (N,) or (B, N) [unit of f_n / unit of the input].
    """
    net = _as_network(network)
    column = _check_column(column, net.n_inputs, "column")
    z_lo, z_hi = affine_interval(net.w1, net.b1, lower, upper)
    terms = net.w2 * net.w1[:, column]  # a_ih, shape (N, H)
    lo, hi = _interval_dot(*tanh_derivative_interval(z_lo, z_hi), terms)
    if column == net.f_coeff_column:
        # The direct term is exact (c is a float added to both ends); one more rounding.
        lo = np.nextafter(lo + net.f_coeff, -np.inf)
        hi = np.nextafter(hi + net.f_coeff, np.inf)
    if not mean_value:
        return lo, hi
    lower, upper = _check_box(lower, upper, net.n_inputs)
    centre = 0.5 * (lower + upper)
    radius = np.nextafter(np.maximum(upper - centre, centre - lower), np.inf)
    at_centre_lo, at_centre_hi = jacobian_column_bounds(net, centre, centre, column)
    # Second derivatives d^2 f_n_i / d x_k d x_m = sum_h a_ih W1[h, m] tanh''(z_h).
    q_lo, q_hi = tanh_second_derivative_interval(z_lo, z_hi)  # (..., H)
    second = terms[:, :, None] * net.w1[None, :, :]  # (N, H, n_in)
    n_out, hidden, n_in = second.shape
    flat = second.transpose(0, 2, 1).reshape(n_out * n_in, hidden)
    h_lo, h_hi = _interval_dot(q_lo, q_hi, flat, signed=True)
    shape = (*h_lo.shape[:-1], n_out, n_in)
    bound = np.maximum(np.abs(h_lo), np.abs(h_hi)).reshape(shape)
    # sum_m G_im r_m rounded up: the sum is of non-negative terms.
    spread = np.einsum("...im,...m->...i", bound, radius)
    spread = np.nextafter(spread * (1.0 + _gamma(n_in + 1)) + n_in * _TINY, np.inf)
    lo = np.maximum(lo, np.nextafter(at_centre_lo - spread, -np.inf))
    hi = np.minimum(hi, np.nextafter(at_centre_hi + spread, np.inf))
    return lo, hi


def _interval_dot(
    t_lo: np.ndarray, t_hi: np.ndarray, weights: np.ndarray, *, signed: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of ``sum_h weights[i, h] t_h`` for ``t_h`` in ``[t_lo_h, t_hi_h]``.

    Term by term: a weight ``>= 0`` takes the interval as it is, a negative one reversed.
    ``signed`` allows ``t`` of either sign (else ``t >= 0`` is assumed, as for ``tanh'``).
    """
    positive, negative = np.maximum(weights, 0.0), np.minimum(weights, 0.0)
    lo = t_lo @ positive.T + t_hi @ negative.T
    hi = t_hi @ positive.T + t_lo @ negative.T
    t_abs = np.maximum(np.abs(t_lo), np.abs(t_hi)) if signed else t_hi
    magnitude = t_abs @ np.abs(weights).T
    # Two roundings per term (the weight's own product and the multiplication by t), then
    # 2H additions.
    return _outward(lo, hi, magnitude, 2 * weights.shape[1] + 2)


def loop_gain_bounds(
    d_lo: np.ndarray, d_hi: np.ndarray, s_lo: np.ndarray, s_hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of the loop gain ``g = sum_j s_j d_j`` over the intervals of ``s`` and ``d``.

    Each product ``s_j d_j`` lies between the smallest and the largest of the four products
    of the interval ends; the sum of those intervals bounds ``g``.

    Parameters
    ----------
    d_lo, d_hi : numpy.ndarray
        Bounds of ``d f_n_j / d f``, shape (N,) or (B, N) [-].
    s_lo, s_hi : numpy.ndarray
        Bounds of the plant's sensitivity ``d f / d f_n_j``, broadcastable to ``d`` [-].

    Returns
    -------
    g_lo, g_hi : numpy.ndarray
        Shape () or (B,) [-].

    Raises
    ------
    ValueError
        If an interval has its lower end above its upper end (or is NaN).
    """
    d_lo, d_hi = np.asarray(d_lo, dtype=np.float64), np.asarray(d_hi, dtype=np.float64)
    s_lo, s_hi = np.asarray(s_lo, dtype=np.float64), np.asarray(s_hi, dtype=np.float64)
    if not np.all(d_lo <= d_hi):
        raise ValueError("need d_lo <= d_hi (and no NaN) for every output")
    if not np.all(s_lo <= s_hi):
        raise ValueError("need s_lo <= s_hi (and no NaN) for every DG")
    products = np.stack(np.broadcast_arrays(s_lo * d_lo, s_lo * d_hi, s_hi * d_lo, s_hi * d_hi))
    lo = products.min(axis=0).sum(axis=-1)
    hi = products.max(axis=0).sum(axis=-1)
    magnitude = np.abs(products).max(axis=0).sum(axis=-1)
    return _outward(lo, hi, magnitude, d_lo.shape[-1] + 1)


def sampled_jacobian(network: Any, points: np.ndarray, f_column: int) -> np.ndarray:
    """The exact Jacobian column ``d f_n / d x_f_column`` at sample points (analytic).

    ``sum_h W2[i, h] tanh'(z_h) W1[h, f_column] + c_i [f_column == f_coeff_column]`` with
    ``z = W1 x + b1``: a check of the certified intervals, never a certificate.

    Parameters
    ----------
    network : FoldedNetwork or NumpyMLP
    points : numpy.ndarray
        Raw inputs, shape (P, n_in) or (n_in,) [unit of each input].
    f_column : int
        The input to differentiate by (f's column for the loop gain).

    Returns
    -------
    numpy.ndarray
        Shape (P, N) or (N,) [unit of f_n / unit of the input].
    """
    net = _as_network(network)
    f_column = _check_column(f_column, net.n_inputs, "f_column")
    points = np.asarray(points, dtype=np.float64)
    slope = _sech2(points @ net.w1.T + net.b1) * net.w1[:, f_column]
    jacobian = slope @ net.w2.T
    if f_column == net.f_coeff_column:
        jacobian = jacobian + net.f_coeff
    return jacobian


def _check_column(column: int, n_in: int, name: str) -> int:
    if not 0 <= int(column) < n_in or int(column) != column:
        raise ValueError(f"{name} {column!r} is not an input column (0..{n_in - 1})")
    return int(column)


# --- cells -------------------------------------------------------------------------------


def _cell_bounds(
    net: FoldedNetwork,
    lower: np.ndarray,
    upper: np.ndarray,
    f_column: int,
    f_pieces: np.ndarray,
    s_lo: np.ndarray,
    s_hi: np.ndarray,
    mean_value: bool,
    chunk: int = 50_000,
) -> tuple[np.ndarray, ...]:
    """Bounds of d and g per cell, each cell's f range cut into ``f_pieces`` sub-ranges.

    The union of the pieces' bounds bounds the whole cell (the pieces tile its f range),
    so pieces tighten the bound without narrowing the f range the cell speaks for. Cells
    are taken about ``chunk`` sub-boxes at a time, to bound the memory.
    """
    ends = np.cumsum(f_pieces)
    starts = np.searchsorted(ends, np.arange(0, ends[-1], chunk), side="right")
    parts = [
        _cell_bounds_chunk(
            net, lower[a:b], upper[a:b], f_column, f_pieces[a:b], s_lo, s_hi, mean_value
        )
        for a, b in zip(starts, [*starts[1:], len(lower)], strict=True)
        if b > a
    ]
    return tuple(np.concatenate([part[k] for part in parts]) for k in range(4))


def _cell_bounds_chunk(
    net: FoldedNetwork,
    lower: np.ndarray,
    upper: np.ndarray,
    f_column: int,
    f_pieces: np.ndarray,
    s_lo: np.ndarray,
    s_hi: np.ndarray,
    mean_value: bool,
) -> tuple[np.ndarray, ...]:
    owner = np.repeat(np.arange(len(lower)), f_pieces)
    first = np.concatenate(([0], np.cumsum(f_pieces)[:-1]))
    k = np.arange(owner.size) - first[owner]  # piece index within its cell
    n = f_pieces[owner]
    f_lo, f_hi = lower[owner, f_column], upper[owner, f_column]
    width = f_hi - f_lo
    sub_lo, sub_hi = lower[owner].copy(), upper[owner].copy()
    # Piece edges f_lo + width k / n: neighbours compute the same shared edge and the end
    # pieces end on f_lo and f_hi exactly, so the pieces tile the range; clipped, since a
    # rounded-up width could put an inner edge past f_hi.
    sub_lo[:, f_column] = np.where(k == 0, f_lo, np.clip(f_lo + width * (k / n), f_lo, f_hi))
    sub_hi[:, f_column] = np.where(
        k == n - 1, f_hi, np.clip(f_lo + width * ((k + 1) / n), f_lo, f_hi)
    )
    d_lo, d_hi = jacobian_column_bounds(net, sub_lo, sub_hi, f_column, mean_value=mean_value)
    g_lo, g_hi = loop_gain_bounds(d_lo, d_hi, s_lo, s_hi)
    return (
        np.minimum.reduceat(d_lo, first, axis=0),
        np.maximum.reduceat(d_hi, first, axis=0),
        np.minimum.reduceat(g_lo, first),
        np.maximum.reduceat(g_hi, first),
    )


def _grid_cells(
    lower: np.ndarray, upper: np.ndarray, split: Sequence[int], cells: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """A regular grid of cells over the box, ``cells[k]`` along column ``split[k]``."""
    # linspace puts the ends on lower and upper exactly; neighbours share their edge.
    edges = [
        np.clip(np.linspace(lower[c], upper[c], n + 1), lower[c], upper[c])
        for c, n in zip(split, cells, strict=True)
    ]
    index = np.stack(
        [axis.ravel() for axis in np.meshgrid(*[np.arange(n) for n in cells], indexing="ij")],
        axis=1,
    )
    cell_lo = np.tile(lower, (len(index), 1))
    cell_hi = np.tile(upper, (len(index), 1))
    for k, column in enumerate(split):
        cell_lo[:, column] = edges[k][index[:, k]]
        cell_hi[:, column] = edges[k][index[:, k] + 1]
    return cell_lo, cell_hi


def _children(
    lo: np.ndarray, hi: np.ndarray, pieces: np.ndarray, move: tuple[int, bool]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two children of every cell under one refinement move, first halves first.

    ``(column, False)`` halves the cells along ``column`` (both halves share the midpoint,
    so they tile the cell); ``(f_column, True)`` keeps the cell and doubles its f pieces
    (the cell then appears twice, identical: it keeps the row layout of the halving moves).
    """
    column, by_pieces = move
    if by_pieces:
        return np.tile(lo, (2, 1)), np.tile(hi, (2, 1)), np.tile(2 * pieces, 2)
    middle = 0.5 * (lo[:, column] + hi[:, column])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[:, column] = middle
    right_lo[:, column] = middle
    return np.concatenate([lo, right_lo]), np.concatenate([left_hi, hi]), np.tile(pieces, 2)


def _probe_abs_gain(
    net: FoldedNetwork,
    lo: np.ndarray,
    hi: np.ndarray,
    f_column: int,
    s: np.ndarray,
    n_probe: int = 17,
) -> np.ndarray:
    """The largest sampled ``|s . d|`` per cell, at its centre and ``n_probe`` f values
    across its f range: a lower bound of the cell's ``sup |g|`` (up to rounding) [-]."""
    fractions = np.linspace(0.0, 1.0, n_probe)
    points = np.repeat(0.5 * (lo + hi), n_probe, axis=0)
    f_values = lo[:, f_column, None] + (hi - lo)[:, f_column, None] * fractions
    points[:, f_column] = np.minimum(f_values, hi[:, f_column, None]).ravel()
    gains = sampled_jacobian(net, points, f_column) @ s
    return np.abs(gains).reshape(len(lo), n_probe).max(axis=1)


def certify_box(
    network: Any,
    lower: Sequence[float] | np.ndarray,
    upper: Sequence[float] | np.ndarray,
    f_column: int,
    s_lo: Sequence[float] | np.ndarray,
    s_hi: Sequence[float] | np.ndarray,
    *,
    split: Sequence[int] | None = None,
    cells: int | Sequence[int] = 8,
    f_pieces: int = 1,
    refine: int = 0,
    max_boxes: int = 200_000,
    mean_value: bool = True,
    input_names: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Certify the loop gain ``g = sum_j s_j d f_n_j / d f`` cell by cell over a box.

    The box is cut into a regular grid of cells along the ``split`` columns; per cell, sound
    bounds of ``d_j = d f_n_j / d f`` (:func:`jacobian_column_bounds`) and of ``g``
    (:func:`loop_gain_bounds`) hold for every input in the cell and every ``s`` in
    ``[s_lo, s_hi]``. A cell is *contractive* when ``max(|g_lo|, |g_hi|) < 1``.

    If a contractive cell spans the box's whole f range (``unique_fixed_point``), then for
    every other input in the cell the loop map ``f -> plant(controller(x, f))`` is a
    contraction in f over that range, so it has at most one fixed point in the range (two
    fixed points would need a secant slope of 1, hence a point with ``|g| >= 1``). That a
    fixed point exists is not claimed. The claim rests on ``[s_lo, s_hi]`` holding for the
    plant over the f_n the controller produces in the cell: the caller's responsibility.

    Parameters
    ----------
    network : FoldedNetwork or NumpyMLP
        The controller, e.g. ``load_controller(path).numpy``.
    lower, upper : array_like
        The box, shape (n_in,) [unit of each input: kW for P_pv, p.u. for f].
    f_column : int
        The frequency input's column. A network's direct term ``f_coeff * x[k]`` must act
        on this column (if any ``f_coeff`` is non-zero).
    s_lo, s_hi : array_like
        Bounds of the plant's sensitivities ``d f / d f_n_j``, shape (N,) [-].
    split : sequence of int, optional
        Columns cut into cells; default every column except ``f_column``.
    cells : int or sequence of int
        Cells along each split column (one number for all, or one per ``split`` entry).
    f_pieces : int
        Each cell's f range is bounded in this many sub-ranges and the cell gets the union
        of their bounds (tighter, same f range).
    refine : int
        Rounds of adaptive refinement. In each, every cell that is not certified is halved
        along one split column, or (f not split) has its f pieces doubled, whichever move
        gives the lower worst bound of its children. A cell whose ``probe_abs_gain`` is
        >= 1 cannot be certified itself, but its parts may be, so it is refined too.
    max_boxes : int
        Refinement stops (with a warning) before the cells times their f pieces would
        exceed this.
    mean_value : bool
        Intersect the term-by-term bound of ``d`` with the mean-value form (see
        :func:`jacobian_column_bounds`): sound either way, tighter on small cells.
    input_names : sequence of str, optional
        Names of the inputs for the columns of the result; default ``x0, x1, ...``.

    Returns
    -------
    pandas.DataFrame
        One row per cell: ``{name}_lo``, ``{name}_hi`` per input; ``d_lo_j``, ``d_hi_j``
        (``j = 1..N``) [-]; ``g_lo``, ``g_hi``, ``g_abs_max = max(|g_lo|, |g_hi|)`` [-];
        ``contractive``; ``spans_f_range``; ``unique_fixed_point`` (contractive and
        spanning the f range); ``probe_abs_gain`` (the largest sampled ``|g|`` at the
        cell's probe points with ``s = (s_lo + s_hi) / 2``: a lower bound of the cell's
        ``sup |g|``) [-]; ``f_pieces``; ``depth`` (refinement rounds that made the cell);
        ``volume_fraction`` (the cell's share of the box, over the columns of non-zero
        width) [-]. Rows are sorted by the cells' lower corners. ``attrs`` hold
        ``input_names``, ``f_column`` (name), ``split`` (names), ``s_lo``, ``s_hi``,
        ``refine_stopped``: None (no refinement), ``"certified"`` (every cell),
        ``"depth"`` (``refine`` rounds done) or ``"max_boxes"``.

    Raises
    ------
    ValueError
        On a bad box, column, ``s`` interval, cell count, or a direct f term on another
        column than ``f_column``.
    """
    net = _as_network(network)
    n_in, n_out = net.n_inputs, net.n_outputs
    lower, upper = _check_box(lower, upper, n_in)
    if lower.ndim != 1:
        raise ValueError(f"certify_box takes one box, shape ({n_in},); got {lower.shape}")
    f_column = _check_column(f_column, n_in, "f_column")
    if np.any(net.f_coeff != 0) and net.f_coeff_column != f_column:
        raise ValueError(
            f"the network adds f_coeff * x[{net.f_coeff_column}] to its outputs, but "
            f"f_column = {f_column}: the direct f term would act on another input"
        )
    s_lo = np.asarray(s_lo, dtype=np.float64)
    s_hi = np.asarray(s_hi, dtype=np.float64)
    if s_lo.shape != (n_out,) or s_hi.shape != (n_out,):
        raise ValueError(f"s_lo and s_hi need shape ({n_out},); got {s_lo.shape}, {s_hi.shape}")
    if not np.all(np.isfinite(s_lo) & np.isfinite(s_hi) & (s_lo <= s_hi)):
        raise ValueError(f"need finite s_lo <= s_hi per DG; got s_lo={s_lo}, s_hi={s_hi}")
    split = [c for c in range(n_in) if c != f_column] if split is None else list(split)
    split = [_check_column(c, n_in, "split column") for c in split]
    if len(set(split)) != len(split):
        raise ValueError(f"split lists a column twice: {split}")
    cells = [cells] * len(split) if np.ndim(cells) == 0 else list(cells)
    if len(cells) != len(split) or any(int(n) != n or n < 1 for n in cells):
        raise ValueError(f"cells must be one positive integer per split column; got {cells}")
    cells = [int(n) for n in cells]
    if int(f_pieces) != f_pieces or f_pieces < 1 or refine < 0 or max_boxes < 1:
        raise ValueError(
            f"need integer f_pieces >= 1, refine >= 0, max_boxes >= 1; got {f_pieces}, "
            f"{refine}, {max_boxes}"
        )
    names = [f"x{k}" for k in range(n_in)] if input_names is None else list(input_names)
    if len(names) != n_in or len(set(names)) != n_in:
        raise ValueError(f"input_names must be {n_in} distinct names; got {names}")

    cell_lo, cell_hi = _grid_cells(lower, upper, split, cells)
    pieces = np.full(len(cell_lo), int(f_pieces))
    depth = np.zeros(len(cell_lo), dtype=int)
    bounds = _cell_bounds(net, cell_lo, cell_hi, f_column, pieces, s_lo, s_hi, mean_value)
    s_mid = 0.5 * (s_lo + s_hi)
    probed = _probe_abs_gain(net, cell_lo, cell_hi, f_column, s_mid)
    # Refinement moves: halve along a split column, or (f not split) double the f pieces.
    moves = [(c, False) for c in split] + ([] if f_column in split else [(f_column, True)])
    stopped: str | None = None

    for _ in range(refine):
        todo = ~(np.maximum(np.abs(bounds[2]), np.abs(bounds[3])) < 1.0)
        if not np.any(todo):
            break
        n_boxes = int(pieces.sum() + pieces[todo].sum())
        if n_boxes > max_boxes:
            stopped = "max_boxes"
            logger.warning(
                "certify_box: refinement stopped, the next round needs %d boxes > max_boxes "
                "= %d; %d cells are left uncertified",
                n_boxes,
                max_boxes,
                int(todo.sum()),
            )
            break
        rows = np.flatnonzero(todo)
        children = [_children(cell_lo[rows], cell_hi[rows], pieces[rows], m) for m in moves]
        child_bounds = [
            _cell_bounds(net, lo, hi, f_column, n, s_lo, s_hi, mean_value) for lo, hi, n in children
        ]
        # Each cell takes the move whose two children have the smaller worst |g| bound.
        worst = np.stack(
            [
                np.maximum(np.abs(b[2]), np.abs(b[3])).reshape(2, rows.size).max(axis=0)
                for b in child_bounds
            ]
        )
        best = worst.argmin(axis=0)
        # Cell k's children sit at k and k + rows; a cell that doubles its f pieces has one
        # child, its second copy is dropped (it would count the cell's volume twice).
        pick = np.tile(best, 2)
        slot = np.arange(pick.size)
        single = np.array([by_pieces for _, by_pieces in moves])[pick] & (slot >= rows.size)
        pick, slot = pick[~single], slot[~single]
        new_lo, new_hi, new_pieces = (
            np.stack([child[i] for child in children])[pick, slot] for i in range(3)
        )
        new_bounds = [np.stack([bound[k] for bound in child_bounds])[pick, slot] for k in range(4)]
        keep = ~todo
        cell_lo = np.concatenate([cell_lo[keep], new_lo])
        cell_hi = np.concatenate([cell_hi[keep], new_hi])
        pieces = np.concatenate([pieces[keep], new_pieces])
        depth = np.concatenate([depth[keep], np.tile(depth[rows] + 1, 2)[slot]])
        bounds = tuple(
            np.concatenate([b[keep], nb]) for b, nb in zip(bounds, new_bounds, strict=True)
        )
        probed = np.concatenate(
            [probed[keep], _probe_abs_gain(net, new_lo, new_hi, f_column, s_mid)]
        )
    if refine and stopped is None:
        certified = np.all(np.maximum(np.abs(bounds[2]), np.abs(bounds[3])) < 1.0)
        stopped = "certified" if certified else "depth"

    d_lo, d_hi, g_lo, g_hi = bounds
    frame = pd.DataFrame(
        {
            **{f"{name}_lo": cell_lo[:, k] for k, name in enumerate(names)},
            **{f"{name}_hi": cell_hi[:, k] for k, name in enumerate(names)},
            **{f"d_lo_{j + 1}": d_lo[:, j] for j in range(n_out)},
            **{f"d_hi_{j + 1}": d_hi[:, j] for j in range(n_out)},
            "g_lo": g_lo,
            "g_hi": g_hi,
        }
    )
    frame["g_abs_max"] = np.maximum(np.abs(g_lo), np.abs(g_hi))
    frame["contractive"] = frame["g_abs_max"] < 1.0
    frame["spans_f_range"] = (cell_lo[:, f_column] == lower[f_column]) & (
        cell_hi[:, f_column] == upper[f_column]
    )
    frame["unique_fixed_point"] = frame["contractive"] & frame["spans_f_range"]
    frame["probe_abs_gain"] = probed
    frame["f_pieces"] = pieces
    frame["depth"] = depth
    frame["volume_fraction"] = _volume_fraction(cell_lo, cell_hi, lower, upper)
    # Rows in box order (refinement appends children at the end).
    frame = frame.sort_values([f"{name}_lo" for name in names], kind="stable")
    frame = frame.reset_index(drop=True)
    frame.attrs.update(
        input_names=names,
        f_column=names[f_column],
        split=[names[c] for c in split],
        s_lo=s_lo.tolist(),
        s_hi=s_hi.tolist(),
        refine_stopped=stopped,
    )
    return frame


def _volume_fraction(
    cell_lo: np.ndarray, cell_hi: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """Each cell's share of the box volume, over the columns of non-zero width [-]."""
    width = upper - lower
    wide = width > 0
    return np.prod((cell_hi[:, wide] - cell_lo[:, wide]) / width[wide], axis=1)


def tighten_with_sensitivity_sum(
    cells: pd.DataFrame, s_sum_lo: float, s_sum_hi: float
) -> pd.DataFrame:
    """Intersect each cell's gain bound with the one that the plant's sensitivities summing
    to ``[s_sum_lo, s_sum_hi]`` give, and recompute the flags.

    With ``s_j >= 0`` and ``sum_j s_j = sigma``, ``g = sum_j s_j d_j`` is a weighted mean of
    the ``d_j`` times ``sigma``: ``sigma min_j d_lo_j <= g <= sigma max_j d_hi_j``. Over
    ``sigma`` in ``[s_sum_lo, s_sum_hi]`` the extremes are at the ends. For droop DGs the
    weights are close to ``(1 / m_p,j) / sum_k (1 / m_p,k)`` and sum to about one (exactly
    one on a lossless network with constant-power loads), so this bound is much tighter
    than the independent intervals of :func:`loop_gain_bounds`; the two are both sound and
    the cell keeps their intersection.

    Raises
    ------
    ValueError
        The cells' own sensitivity bounds allow a negative ``s_j`` (the weighted-mean form
        needs ``s_j >= 0``), or the sum bounds are reversed.
    """
    s_lo = np.asarray(cells.attrs.get("s_lo", []), dtype=float)
    if s_lo.size == 0 or np.any(s_lo < 0):
        raise ValueError(f"the weighted-mean bound needs s_lo >= 0, the cells have {s_lo}")
    if not 0 <= s_sum_lo <= s_sum_hi:
        raise ValueError(f"need 0 <= s_sum_lo <= s_sum_hi, got {s_sum_lo}, {s_sum_hi}")
    n_out = sum(1 for name in cells.columns if name.startswith("d_lo_"))
    d_lo = cells[[f"d_lo_{j}" for j in range(1, n_out + 1)]].to_numpy(float).min(axis=1)
    d_hi = cells[[f"d_hi_{j}" for j in range(1, n_out + 1)]].to_numpy(float).max(axis=1)
    ends_lo = np.minimum(s_sum_lo * d_lo, s_sum_hi * d_lo)
    ends_hi = np.maximum(s_sum_lo * d_hi, s_sum_hi * d_hi)
    # One rounding step of the products, outward.
    ends_lo = np.nextafter(ends_lo, -np.inf)
    ends_hi = np.nextafter(ends_hi, np.inf)
    out = cells.copy()
    out["g_lo"] = np.maximum(cells["g_lo"].to_numpy(float), ends_lo)
    out["g_hi"] = np.minimum(cells["g_hi"].to_numpy(float), ends_hi)
    out["g_abs_max"] = np.maximum(np.abs(out["g_lo"]), np.abs(out["g_hi"]))
    out["contractive"] = out["g_abs_max"] < 1.0
    out["unique_fixed_point"] = out["contractive"] & out["spans_f_range"]
    out.attrs = {**cells.attrs, "s_sum": [float(s_sum_lo), float(s_sum_hi)]}
    return out


def certification_summary(cells: pd.DataFrame) -> dict[str, Any]:
    """Headline numbers of a :func:`certify_box` table.

    Parameters
    ----------
    cells : pandas.DataFrame
        The result of :func:`certify_box`.

    Returns
    -------
    dict
        ``n_cells``; ``n_contractive``; ``fraction_contractive_count`` and
        ``fraction_contractive_volume`` [-]; ``fraction_unique_volume`` (cells that are
        contractive and span the f range) [-]; ``all_contractive``; ``g_lo_min``,
        ``g_hi_max`` and ``worst_abs_gain`` (the largest ``g_abs_max``) [-];
        ``d_lo_min_j`` and ``d_hi_max_j`` per output [-]; ``refine_stopped``.
    """
    volume = cells["volume_fraction"].to_numpy(float)
    contractive = cells["contractive"].to_numpy(bool)
    n_out = sum(1 for name in cells.columns if name.startswith("d_lo_"))
    summary: dict[str, Any] = {
        "n_cells": len(cells),
        "n_contractive": int(contractive.sum()),
        "fraction_contractive_count": float(contractive.mean()),
        "fraction_contractive_volume": float(volume[contractive].sum() / volume.sum()),
        "fraction_unique_volume": float(
            volume[cells["unique_fixed_point"].to_numpy(bool)].sum() / volume.sum()
        ),
        "all_contractive": bool(contractive.all()),
        "g_lo_min": float(cells["g_lo"].min()),
        "g_hi_max": float(cells["g_hi"].max()),
        "worst_abs_gain": float(cells["g_abs_max"].max()),
    }
    for j in range(1, n_out + 1):
        summary[f"d_lo_min_{j}"] = float(cells[f"d_lo_{j}"].min())
        summary[f"d_hi_max_{j}"] = float(cells[f"d_hi_{j}"].max())
    summary["refine_stopped"] = cells.attrs.get("refine_stopped")
    return summary


def sampled_cell_gains(
    network: Any,
    cells: pd.DataFrame,
    s: Sequence[float] | np.ndarray,
    *,
    points_per_axis: int = 3,
) -> pd.DataFrame:
    """Sampled Jacobians and loop gains on a grid inside every cell, against its bounds.

    Every cell gets a regular grid of ``points_per_axis`` points along each input of
    non-zero width, corners included. A check of the certificate, not part of it.

    Parameters
    ----------
    network : FoldedNetwork or NumpyMLP
        The network that :func:`certify_box` certified.
    cells : pandas.DataFrame
        The result of :func:`certify_box` (its ``attrs`` name the inputs and f).
    s : array_like
        One plant sensitivity vector, shape (N,) [-], inside the certified ``[s_lo, s_hi]``.
    points_per_axis : int
        Grid points along each input of the cell (>= 2 includes the corners).

    Returns
    -------
    pandas.DataFrame
        Per cell (same row order): ``d_min_j``, ``d_max_j`` (sampled ``d f_n_j / d f``),
        ``g_min``, ``g_max`` (sampled ``g = s . d``), ``g_abs_max_sampled`` [-], and
        ``inside``: every sample within the cell's certified ``d`` and ``g`` bounds.
    """
    names = cells.attrs["input_names"]
    f_column = names.index(cells.attrs["f_column"])
    s = np.asarray(s, dtype=np.float64)
    n_out = s.size
    s_lo, s_hi = np.asarray(cells.attrs["s_lo"]), np.asarray(cells.attrs["s_hi"])
    if s.shape != s_lo.shape or not np.all((s >= s_lo) & (s <= s_hi)):
        raise ValueError(f"s = {s} is not inside the certified [s_lo, s_hi] = [{s_lo}, {s_hi}]")
    lo = cells[[f"{name}_lo" for name in names]].to_numpy(float)
    hi = cells[[f"{name}_hi" for name in names]].to_numpy(float)
    fractions = np.linspace(0.0, 1.0, points_per_axis)
    grid = np.stack(
        [a.ravel() for a in np.meshgrid(*[fractions] * len(names), indexing="ij")], axis=1
    )
    grid = np.unique(grid, axis=0)
    # (cells, points, inputs): the grid mapped into every cell; exact corners at 0 and 1.
    points = np.where(grid == 1.0, hi[:, None, :], lo[:, None, :] + grid * (hi - lo)[:, None, :])
    jacobian = sampled_jacobian(network, points.reshape(-1, len(names)), f_column)
    jacobian = jacobian.reshape(len(cells), len(grid), n_out)
    gain = jacobian @ s
    d_lo = cells[[f"d_lo_{j}" for j in range(1, n_out + 1)]].to_numpy(float)
    d_hi = cells[[f"d_hi_{j}" for j in range(1, n_out + 1)]].to_numpy(float)
    inside = (
        np.all((jacobian >= d_lo[:, None, :]) & (jacobian <= d_hi[:, None, :]), axis=(1, 2))
        & np.all(gain >= cells["g_lo"].to_numpy(float)[:, None], axis=1)
        & np.all(gain <= cells["g_hi"].to_numpy(float)[:, None], axis=1)
    )
    frame = pd.DataFrame(
        {
            **{f"d_min_{j + 1}": jacobian[:, :, j].min(axis=1) for j in range(n_out)},
            **{f"d_max_{j + 1}": jacobian[:, :, j].max(axis=1) for j in range(n_out)},
            "g_min": gain.min(axis=1),
            "g_max": gain.max(axis=1),
        }
    )
    frame["g_abs_max_sampled"] = np.abs(gain).max(axis=1)
    frame["inside"] = inside
    return frame


# --- a controller of the pipeline, end to end ------------------------------------------------


@dataclass(frozen=True)
class PlantSensitivity:
    """Measured bounds of the plant's sensitivities ``s_j = d f / d f_n_j`` [-].

    Attributes
    ----------
    s_lo, s_hi : numpy.ndarray
        Per DG, the smallest and largest measured value, widened by a tenth of their spread
        (at least 1e-4).
    s_sum : tuple of float
        The same for ``sum_j s_j``.
    mean : numpy.ndarray
        The mean per DG (the weights of the sampled gain).
    sum_mean : float
        The mean of ``sum_j s_j``.
    points : int
        Operating points measured.
    """

    s_lo: np.ndarray
    s_hi: np.ndarray
    s_sum: tuple[float, float]
    mean: np.ndarray
    sum_mean: float
    points: int

    @classmethod
    def measure(cls, microgrid: Any, rows: pd.DataFrame, fd_step_pu: float) -> PlantSensitivity:
        """Central differences of the exact droop power flow at each row's label.

        A measured bound, not a certified one: the certificate's claim rests on it holding
        over the box (docs/model/learned_controller.md).
        """
        from nnems.learning.physics import served_load_scale

        n_dg = microgrid.n_dg
        labels = rows[[f"f_n_{i}" for i in range(1, n_dg + 1)]].to_numpy(float)
        sens = np.empty((len(rows), n_dg))
        for k, scale in enumerate(served_load_scale(rows)):
            base = microgrid.solve(labels[k], load_scale=float(scale))
            for j in range(n_dg):
                step = np.zeros(n_dg)
                step[j] = fd_step_pu
                up = microgrid.solve(labels[k] + step, load_scale=float(scale), x0=base).f
                down = microgrid.solve(labels[k] - step, load_scale=float(scale), x0=base).f
                sens[k, j] = (up - down) / (2.0 * fd_step_pu)
        margin = np.maximum(0.1 * (sens.max(axis=0) - sens.min(axis=0)), 1e-4)
        total = sens.sum(axis=1)
        total_margin = max(0.1 * float(np.ptp(total)), 1e-4)
        return cls(
            s_lo=sens.min(axis=0) - margin,
            s_hi=sens.max(axis=0) + margin,
            s_sum=(float(total.min()) - total_margin, float(total.max()) + total_margin),
            mean=sens.mean(axis=0),
            sum_mean=float(total.mean()),
            points=len(rows),
        )


def controller_box(
    month: pd.DataFrame,
    *,
    n_dg: int,
    f_band: tuple[float, float],
    soc_deviation_pp: float,
    load_kw: tuple[float, float],
) -> dict[str, tuple[float, float]]:
    """The input box of every vocabulary input: ``P_pv_i`` from 0 to the month's largest
    available PV of DG i [kW], ``f`` over the band [p.u.], ``SoC_dev_i`` over every deviation
    the SoC-deviation envelope can draw [pp], ``P_load`` over ``load_kw`` [kW]. A controller
    with an ``fn_lower`` input adds its band rule's range (:func:`band_box`).

    The envelope draws ``u_i`` in ``[-D, D]`` and subtracts their mean, so one DG's deviation
    reaches ``2 (N - 1) / N D`` (one DG at ``+D``, the others at ``-D``): the box covers that,
    not only ``+-D`` (``D`` = ``soc_deviation_pp``).
    """
    reach = 2.0 * (n_dg - 1) / n_dg * soc_deviation_pp
    return {
        **{f"P_pv_{i}": (0.0, float(month[f"P_pv_avail_{i}"].max())) for i in range(1, n_dg + 1)},
        "f": (float(f_band[0]), float(f_band[1])),
        **{f"SoC_dev_{i}": (-reach, reach) for i in range(1, n_dg + 1)},
        "P_load": (float(load_kw[0]), float(load_kw[1])),
    }


def band_box(
    box: Mapping[str, tuple[float, float]], band: Mapping[str, Any] | None
) -> dict[str, tuple[float, float]]:
    """``box`` with ``fn_lower`` over the range of the band rule ``band`` (an exported
    model's, :func:`nnems.learning.formulations.band_rule`); unchanged without a rule."""
    if band is None:
        return dict(box)
    return {**box, "fn_lower": (float(band["low_pu"]), float(band["high_pu"]))}


def certify_controller(
    network: Any,
    input_names: Sequence[str],
    box: Mapping[str, tuple[float, float]],
    plant: PlantSensitivity,
    *,
    samples: int = 20000,
    seed: int = 0,
) -> tuple[dict[str, Any], pd.DataFrame | None]:
    """The certificate of one exported controller over its box, and its cells.

    The box is cut along every input but ``f`` (8 cells per P_pv column for the paper's
    inputs; 4 per P_pv and 3 per other column for larger ones), each cell's f range in 8
    pieces, refined 3 rounds; the gain bound is intersected with the sensitivity-sum bound
    (:func:`tighten_with_sensitivity_sum`). Beside it, the gain sampled at ``samples``
    random points of the box with the mean sensitivities. A controller without an ``f``
    input has ``d f_n / d f = 0`` over the whole box and no cells.

    Returns
    -------
    entry : dict
        ``inputs``, ``box``, the plant bounds, ``gain_abs_bound`` (the sound bound of ``|g|``
        over the box), ``gain_upper_max`` and ``gain_lower_min`` (of ``g`` itself),
        ``contractive_share`` and ``unique_share`` (by volume), ``cells``, ``d_bounds`` and
        ``sampled_gain`` (``points``, ``max`` of ``|g|``, ``share_above_1``), or a ``note``.
    cells : pandas.DataFrame or None
    """
    names = list(input_names)
    lower = np.array([box[n][0] for n in names])
    upper = np.array([box[n][1] for n in names])
    entry: dict[str, Any] = {
        "inputs": names,
        "box": {n: list(box[n]) for n in names},
        "s_lo": plant.s_lo.tolist(),
        "s_hi": plant.s_hi.tolist(),
        "s_sum": list(plant.s_sum),
        "plant_bound": f"measured at {plant.points} envelope labels, widened (not certified)",
    }
    if "f" not in names:
        entry.update(
            gain_abs_bound=0.0,
            gain_upper_max=0.0,
            gain_lower_min=0.0,
            contractive_share=1.0,
            unique_share=1.0,
            note="no f input: d f_n / d f = 0 over the whole box",
        )
        return entry, None
    f_column = names.index("f")
    split = [k for k, n in enumerate(names) if n != "f"]
    per_column = [
        (8 if len(split) <= 4 else 4) if n.startswith("P_pv") else 3 for n in names if n != "f"
    ]
    cells = certify_box(
        network, lower, upper, f_column, plant.s_lo, plant.s_hi,
        split=split, cells=per_column, f_pieces=8, refine=3, max_boxes=300_000,
        input_names=names,
    )  # fmt: skip
    cells = tighten_with_sensitivity_sum(cells, *plant.s_sum)
    summary = certification_summary(cells)
    points = lower + (upper - lower) * np.random.default_rng(seed).random((samples, len(names)))
    weights = plant.mean / plant.mean.sum() * plant.sum_mean
    sampled = sampled_jacobian(network, points, f_column) @ weights
    n_out = sum(1 for c in cells.columns if c.startswith("d_lo_"))
    entry.update(
        gain_abs_bound=summary["worst_abs_gain"],
        gain_upper_max=summary["g_hi_max"],
        gain_lower_min=summary["g_lo_min"],
        contractive_share=summary["fraction_contractive_volume"],
        unique_share=summary["fraction_unique_volume"],
        cells=summary["n_cells"],
        d_bounds={
            j: [summary[f"d_lo_min_{j}"], summary[f"d_hi_max_{j}"]] for j in range(1, n_out + 1)
        },
        sampled_gain={
            "points": int(len(points)),
            "max": float(np.abs(sampled).max()),
            "share_above_1": float(np.mean(np.abs(sampled) >= 1.0)),
        },
    )
    return entry, cells
