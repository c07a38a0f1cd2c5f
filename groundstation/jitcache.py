"""numba's on-disk cache, kept fresh when a helper compiled in from another file changes.

numba reuses a cached function while its own source file is unchanged. The plain-float helpers
compiled into it from other files (frames' quaternion helpers, estimation.model's) are not part of
that key: after a change to one of them alone, the cache would hand back machine code built from the
old one. `forget_if_changed(__file__, helpers)`, called by a module before it defines its compiled
functions, keeps a digest of the helpers' sources in the module's `__pycache__` and, when it
differs, deletes the module's cache index there, so numba compiles its functions anew.
(Where `__pycache__` is not writable numba keeps its cache in the user's cache folder instead,
which this does not reach: an installed copy is replaced as a whole, the module's own file with it.)
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def forget_if_changed(module_file: str, helper_files) -> bool:
    """True if the module's cached functions were dropped (the helpers changed, or no digest yet)."""
    module = Path(module_file)
    cache = module.parent / "__pycache__"
    digest = hashlib.sha256(b"".join(Path(p).read_bytes() for p in helper_files)).hexdigest()
    stamp = cache / f"{module.stem}.helpers.sha256"
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for index in cache.glob(f"{module.stem}.*.nbi"):  # numba's index per function: <module>.<function>-<line>.<python>.nbi
            index.unlink()
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return False
    return True
