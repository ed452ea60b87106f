"""A trained controller as one folded two-layer network in plain numpy, without torch.

The closed loop evaluates a network several times per step and a 40 s case or a month
thousands of times; torch's per-call overhead would dominate those single decisions, and
loading a controller through torch takes about 3 s of a simulation job's start here, against
1 s without (``benchmarks/bench_controller_load.py``). So the exported file carries the folded
network too (:data:`FOLDED_FILE`, an ``.npz`` inside the TorchScript archive, written at export
from the same module), and a job that only runs the controller reads it
(:func:`read_archive_entry`, :func:`nnems.learning.export.load_controller`) and never imports
torch. The entry records the digest of the archive's tensors (:func:`tensor_data_digest`), so
a file whose weights were changed after the export is not read through a folded network that
no longer matches them.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the folding is duck-typed; torch is imported only by the caller's module
    import torch

    from nnems.learning.models import DecentralisedEMS, ScaledMLP

__all__ = ["FOLDED_FILE", "NumpyMLP", "read_archive_entry", "tensor_data_digest"]

#: The folded network's entry among a TorchScript file's extra files.
FOLDED_FILE = "folded_network.npz"


class NumpyMLP:
    """A trained controller as one folded two-layer network in numpy (float64).

    ``f_n = W2 tanh(W1 x + b1) + b2 + c * f + d * x[q]``, with the mapminmax scaling folded
    into the weights and biases, ``c_i = 1`` for outputs learned as power set-points (their
    ``m_p / S_base`` folded into ``W2``, ``b2``) and 0 otherwise, and ``d_i = m_p,i /
    S_base`` on DG i's ``P_pv_i`` (position ``q_i``) for outputs learned as battery shares
    (``f_ref`` folded into ``b2``), absent otherwise. A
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
    feed_index, feed_coeff : numpy.ndarray, optional
        Per output, the input fed forward and its coefficient, shape (N,) each [-, p.u./kW]
        (both or neither; None: no output feeds an input forward).
    local_index : list of list of int, optional
        A decentralised network's structure: the inputs each DG's network sees, by position
        (None: a central network).
    tensor_digest : str, optional
        :func:`tensor_data_digest` of the TorchScript file it was folded for (None: not
        recorded).
    """

    def __init__(
        self,
        w1: np.ndarray,
        b1: np.ndarray,
        w2: np.ndarray,
        b2: np.ndarray,
        f_coeff: np.ndarray,
        local_index: list[list[int]] | None = None,
        tensor_digest: str | None = None,
        feed_index: np.ndarray | None = None,
        feed_coeff: np.ndarray | None = None,
    ) -> None:
        self.w1, self.b1, self.w2, self.b2 = w1, b1, w2, b2
        self.f_coeff = f_coeff
        self.local_index = local_index
        self.tensor_digest = tensor_digest
        self.n_inputs = w1.shape[1]
        self.n_outputs = w2.shape[0]
        if (feed_index is None) != (feed_coeff is None):
            raise ValueError("feed_index and feed_coeff go together")
        if feed_index is not None:
            feed_index = np.asarray(feed_index, dtype=np.int64)
            feed_coeff = np.asarray(feed_coeff, dtype=np.float64)
            if feed_index.shape != (self.n_outputs,) or feed_coeff.shape != (self.n_outputs,):
                raise ValueError(
                    f"feed_index {feed_index.shape} and feed_coeff {feed_coeff.shape} must "
                    f"have one entry per output ({self.n_outputs})"
                )
            if np.any((feed_index < 0) | (feed_index >= self.n_inputs)):
                raise ValueError(
                    f"feed_index {feed_index.tolist()} names inputs outside 0..{self.n_inputs - 1}"
                )
        self.feed_index, self.feed_coeff = feed_index, feed_coeff
        # Skip the f term when no output needs it (the "f_n" target).
        self._uses_f = bool(np.any(f_coeff != 0))
        self._feeds = feed_index is not None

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
        feed = None
        if net.power_setpoint:  # f_n = f + m_p / S_base * y, one slope per output
            scale = arr(net.m_p_out) / float(net.s_base_kva)
            w2_raw, b2_raw = scale[:, None] * w2_raw, scale * b2_raw
            coeff = np.ones(w2.shape[0])
        elif getattr(net, "battery_share", False):
            # f_n = f_ref + m_p / S_base * (P_pv + y): output i feeds input i forward.
            scale = arr(net.m_p_out) / float(net.s_base_kva)
            w2_raw, b2_raw = scale[:, None] * w2_raw, scale * b2_raw + float(net.f_ref)
            feed = scale
        return w1_raw, b1_raw, w2_raw, b2_raw, coeff, feed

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
            coeff = np.concatenate([p[4] for p in parts])
            feeds = [p[5] is not None for p in parts]
            if any(feeds) and not all(feeds):
                raise ValueError("the DGs' networks mix battery-share and other targets")
            feed_index = feed_coeff = None
            if all(feeds):  # each DG's net feeds its first local input (its P_pv_i) forward
                feed_index = np.array([row[0] for row in local], dtype=np.int64)
                feed_coeff = np.concatenate([p[5] for p in parts])
            return cls(
                w1, b1, w2, b2, coeff, local_index=local.tolist(),
                feed_index=feed_index, feed_coeff=feed_coeff,
            )  # fmt: skip
        if hasattr(module, "hidden") and hasattr(module, "in_gain"):
            w1, b1, w2, b2, coeff, feed = cls._fold(module)
            feed_index = None if feed is None else np.arange(w2.shape[0], dtype=np.int64)
            return cls(w1, b1, w2, b2, coeff, feed_index=feed_index, feed_coeff=feed)
        raise TypeError(f"expected ScaledMLP or DecentralisedEMS, got {type(module).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``f_n`` [p.u.] from raw inputs, shape (n, N+1) -> (n, N) or (N+1,) -> (N,)."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            return self.single(x)
        y = np.tanh(x @ self.w1.T + self.b1) @ self.w2.T + self.b2
        if self._feeds:
            y = y + self.feed_coeff * x[:, self.feed_index]
        return y + self.f_coeff * x[:, -1:] if self._uses_f else y

    def single(self, x: np.ndarray) -> np.ndarray:
        """One decision: ``(N+1,)`` float64 raw inputs -> ``(N,)`` f_n [p.u.].

        No conversion or reshaping, for the few microseconds a controller spends per
        decision.
        """
        y = self.w2 @ np.tanh(self.w1 @ x + self.b1) + self.b2
        if self._feeds:
            y = y + self.feed_coeff * x[self.feed_index]
        return y + self.f_coeff * x[-1] if self._uses_f else y

    def to_npz_bytes(self) -> bytes:
        """The folded arrays as an uncompressed ``.npz`` (float64 and int64, exact)."""
        arrays = {"w1": self.w1, "b1": self.b1, "w2": self.w2, "b2": self.b2}
        arrays["f_coeff"] = self.f_coeff
        if self.local_index is not None:
            arrays["local_index"] = np.asarray(self.local_index, dtype=np.int64)
        if self._feeds:
            arrays["feed_index"], arrays["feed_coeff"] = self.feed_index, self.feed_coeff
        if self.tensor_digest is not None:
            arrays["tensor_digest"] = np.asarray(self.tensor_digest)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_npz_bytes(cls, data: bytes) -> NumpyMLP:
        """The network :meth:`to_npz_bytes` wrote.

        Raises
        ------
        ValueError
            An array is missing or the shapes do not make one network.
        """
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            missing = [k for k in ("w1", "b1", "w2", "b2", "f_coeff") if k not in arrays]
            if missing:
                raise ValueError(f"the folded network lacks {missing}")
            w1, b1, w2, b2 = (
                np.asarray(arrays[k], dtype=np.float64) for k in ("w1", "b1", "w2", "b2")
            )
            f_coeff = np.asarray(arrays["f_coeff"], dtype=np.float64)
            local = arrays["local_index"].tolist() if "local_index" in arrays else None
            digest = str(arrays["tensor_digest"]) if "tensor_digest" in arrays else None
            feed_index = arrays["feed_index"] if "feed_index" in arrays else None
            feed_coeff = arrays["feed_coeff"] if "feed_coeff" in arrays else None
        hidden, n_outputs = w1.shape[0], w2.shape[0]
        if b1.shape != (hidden,) or w2.shape != (n_outputs, hidden) or b2.shape != (n_outputs,):
            raise ValueError(
                f"the folded network's shapes do not fit: w1 {w1.shape}, b1 {b1.shape}, "
                f"w2 {w2.shape}, b2 {b2.shape}"
            )
        if f_coeff.shape != (n_outputs,):
            raise ValueError(f"f_coeff has shape {f_coeff.shape}, expected ({n_outputs},)")
        if local is not None and len(local) != n_outputs:
            raise ValueError(f"local_index has {len(local)} DGs for {n_outputs} outputs")
        n_inputs = w1.shape[1]
        if local is not None and not all(0 <= i < n_inputs for row in local for i in row):
            # A position outside the input vector would fail only when the controller first
            # runs, with numpy's IndexError instead of a message naming the entry.
            raise ValueError(f"local_index {local} names inputs outside 0..{n_inputs - 1}")
        return cls(
            w1, b1, w2, b2, f_coeff, local_index=local, tensor_digest=digest,
            feed_index=feed_index, feed_coeff=feed_coeff,
        )  # fmt: skip


def read_archive_entry(path: str | Path, name: str) -> bytes | None:
    """An extra file of a TorchScript archive, read as the zip file it is, without torch.

    ``torch.jit.save(..., _extra_files={name: ...})`` stores it as ``<folder>/extra/<name>``,
    the folder named after the file it was first saved as. None if the archive has none.

    Raises
    ------
    ValueError
        The file is not a zip archive (not a TorchScript file), or has the entry twice.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            entries = [e for e in archive.namelist() if e.endswith(f"/extra/{name}")]
            if len(entries) > 1:
                raise ValueError(f"{path}: the archive has {len(entries)} entries {name}")
            return archive.read(entries[0]) if entries else None
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path} is not a TorchScript archive (not a zip file)") from error


# The entries that hold a TorchScript module's tensors and how they map onto it:
# <folder>/data.pkl and <folder>/data/<n>. The random <folder>/.data/serialization_id and
# the folder's name (the file's first name) are left out, so the digest is the weights'.
_TENSOR_ENTRY = re.compile(r"[^/]+/(data\.pkl|data/\d+)")


def tensor_data_digest(path: str | Path) -> str:
    """SHA-256 over a TorchScript archive's tensor entries (names and bytes, sorted by name).

    Raises
    ------
    ValueError
        The file is not a zip archive, or holds no tensor entry.
    """
    digest = hashlib.sha256()
    try:
        with zipfile.ZipFile(path) as archive:
            entries = sorted(
                (match.group(1), name)
                for name in archive.namelist()
                if (match := _TENSOR_ENTRY.fullmatch(name))
            )
            if not entries:
                raise ValueError(f"{path}: the archive holds no tensor data")
            for short, name in entries:
                digest.update(short.encode() + b"\0" + archive.read(name) + b"\0")
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path} is not a TorchScript archive (not a zip file)") from error
    return digest.hexdigest()
