"""Where a result came from: the project's version and commit, and the command line.

Sweeps and scenario files carry this, so a figure can be traced to the code that
made it (and a rerun with other code is noticed, not silently mixed in).
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
import sys
from functools import lru_cache
from importlib import metadata
from pathlib import Path

DISTRIBUTION = "wsan-nav"


@lru_cache(maxsize=1)
def version() -> str:
    """The installed distribution's version ("unknown" if not installed)."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown"


@lru_cache(maxsize=1)
def commit() -> str | None:
    """The git commit of the source tree the code runs from, with "+dirty-<hash of the
    uncommitted changes>" if there are any (two different dirty trees differ); None when
    it does not run from a checkout (a wheel)."""
    source = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return None
        diff = subprocess.run(
            ["git", "-C", str(source), "diff", "HEAD"], capture_output=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    changes = diff.stdout
    dirty = f"+dirty-{hashlib.sha256(changes).hexdigest()[:12]}" if changes else ""
    return head.stdout.strip() + dirty


def provenance(argv: list[str] | None = None) -> dict:
    """Version, commit, command line, Python and platform, as a JSON-able dict."""
    return {
        "version": version(),
        "commit": commit(),
        "command": list(sys.argv if argv is None else argv),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
