"""Export a trained controller (TorchScript), load it back as a numpy callable, model card.

The exported file holds the weights and the mapminmax buffers, so a loaded controller
takes its raw inputs (the paper's ``P_pv_1..N [kW], f [p.u.]``, or the names of its
formulation, :mod:`nnems.learning.formulations`) and returns raw ``f_n_1..N`` [p.u.], with
no pre- or post-processing outside it. The file also carries its interface, the input and
output names in order, as the extra file ``interface.json``; a file without one is the
paper's interface. Beside them it carries the module folded into one numpy network
(:mod:`nnems.learning.folded_mlp`) with the digest of the archive's tensors, so that loading
a controller for the numpy backend reads the archive as a zip file and does not import torch
(about 2 s of a simulation job's start here). A file without that entry (an older export, or
one saved by other code) is folded from its weights through torch, with the same result; so
is a file whose tensors no longer match the digest (its weights changed after the export),
with a warning.
"""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from nnems.learning.folded_mlp import (
    FOLDED_FILE,
    NumpyMLP,
    read_archive_entry,
    tensor_data_digest,
)

if TYPE_CHECKING:
    import torch

    from nnems.learning.models import DecentralisedEMS, ScaledMLP

__all__ = [
    "FOLDED_FILE",
    "INTERFACE_FILE",
    "Controller",
    "export_torchscript",
    "load_controller",
    "paper_interface",
    "write_model_card",
]


INTERFACE_FILE = "interface.json"

logger = logging.getLogger(__name__)


def paper_interface(n_dg: int) -> dict[str, list[str]]:
    """The paper's interface for ``n_dg`` DGs: ``P_pv_1..N, f -> f_n_1..N``."""
    return {
        "inputs": [f"P_pv_{i}" for i in range(1, n_dg + 1)] + ["f"],
        "outputs": [f"f_n_{i}" for i in range(1, n_dg + 1)],
    }


