"""The compiled step OPF kept on disk, keyed by everything its compilation reads.

Compiling the step problem (:class:`nnems.opf.step.StepOpf`) needs cvxpy, whose import and
compilation are about half a second of an OPF job's start, while the result, the LP's map from
the parameters to HiGHS's data (:class:`nnems.opf.highs_model.StepModel`), is the same for
every job of a scenario. The first job that needs a model compiles it and writes it here;
the next ones read it and do not import cvxpy.

A model is found by a key, the SHA-256 of every input the compilation can read:

- the versions of cvxpy, numpy and scipy;
- the source of every module of ``nnems.opf`` and ``nnems.grid`` (the formulation and the
  microgrid's description; an edit anywhere there compiles anew);
- the microgrid (network, droop, batteries, ratings, load and power-flow models) and the OPF
  settings, every field, in a canonical form that refuses a type it does not know rather than
  leave it out;
- the constraint families.

A stale model can therefore only be found by a key collision. A file that cannot be read as
a model, or that records another key, is reported in the log and compiled again; a folder
that cannot be written is reported once and the model is compiled in memory, as without the
cache.

The folder is ``$NNEMS_CACHE_DIR/step_opf`` or, without that variable,
``$XDG_CACHE_HOME/nnems/step_opf`` (``~/.cache/nnems/step_opf``). Removing it is always safe.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import logging
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from nnems.opf.highs_model import StepModel, StepModelFileError

__all__ = ["cache_folder", "compiled_step_model", "step_model_key"]

logger = logging.getLogger(__name__)

#: Raised in the key when the file format of :meth:`StepModel.to_bytes` changes.
_FORMAT = "nnems step model 1"
_PACKAGES = ("cvxpy", "numpy", "scipy")
_warned_unwritable: set[Path] = set()


def cache_folder() -> Path:
    """The folder of the compiled models (module docstring)."""
    root = os.environ.get("NNEMS_CACHE_DIR")
    if root:
        return Path(root) / "step_opf"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nnems" / "step_opf"


def _canonical(value: Any) -> Iterator[bytes]:
    """The bytes that stand for ``value`` in the key: types and values, arrays by their
    dtype, shape and bytes. A type without a rule raises, so that no input of the compile can
    be left out of the key unnoticed."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        yield f"<{type(value).__module__}.{type(value).__qualname__}".encode()
        for item in dataclasses.fields(value):
            yield item.name.encode()
            yield from _canonical(getattr(value, item.name))
        yield b">"
    elif isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            yield b"[object"
            for item in value.ravel():
                yield from _canonical(item)
            yield b"]"
        else:
            array = np.ascontiguousarray(value)
            yield f"array {array.dtype.str} {array.shape}".encode()
            yield array.tobytes()
    elif isinstance(value, bool | np.bool_):
        yield f"bool {bool(value)}".encode()
    elif isinstance(value, int | np.integer):
        yield f"int {int(value)}".encode()
    elif isinstance(value, float | np.floating):
        yield f"float {float(value).hex()}".encode()
    elif isinstance(value, str):
        yield f"str {len(value)} ".encode() + value.encode()
    elif value is None:
        yield b"None"
    elif isinstance(value, Mapping):
        yield b"{"
        for key in sorted(value, key=str):
            yield from _canonical(str(key))
            yield from _canonical(value[key])
        yield b"}"
    elif isinstance(value, Sequence):
        yield f"({type(value).__name__}".encode()
        for item in value:
            yield from _canonical(item)
        yield b")"
    else:
        raise TypeError(f"the step model's key has no rule for {type(value).__qualname__}")


def _source_files() -> list[Path]:
    """The modules the formulation and the microgrid's description live in."""
    import nnems.grid
    import nnems.opf

    folders = [Path(package.__file__).parent for package in (nnems.grid, nnems.opf)]
    return sorted(path for folder in folders for path in folder.glob("*.py"))


@functools.cache
def _code_digest() -> bytes:
    """The packages' versions and the modules' contents, read once per process: a job that
    builds several step OPFs (the imbalance study's variants) hashes its sources once."""
    digest = hashlib.sha256(_FORMAT.encode())
    for package in _PACKAGES:
        digest.update(f"{package} {metadata.version(package)}\0".encode())
    root = Path(__file__).resolve().parents[1]
    for path in _source_files():
        digest.update(str(path.resolve().relative_to(root)).encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.digest()


def step_model_key(microgrid: Any, settings: Any, families: Sequence[str]) -> str:
    """The SHA-256 key of the LP relaxation of ``microgrid``'s step OPF under ``settings``
    with these constraint families (module docstring)."""
    digest = hashlib.sha256(_code_digest())
    for part in (*_canonical(microgrid), *_canonical(settings), *_canonical(tuple(families))):
        digest.update(len(part).to_bytes(8, "little") + part)
    return digest.hexdigest()


def _write_atomically(path: Path, raw: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(raw)
        # Two jobs compiling the same model write the same numbers; the last rename wins.
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def compiled_step_model(
    microgrid: Any,
    settings: Any,
    families: Sequence[str],
    compile_model: Callable[[], StepModel],
) -> StepModel:
    """The compiled model of the key of these inputs: read from the cache, or compiled by
    ``compile_model`` and written there.

    Parameters
    ----------
    microgrid, settings, families
        What the compilation reads (:func:`step_model_key`).
    compile_model : callable
        Compiles the model (imports cvxpy).

    Returns
    -------
    StepModel
    """
    key = step_model_key(microgrid, settings, families)
    path = cache_folder() / f"{key}.npz"
    if path.is_file():
        try:
            return StepModel.from_bytes(path.read_bytes(), key, str(path))
        except (OSError, StepModelFileError) as error:
            logger.warning("compiling the step OPF again: %s", error)
    model = compile_model()
    try:
        _write_atomically(path, model.to_bytes(key))
    except OSError as error:
        if path.parent not in _warned_unwritable:
            _warned_unwritable.add(path.parent)
            logger.warning(
                "the compiled step OPF is not kept (%s): every job compiles it; set "
                "NNEMS_CACHE_DIR to a writable folder",
                error,
            )
    return model
