"""pneuarm: a physics-engine laboratory for compliant control of pneumatic robots."""

import hashlib
import os
import shutil
import time
from pathlib import Path

# dm_control picks an OpenGL backend on import; the package is headless (no window, no GPU).
os.environ.setdefault("MUJOCO_GL", "egl")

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
    The folder is set in ``$NUMBA_CACHE_DIR``, which subprocesses inherit (the CLI, sweep
    workers, notebook kernels): they find the same root there, not a folder nested in it
    (each nesting was a cold cache, a minute of compiling per process).
    """
    import sys

    here = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for path in sorted(here.rglob("*.py")):
        digest.update(str(path.relative_to(here)).encode())
        digest.update(path.read_bytes())
    numba = sys.modules.get("numba")
    user = numba.config.CACHE_DIR if numba is not None else os.environ.get("NUMBA_CACHE_DIR")
    base = Path(user or Path.home() / ".cache")
    if base.parent.name == "pneuarm-numba":  # set by pneuarm in a parent process, whose
        base = base.parent.parent  # environment a subprocess inherits: the same root
    root = base / "pneuarm-numba"
    folder = root / digest.hexdigest()[:16]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)
    except OSError:
        return
    if numba is not None:
        numba.config.CACHE_DIR = str(folder)
    else:  # read by numba when it is imported
        os.environ["NUMBA_CACHE_DIR"] = str(folder)
    now = time.time()
    for old in root.iterdir():
        try:
            if old != folder and old.is_dir() and now - old.stat().st_mtime > NUMBA_CACHE_KEEP_S:
                shutil.rmtree(old, ignore_errors=True)
        except OSError:
            pass


_key_numba_cache()
