"""What the planner's numba kernels share: the one array type they are compiled for (``f64``) and
numba's on-disk cache, kept honest across modules.

``@njit(cache=True)`` keys a function's cache on its own source file only: a compiled function
that calls a function of ANOTHER module keeps the callee's code it was compiled with, and a
change to that module is not seen (numba's documented limitation, numba/numba#1833). So after an
edit of the conflict kernels, the compiled walk ran the old conflict check from its cache (a fix
to ``_first_conflict`` once did not reach the compiled walk in a developer's
checkout; a fresh clone compiles everything and was not affected).

``drop_if_stale(module_file, depends_on)`` stores a digest of the modules a compiled module
calls into next to numba's cache files (``__pycache__/<module>.depends.sha256``) and removes the
module's cache files (``<module>.*.nbi``, ``<module>.*.nbc``) whenever that digest changes, so
the next call compiles against the current code. It must run before the module's functions are
first called, i.e. when the module is imported. Where ``__pycache__`` cannot be written numba
keeps its cache elsewhere (``NUMBA_CACHE_DIR`` or a per-user folder), which this does not reach;
set ``NUMBA_CACHE_DIR`` to a fresh folder, or remove it, after changing a kernel module there.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np


def f64(a) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array, the one array type the kernels are compiled
    for (a read-only or strided array would compile another specialisation mid-query); no copy
    when it is one already."""
    out = np.ascontiguousarray(a, dtype=np.float64)
    return out if out.flags.writeable else out.copy()


def dependency_digest(depends_on: Iterable[str | os.PathLike]) -> str:
    """sha256 over the bytes of each file, in the order given."""
    h = hashlib.sha256()
    for path in depends_on:
        data = Path(path).read_bytes()
        h.update(str(len(data)).encode())
        h.update(b"\0")
        h.update(data)
    return h.hexdigest()


def drop_if_stale(module_file: str | os.PathLike, depends_on: Iterable[str | os.PathLike]) -> bool:
    """Remove ``module_file``'s numba cache when the files it depends on changed since it was made;
    returns whether anything was removed. Best effort: a folder it cannot write is left alone."""
    src = Path(module_file)
    cache_dir = src.parent / "__pycache__"
    stamp = cache_dir / f"{src.stem}.depends.sha256"
    digest = dependency_digest(depends_on)
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass                                    # no stamp yet: whatever is cached is of unknown origin
    removed = False
    try:
        for pattern in (f"{src.stem}.*.nbi", f"{src.stem}.*.nbc"):
            for f in cache_dir.glob(pattern):
                f.unlink(missing_ok=True)
                removed = True
        cache_dir.mkdir(exist_ok=True)
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(digest + "\n")
        tmp.replace(stamp)
    except OSError:
        return removed
    return removed
