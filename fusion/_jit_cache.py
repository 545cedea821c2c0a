"""Keep numba's on-disk caches of the compiled kernels in step with the code they call.

A function compiled with ``cache=True`` stores in its cache the compiled code of every function it
calls, but numba invalidates that cache only when the function's *own* source file changes (numba
issue #1833, documented under "Cache invalidation"). Edit :mod:`fusion._integrate` alone and the
filter loop of :mod:`fusion._filter_loop` would go on running the old propagation. Each kernel
module that calls compiled code from another file therefore calls :func:`drop_stale_caches` at
import, before any of its functions has loaded a cache: when the sources it depends on differ from
those its cache was built from, its cache files are deleted and rebuilt on first use.

Only caches beside the sources (``__pycache__``, numba's default for a writable package) are
managed: an installed, read-only package is replaced whole on upgrade, and numba then invalidates
every cache itself.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def drop_stale_caches(module_file: str, dependencies: list[str]) -> bool:
    """Delete the numba caches of ``module_file`` if ``dependencies`` (source files) changed since
    they were built; returns True when it deleted them."""
    here = Path(module_file)
    cache = here.parent / "__pycache__"
    digest = hashlib.sha256()
    for path in sorted(dependencies):
        digest.update(Path(path).read_bytes())
    stamp = cache / f"{here.stem}.dependencies"
    try:
        if stamp.read_text() == digest.hexdigest():
            return False
    except OSError:
        pass
    try:
        for old in cache.glob(f"{here.stem}.*.nb[ic]"):
            old.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: nothing is edited there
        return False
    return True
