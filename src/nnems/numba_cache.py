"""What numba's on-disk cache of a compiled kernel is checked against.

numba (``cache=True``) stores a kernel's machine code with a stamp of the kernel's own source
file (numba 0.68: the SHA-256 of its contents) and reuses the code while that stamp holds. A kernel
that calls a compiled function of another module carries that function's code inside its own,
but numba does not check the other module's file: after an edit of the callee, the caller's
cached code keeps running the old callee, silently (numba's documented caching limitation;
measured here: a changed load-bus solve left the dynamic model's cached step, and so every
40 s case, unchanged). :func:`cache_depends_on` adds the callees' files to the caller's stamp,
so that an edit of either makes numba compile the caller again, by numba's own check.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["cache_depends_on", "source_stamp"]


def source_stamp(module: ModuleType) -> bytes:
    """A module's source file as numba stamps a kernel's own: the SHA-256 of its contents
    (so an edit changes it and a mere touch does not)."""
    if module.__file__ is None:
        raise ValueError(f"module {module.__name__} has no source file to stamp")
    return hashlib.sha256(Path(module.__file__).read_bytes()).digest()


def cache_depends_on(dispatcher: Any, *modules: ModuleType) -> None:
    """Make ``dispatcher``'s cached code stale whenever one of ``modules``' files changes.

    Call it right after the kernel's definition, before its first call: the stamp numba
    compares a cached index with (and writes into a new one) becomes the kernel's own stamp
    together with each module's. Without caching (``cache=False``, or numba's JIT disabled,
    where the kernel is a plain function) there is nothing to do.

    Parameters
    ----------
    dispatcher : numba.core.registry.CPUDispatcher
        The kernel, ``@njit(cache=True)``.
    modules : module
        The modules whose compiled functions the kernel calls.

    Raises
    ------
    RuntimeError
        The installed numba keeps its cache stamp elsewhere than this function knows
        (numba 0.68's ``Cache._cache_file._source_stamp``): a cached kernel could then run
        stale callees, so the import stops instead.
    """
    from numba.core.caching import NullCache

    cache = getattr(dispatcher, "_cache", None)
    if cache is None or isinstance(cache, NullCache):
        return  # not cached (a plain function, or cache=False): nothing can be stale
    # Any other cache must be the one whose stamp this extends: an unknown layout is refused,
    # not skipped, since skipping would leave the stale callee this function exists to catch.
    cache_file = getattr(cache, "_cache_file", None)
    if cache_file is None or not hasattr(cache_file, "_source_stamp"):
        import numba

        raise RuntimeError(
            f"numba {numba.__version__} keeps its cache stamp where nnems does not look: "
            f"cannot make the cache of {dispatcher.py_func.__qualname__} follow "
            f"{', '.join(m.__name__ for m in modules)} (environment.lock pins the numba it "
            "was written for)"
        )
    cache_file._source_stamp = (cache_file._source_stamp, *(source_stamp(m) for m in modules))