def export_torchscript(
    module: ScaledMLP | DecentralisedEMS,
    path: str | Path,
    *,
    inputs: Sequence[str] | None = None,
    outputs: Sequence[str] | None = None,
    band: Mapping[str, Any] | None = None,
) -> Path:
    """Script a controller module and save it, with its interface.

    Parameters
    ----------
    module : ScaledMLP or DecentralisedEMS
    path : str or pathlib.Path
        Output file (conventionally ``.pt``); parent folders are created.
    inputs, outputs : sequence of str, optional
        The input and output names in the module's order; default the paper's.
    band : mapping, optional
        The f_n band rule (:func:`nnems.learning.formulations.band_rule`) a controller with
        an ``fn_lower`` input needs to compute it from the load it measures; stored in the
        interface as ``"band"``.

    Raises
    ------
    ValueError
        The names do not match the module's input or output count, or an ``fn_lower`` input
        comes without its band rule.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    interface = paper_interface(int(module.n_outputs))
    if inputs is not None:
        interface["inputs"] = list(inputs)
    if outputs is not None:
        interface["outputs"] = list(outputs)
    if len(interface["inputs"]) != module.n_inputs or len(interface["outputs"]) != (
        module.n_outputs
    ):
        raise ValueError(
            f"interface {interface} does not fit a module of {module.n_inputs} inputs and "
            f"{module.n_outputs} outputs"
        )
    if "fn_lower" in interface["inputs"]:
        if band is None:
            raise ValueError("a controller with an fn_lower input needs its band rule (band=)")
        _check_band_rule(band)
        interface["band"] = dict(band)
    import torch

    module.eval()
    extra = {INTERFACE_FILE: json.dumps(interface)}
    folded = NumpyMLP.from_module(module)
    with warnings.catch_warnings():
        # torch 2.x deprecates TorchScript in favour of torch.export, but scripting still
        # works and gives a file that plain torch.jit.load reads without our package.
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(module)
        # Saved twice: the folded network records the digest of the tensors as saved.
        torch.jit.save(scripted, str(path), _extra_files=extra)
        folded.tensor_digest = tensor_data_digest(path)
        extra[FOLDED_FILE] = folded.to_npz_bytes()
        torch.jit.save(scripted, str(path), _extra_files=extra)
    if tensor_data_digest(path) != folded.tensor_digest:
        raise RuntimeError(f"{path}: the tensors differ between two saves of one module")
    return path


def _check_band_rule(band: Mapping[str, Any]) -> None:
    """Refuse a band rule without every key the loop needs (formulations.BAND_RULE_KEYS)."""
    from nnems.learning.formulations import BAND_RULE_KEYS

    missing = [key for key in BAND_RULE_KEYS if key not in band]
    if missing:
        raise ValueError(f"band rule {dict(band)} lacks {missing}")


class Controller:
    """A loaded controller: numpy in, numpy out, float64.

    Parameters
    ----------
    network : NumpyMLP
        The folded network (a few microseconds per single decision, where torch's per-call
        overhead dominates).
    backend : {"numpy", "torchscript"}
        ``"numpy"`` runs ``network``; ``"torchscript"`` calls ``scripted``.
    interface : mapping, optional
        The input and output names (and an ``fn_lower`` input's band rule); default the
        paper's.
    scripted : torch.jit.ScriptModule, optional
        The loaded TorchScript module; required by the ``"torchscript"`` backend.
    """

    def __init__(
        self,
        network: NumpyMLP,
        backend: Literal["numpy", "torchscript"] = "numpy",
        interface: Mapping[str, Any] | None = None,
        scripted: torch.jit.ScriptModule | None = None,
    ) -> None:
        if backend not in ("numpy", "torchscript"):
            raise ValueError(f"backend must be 'numpy' or 'torchscript', got {backend!r}")
        if backend == "torchscript" and scripted is None:
            raise ValueError("the torchscript backend needs the scripted module")
        self.scripted = scripted
        self.backend = backend
        self.numpy = network
        self.n_inputs = self.numpy.n_inputs
        interface = interface or paper_interface(self.numpy.n_outputs)
        #: Input and output names in order (:mod:`nnems.learning.formulations`).
        self.input_names: list[str] = list(interface["inputs"])
        self.output_names: list[str] = list(interface["outputs"])
        if len(self.input_names) != self.n_inputs or len(self.output_names) != (
            self.numpy.n_outputs
        ):
            raise ValueError(
                f"interface {dict(interface)} does not fit a network of {self.n_inputs} inputs "
                f"and {self.numpy.n_outputs} outputs"
            )
        #: The f_n band rule of an ``fn_lower`` input (formulations.band_rule), else None.
        self.band: dict[str, Any] | None = interface.get("band")
        if "fn_lower" in self.input_names and self.band is None:
            raise ValueError(
                "the controller has an fn_lower input but its interface carries no band rule"
            )
        if self.band is not None:
            _check_band_rule(self.band)
        #: The decentralised structure: which inputs each DG's network sees (None: central).
        self.local_index: list[list[int]] | None = self.numpy.local_index

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``f_n`` [p.u.]: (N+1,) -> (N,) or (n, N+1) -> (n, N)."""
        if self.backend == "numpy":
            return self.numpy(x)
        import torch

        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        with torch.no_grad():
            out = self.scripted(torch.from_numpy(np.atleast_2d(x))).numpy()
        return out[0] if single else out


def load_controller(
    path: str | Path, backend: Literal["numpy", "torchscript"] = "numpy"
) -> Controller:
    """Load an exported controller as a numpy callable.

    With the numpy backend the folded network the file carries is read without torch; a
    file without one, or whose tensors do not match the digest the folded network records,
    is loaded and folded through torch.

    Parameters
    ----------
    path : str or pathlib.Path
        A file written by :func:`export_torchscript`.
    backend : {"numpy", "torchscript"}
        See :class:`Controller`.

    Returns
    -------
    Controller
        ``controller(x)`` with ``x`` of shape (N+1,) or (n, N+1): ``P_pv_1..N`` [kW],
        then ``f`` [p.u.]; returns ``f_n`` [p.u.] of shape (N,) or (n, N).

    Raises
    ------
    ValueError
        The file is not a TorchScript archive, its folded network is malformed, or its
        interface does not fit the network; the message names the file.
    """
    # read_archive_entry names the file in its own errors.
    folded = read_archive_entry(path, FOLDED_FILE) if backend == "numpy" else None
    raw_interface = read_archive_entry(path, INTERFACE_FILE) if folded is not None else None
    try:
        if folded is not None:
            network = NumpyMLP.from_npz_bytes(folded)
            if network.tensor_digest == tensor_data_digest(path):
                interface = json.loads(raw_interface) if raw_interface else None
                return Controller(network, backend, interface)
            logger.warning(
                "%s: its folded network was made for other weights (the tensors changed after "
                "the export); folding the file's own weights through torch instead",
                path,
            )
        scripted, interface = _load_scripted(path)
        return Controller(NumpyMLP.from_module(scripted), backend, interface, scripted)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error


def _load_scripted(path: str | Path) -> tuple[torch.jit.ScriptModule, dict[str, Any] | None]:
    """The TorchScript module of ``path`` and its interface (None: the paper's)."""
    import torch

    extra = {INTERFACE_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # as in export_torchscript
        scripted = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    scripted.eval()
    return scripted, json.loads(extra[INTERFACE_FILE]) if extra[INTERFACE_FILE] else None


def _markdown_table(table: pd.DataFrame) -> str:
    def cell(value: Any) -> str:
        if isinstance(value, float | np.floating):
            return f"{value:.4g}"
        return str(value)

    header = "| " + " | ".join(map(str, table.columns)) + " |"
    rule = "|" + "|".join("---" for _ in table.columns) + "|"
    rows = ["| " + " | ".join(cell(v) for v in row) + " |" for row in table.itertuples(False)]
    return "\n".join([header, rule, *rows])


def write_model_card(
    path: str | Path,
    *,
    inputs: Sequence[tuple[str, str]] | None = None,
    outputs: Sequence[tuple[str, str]] | None = None,
    metrics: pd.DataFrame | None = None,
    title: str = "NN-EMS controller",
    **facts: Any,
) -> Path:
    """Write a Markdown model card.

    Parameters
    ----------
    path : str or pathlib.Path
        Output ``.md`` file.
    inputs, outputs : sequence of (name, unit), optional
        In the controller's order. Default: ``P_pv_1..3`` [kW], ``f`` [p.u.] and
        ``f_n_1..3`` [p.u.].
    metrics : pandas.DataFrame, optional
        A metrics table (as from :func:`nnems.learning.metrics.evaluate_trained`).
    title : str
    **facts
        Anything else, listed in order under "Training", e.g. ``data``, ``rows``, ``K``,
        ``split``, ``seed``, ``hidden``, ``optimiser``, ``kind``, ``target``.

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    inputs = inputs or [("P_pv_1", "kW"), ("P_pv_2", "kW"), ("P_pv_3", "kW"), ("f", "p.u.")]
    outputs = outputs or [("f_n_1", "p.u."), ("f_n_2", "p.u."), ("f_n_3", "p.u.")]
    lines = [
        f"# {title}",
        "",
        "## Interface",
        "",
        "Raw physical values in, raw values out; the scaling is inside the model.",
        "",
        "Inputs, in order:",
        "",
    ]
    lines += [f"{k}. `{name}` [{unit}]" for k, (name, unit) in enumerate(inputs, start=1)]
    lines += ["", "Outputs, in order:", ""]
    lines += [f"{k}. `{name}` [{unit}]" for k, (name, unit) in enumerate(outputs, start=1)]
    if facts:
        lines += ["", "## Training", ""]
        lines += [f"- **{key}**: {_fact(value)}" for key, value in facts.items()]
    if metrics is not None:
        lines += [
            "",
            "## Metrics",
            "",
            "MSE [p.u.^2], RMSE [mHz] (RMSE in p.u. x 50 Hz x 1000), R (Pearson) [-], "
            "largest absolute error [p.u.].",
            "",
            _markdown_table(metrics),
        ]
    path.write_text("\n".join(lines) + "\n")
    return path


def _fact(value: Any) -> str:
    if isinstance(value, Mapping):
        return ", ".join(f"{k}={v}" for k, v in value.items())
    if isinstance(value, list | tuple):
        return ", ".join(map(str, value))
    return str(value)
