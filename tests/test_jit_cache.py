"""numba's disk cache follows the package's source, wherever numba keeps it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_SCRIPT = """
import json, sys
from adaptive_ies import _jit_cache
import numpy as np
from adaptive_ies.simulation.equations import IDENTITY, features
out = np.zeros(1)
features(np.array([[IDENTITY, 0, 0, 0]]), np.array([2.0]), 0, out, 0)  # compiles; numba writes its cache
assert out[0] == 2.0
stamp, folders = _jit_cache.cache_locations()
files = [str(p) for p in _jit_cache._cache_files(folders)]
stamp.write_text("a source the cache was not built from")
removed = _jit_cache.ensure_consistent()
left = [str(p) for p in _jit_cache._cache_files(folders)]
print(json.dumps({"files": files, "removed": removed, "left": left, "stamp": stamp.read_text()}))
"""


def test_a_user_cache_folder_is_cleaned_when_the_source_changes(tmp_path):
    """With ``NUMBA_CACHE_DIR`` set, numba writes outside the package: the files it wrote are where
    ``cache_locations`` says, and a stamp from another source removes them (a stale compiled
    function would otherwise run silently after an edit)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "ADAPTIVE_IES_DEFERRED": "0"}
    out = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    written = [p for p in tmp_path.rglob("*.nb*")]
    assert doc["files"], f"numba wrote {written}, none where cache_locations points"
    assert all(f.startswith(str(tmp_path)) for f in doc["files"])
    assert doc["removed"] and doc["left"] == []
    from adaptive_ies import _jit_cache

    assert doc["stamp"] == _jit_cache.source_hash()
