"""Names made safe for file names (a solver's log, its plots)."""
from __future__ import annotations

import re


def safe_name(name: str) -> str:
    """A solver name as a file-name part: ``[A-Za-z0-9._-]`` only."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._") or "solver"
