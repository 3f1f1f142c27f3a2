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
#: the distributions whose versions decide what a CAN tool sees: frames and decoding
CAN_DISTRIBUTIONS = ("python-can", "cantools")


@lru_cache(maxsize=1)
def version() -> str:
    """The installed distribution's version ("unknown" if not installed)."""
    return _installed(DISTRIBUTION)


def _installed(distribution: str) -> str:
    """An installed distribution's version, read from its metadata (nothing imported)."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "unknown"


@lru_cache(maxsize=1)
def commit() -> str | None:
    """The git commit of the source tree the code runs from, with "+dirty-<hash of the
    uncommitted changes>" if there are any (two different dirty trees differ); for a
    wheel, the commit it was built from; None when neither is known."""
    return _build_commit() or _checkout_commit(Path(__file__).resolve().parent.parent)


def _build_commit() -> str | None:
    try:
        from wsan_nav import BUILD_COMMIT  # written by setup.py into a wheel only
    except ImportError:
        return None
    return BUILD_COMMIT


def _checkout_commit(root: Path) -> str | None:
    """The commit of the checkout whose top level is ``root``, and only that one (an
    installed copy inside some other repository, a venv in a checkout, has none)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return None
        toplevel, sha = head.stdout.splitlines()
        if Path(toplevel).resolve() != root:
            return None
        diff = subprocess.run(
            ["git", "-C", str(root), "diff", "HEAD"], capture_output=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    changes = diff.stdout
    dirty = f"+dirty-{hashlib.sha256(changes).hexdigest()[:12]}" if changes else ""
    return sha + dirty


def libraries() -> dict[str, str]:
    """The versions of python-can and cantools installed (read from their metadata)."""
    return {name: _installed(name) for name in CAN_DISTRIBUTIONS}


def provenance(argv: list[str] | None = None) -> dict:
    """Version, commit, command line, the CAN libraries, Python and platform, as a
    JSON-able dict."""
    return {
        "version": version(),
        "commit": commit(),
        "command": list(sys.argv if argv is None else argv),
        "libraries": libraries(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def version_line() -> str:
    """What ``wsan --version`` prints: this version and commit, and the versions of
    python-can, cantools and Python it runs on (read from metadata: nothing imported)."""
    others = ", ".join(f"{name} {number}" for name, number in libraries().items())
    return (
        f"wsan {version()} ({DISTRIBUTION}, commit {commit() or 'unknown'}); "
        f"{others}, Python {platform.python_version()}"
    )


def result_json(result: dict) -> str:
    """A command's ``--json`` result, with where it came from (``provenance``: the
    version and commit, as ``wsan --version`` says them, and the command line)."""
    from wsan_nav.tools.files import dumps_json

    return dumps_json({**result, "provenance": provenance()})
