"""Writing outputs so that a failure never leaves a half-written file.

Every file a rule declares is written to a temporary name in the same directory and renamed
into place (``os.replace`` is atomic on POSIX), so a killed or failing job leaves either the
previous complete file or none.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it into place if the body succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays appear in metrics; JSON needs plain Python numbers.
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_json_atomic(data: Any, path: str | Path) -> None:
    """Write ``data`` as sorted, indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def write_parquet_atomic(frame: pd.DataFrame, path: str | Path) -> None:
    """Write ``frame`` as Parquet, atomically and byte-reproducibly (no pandas index)."""
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, index=False, engine="pyarrow", compression="zstd")


def savefig_atomic(figure: Any, path: str | Path, dpi: int = 150) -> None:
    """Save a matplotlib figure as PNG, atomically, without version strings in the file."""
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})


def copy_shared_input(source: str | Path, target: str | Path) -> None:
    """Copy a shared input (``results/shared/inputs-*/``) to a scenario's ``target``, atomic
    like every other output.

    A copy, not a hard link: Snakemake touches a job's outputs one after the other and then
    requires each to be newer than every input. A hard-linked output shares its inode, hence
    its modification time, with its source, so touching the last output also made its source
    (an input) newer than the outputs touched before it, and the job failed with "Output ...
    has older modification time than input ..." whenever the touches straddled a tick of the
    file system's clock. The files are small (about 0.5 MB a scenario).
    """
    import logging
    import shutil

    target = Path(target)
    with atomic_path(target) as tmp:
        shutil.copyfile(source, tmp)
    logging.getLogger(__name__).info("copied %s -> %s", source, target)
