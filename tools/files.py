"""Files a command reads and writes.

Outputs are checked before a run starts, written atomically and never two on one path:
a run that cannot save its results should fail before it spends its time, and an
interrupted run must leave the previous file or none, never a half-written one.
JSON is strict both ways (no ``NaN``), and a hostile input file gives a one-line
error, not a traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

PARTIAL_SUFFIX = ".partial"


class OutputError(ValueError):
    """An output path that cannot be written (the message names the option)."""


class InputError(ValueError):
    """An input file that cannot be used (the message names the file)."""


def check_outputs(outputs: Mapping[str, Path | None]) -> dict[str, Path]:
    """Check every output a command was asked for, before it starts.

    ``outputs`` maps an option name (``"--trace"``) to its path, or None if not
    given. Refused: two options on one file, a directory, a folder that does not
    exist, a place that cannot be written. Returns the given ones, resolved.
    """
    given = {option: Path(path) for option, path in outputs.items() if path is not None}
    seen: dict[Path, str] = {}
    for option, path in given.items():
        resolved = path.resolve()
        if resolved in seen:
            raise OutputError(f"{seen[resolved]} and {option} name the same file {path}")
        seen[resolved] = option
        _check_writable(option, path)
    return {option: path.resolve() for option, path in given.items()}


def _check_writable(option: str, path: Path) -> None:
    if path.is_dir():
        raise OutputError(f"{option}: {path} is a directory")
    parent = path.parent
    if not parent.is_dir():
        raise OutputError(f"{option}: {path}: folder {parent} does not exist")
    try:  # the only reliable test: make a file there (and remove it)
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as error:
        raise OutputError(f"{option}: {path}: cannot write there ({error.strerror})") from None


def partial_path(path: Path) -> Path:
    """Where a file is written before it is complete: next to it, marked partial, with
    its suffix kept (``run.json`` -> ``run.<pid>.partial.json``), as traces are."""
    return path.with_name(f"{path.stem}.{os.getpid()}{PARTIAL_SUFFIX}{path.suffix}")


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success it replaces ``path`` in one
    step (``os.replace``), on any error it is removed. Readers never see half a file."""
    path = Path(path)
    temporary = partial_path(path)
    try:
        with open(temporary, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise


def write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically."""
    with atomic_output(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def dumps_json(document: Any, indent: int | None = None) -> str:
    """Strict JSON: a NaN or an infinity is a bug to report, never ``NaN`` in a file."""
    return json.dumps(document, indent=indent, allow_nan=False)


def write_json(path: str | Path, document: Any) -> None:
    """Write a JSON file atomically, strict JSON only."""
    write_text(path, dumps_json(document, indent=1) + "\n")


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(path: str | Path, what: str = "file") -> Any:
    """A JSON document, or ``InputError`` naming the file: missing, unreadable, not
    strict JSON (``NaN``, ``Infinity``), or nested too deeply to be a real one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{what} {path}: cannot be read ({error})") from None
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise InputError(f"{what} {path}: nested too deeply to be a {what}") from None
    except ValueError as error:
        raise InputError(f"{what} {path}: not JSON ({error})") from None
