"""Files a command reads and writes.

Outputs are checked before a run starts, against each other and against every input,
written atomically and never two on one path: a run that cannot save its results
should fail before it spends its time, and an interrupted run must leave the previous
file or none, never a half-written one. Which path is written how (a link's target, a
FIFO or a device written through, ``-`` for standard output) is ``bus/outputs.py``'s
rule. JSON is strict both ways (no ``NaN``), and a hostile input file gives a one-line
error, not a traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections import Counter
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from wsan_nav.bus.outputs import OutputError, Target, output_target, stream_output, take_stdout

PARTIAL_SUFFIX = ".partial"


class InputError(ValueError):
    """An input file that cannot be used (the message names the file)."""


def check_outputs(
    outputs: Mapping[str, Path | str | None],
    inputs: Mapping[str, Path | str | None] | None = None,
) -> dict[str, Target]:
    """Check every output a command was asked for, before it starts.

    ``outputs`` and ``inputs`` map an option name (``"--trace"``) to its path, or None
    if not given. Refused: two options on one file, an output on an input file (the
    same path, or the same file through a link or a hard link), a folder, a link loop,
    a folder that does not exist, a place that cannot be written. Returns where each
    given output goes (``bus.outputs.Target``); one on standard output takes it.
    """
    targets = {
        option: output_target(path, option) for option, path in outputs.items() if path is not None
    }
    _refuse_shared(targets, inputs or {})
    for option, target in targets.items():
        _check_writable(option, outputs[option], target)
    taking = [outputs[option] for option, target in targets.items() if target.stdout]
    if taking:
        take_stdout(taking)
    return targets


def _refuse_shared(targets: Mapping[str, Target], inputs: Mapping[str, Path | str | None]) -> None:
    """No two outputs on one file, and none on an input."""
    options = list(targets)
    for i, option in enumerate(options):
        for other in options[:i]:
            target = targets[option]
            if target.stdout and targets[other].stdout:
                raise OutputError(f"{other} and {option} both go to standard output")
            if _same_file(targets[other].path, target.path):
                raise OutputError(f"{other} and {option} name the same file {target.path}")
    for name, path in inputs.items():
        if path is None or str(path) == "-":  # standard input is not a file to overwrite
            continue
        for option, target in targets.items():
            if not target.stdout and _same_file(Path(path), target.path):
                raise OutputError(f"{option} {target.path} would overwrite the {name} file")


def _same_file(a: Path, b: Path) -> bool:
    """One file: the same resolved path, or the same inode (a hard link)."""
    if Path(os.path.realpath(a)) == Path(os.path.realpath(b)):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them is not there (yet): not the same file
        return False


def _check_writable(option: str, path: Path | str, target: Target) -> None:
    if target.stream:  # no open: a FIFO would wait for its reader (module bus.outputs)
        if not target.stdout and not os.access(target.path, os.W_OK):
            raise OutputError(f"{option}: {path}: cannot write there (permission denied)")
        return
    parent = target.path.parent
    if not parent.is_dir():
        linked = " (its link's target)" if os.path.islink(path) else ""
        raise OutputError(f"{option}: {path}: folder {parent}{linked} does not exist")
    try:  # the only reliable test: make a file there (and remove it)
        prefix = f".{target.path.name}."
        with tempfile.NamedTemporaryFile(dir=parent, prefix=prefix, suffix=".probe"):
            pass
    except OSError as error:
        raise OutputError(f"{option}: {path}: cannot write there ({error.strerror})") from None


class FolderBusy(OutputError):
    """A folder another run is writing in."""


@contextlib.contextmanager
def holding(folder: Path, lock_name: str, what: str) -> Iterator[None]:
    """Hold the lock file ``folder/lock_name`` (with this pid in it) for as long as the
    block runs: a second ``what`` into the same folder is refused (``FolderBusy``)
    instead of mixing its files with this one's. The lock goes with the process, however
    it ends (``flock``). ``fcntl`` is imported here, not with the module: where it is
    missing, only what locks a folder is unavailable, not every command."""
    import fcntl

    path = folder / lock_name
    try:
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:
        raise OutputError(f"{folder}: cannot write there ({error.strerror})") from None
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(descriptor, 32, 0).decode(errors="replace").strip()
            raise FolderBusy(
                f"{folder}: another {what}{f' (pid {holder})' if holder else ''} is writing "
                "there; wait for it to end, or use another folder"
            ) from None
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(descriptor)


def partial_path(path: Path) -> Path:
    """Where a file is written before it is complete: next to it, marked partial, with
    its suffix kept (``run.json`` -> ``run.<pid>.partial.json``), as traces are."""
    return path.with_name(f"{path.stem}.{os.getpid()}{PARTIAL_SUFFIX}{path.suffix}")


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """Write ``path`` whole or not at all: a temporary file next to it (next to a
    link's target: the link stays) replaces it in one step (``os.replace``) on success,
    and is removed on any error. Readers never see half a file. A FIFO, a character
    device or ``-`` is written through instead, never replaced (``bus.outputs``)."""
    target = output_target(path)
    if target.stream:
        try:
            with stream_output(target, mode, **open_kwargs) as handle:
                yield handle
        except BrokenPipeError:  # a FIFO's or standard output's reader closed its end
            where = "standard output" if target.stdout else path
            raise OutputError(f"{where}: its reader went away (a broken pipe)") from None
        return
    temporary = partial_path(target.path)
    try:
        with open(temporary, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target.path)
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


def check_regular_file(path: Path, what: str = "file") -> None:
    """``InputError`` unless ``path`` is a regular file (following links)."""
    if not path.exists():
        raise InputError(f"{what} {path}: no such file")
    if not path.is_file():
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise InputError(f"{what} {path}: {kind}")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict:
    document = dict(pairs)
    if len(document) != len(pairs):
        twice = next(key for key, count in Counter(key for key, _ in pairs).items() if count > 1)
        raise ValueError(f"key {twice!r} given twice")
    return document


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(path: str | Path, what: str = "file") -> Any:
    """A JSON document, or ``InputError`` naming the file: missing, not a regular file
    (a folder, a FIFO that would block, a device), unreadable, not strict JSON (``NaN``,
    ``Infinity``, a key twice), or nested too deeply to be a real one."""
    path = Path(path)
    check_regular_file(path, what)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{what} {path}: cannot be read ({error})") from None
    try:
        return json.loads(text, parse_constant=_no_constant, object_pairs_hook=_unique_keys)
    except RecursionError:
        raise InputError(f"{what} {path}: nested too deeply to be a {what}") from None
    except ValueError as error:
        raise InputError(f"{what} {path}: not JSON ({error})") from None
