"""A content hash of what a build depends on: the scan's bytes, the design and splintcad's version.

Recorded in ``report.json`` as ``input_hash``; ``splintcad batch`` skips a scan
whose complete outputs carry the hash it would build with.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from . import __version__

EXAMPLE = "example"  # the source name of the built-in synthetic forearm with hand (as in pipeline.EXAMPLE)


def input_hash(source: str | os.PathLike, params: Any) -> str:
    """SHA-256 (hex) of the scan file's content (or the example's name), the parameters and the version.

    ``params`` is a DesignParams; the scan's path and name do not count, only
    its bytes, so a moved or renamed scan is still up to date.
    """
    h = hashlib.sha256()
    h.update(f"splintcad {__version__}\n".encode())
    if str(source) == EXAMPLE:
        h.update(b"built-in example\n")
    else:
        with Path(source).open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    h.update(b"\n")
    h.update(json.dumps(params.as_dict(), sort_keys=True, default=str).encode())
    return h.hexdigest()
