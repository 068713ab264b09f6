"""pneuarm: a physics-engine laboratory for compliant control of pneumatic robots.

Importing the package changes no process-wide setting: ``os.environ`` is left as it was (the
OpenGL backend is chosen where rendering starts, ``pneuarm.gl``); numba's cache folder is set
in numba's own configuration (``numba.config.CACHE_DIR``), not in the environment.
"""

import hashlib
import os
import shutil
import time
from pathlib import Path

__version__ = "0.1.0"

NUMBA_CACHE_KEEP_S = 7 * 86400  # older caches of other source versions are removed


def _key_numba_cache() -> None:
    """Put numba's on-disk cache in a folder named by a hash of every pneuarm source file.

    numba's ``cache=True`` keeps a compiled function until the file that defines it changes;
    it does not notice a change in what the function calls from other files, and the kernel
    compiles in code from five modules (pneumatics, kernel, force loop, invariants, the
    compiled ticks). Keyed by the sources, an edit anywhere compiles afresh instead of running
    stale machine code (found when a change of the actuator state left pneuarm.sim.compiled's
    cached ticks on the old layout). The folder is ``pneuarm-numba/<hash>`` in
    ``$NUMBA_CACHE_DIR`` or ``~/.cache``; without a writable one numba keeps its default.

    The folder goes into ``numba.config.CACHE_DIR`` (read when a ``cache=True`` function is
    decorated, so before any pneuarm kernel module is imported), not into ``os.environ``: a
    library must not change the process's environment. A subprocess (the CLI, sweep workers,
    notebook kernels) imports pneuarm itself and computes the same hash from the same sources,
    so it finds the same folder. A ``$NUMBA_CACHE_DIR`` that already names a keyed folder (set
    by an older pneuarm in a parent process) counts as its root, not as a folder to nest in.
    """
    import numba

    here = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for path in sorted(here.rglob("*.py")):
        digest.update(str(path.relative_to(here)).encode())
        digest.update(path.read_bytes())
    base = Path(numba.config.CACHE_DIR or Path.home() / ".cache")
    if base.parent.name == "pneuarm-numba":  # a keyed folder: its root is the user's root
        base = base.parent.parent
    root = base / "pneuarm-numba"
    folder = root / digest.hexdigest()[:16]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)
    except OSError:
        return
    numba.config.CACHE_DIR = str(folder)
    now = time.time()
    for old in root.iterdir():
        try:
            if old != folder and old.is_dir() and now - old.stat().st_mtime > NUMBA_CACHE_KEEP_S:
                shutil.rmtree(old, ignore_errors=True)
        except OSError:
            pass


_key_numba_cache()
