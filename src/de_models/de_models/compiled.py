"""
The on-disk cache of a kernel that compiles helpers of de_models: stale when a helper changes.

numba stamps a cached kernel with its own source file only; a kernel that inlines
``register_jitable`` helpers of other modules would load machine code compiled from their old
text. :func:`cache_depends_on` adds those modules' files to the stamp (no numba: nothing to do).
"""

from __future__ import annotations

import os
from types import ModuleType

from de_node_common import jit


def cache_depends_on(dispatcher, *modules: ModuleType) -> None:
    """Make ``dispatcher``'s cache entry stale when the file of one of ``modules`` changes."""
    cache_file = getattr(getattr(dispatcher, '_cache', None), '_cache_file', None)
    if not jit.AVAILABLE or cache_file is None:
        return
    stamps = [cache_file._source_stamp]
    for module in modules:
        st = os.stat(module.__file__)
        stamps.append((os.path.basename(module.__file__), st.st_mtime, st.st_size))
    cache_file._source_stamp = tuple(stamps)
