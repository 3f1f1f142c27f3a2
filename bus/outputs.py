"""Where an output is written, whatever kind of path names it: one rule for every
output, the trace recorder's (``bus/trace.py``) and all others (``tools/files.py``).

- ``-``, or a path that is this process's standard output (``/dev/stdout``): standard
  output, written through (``take_stdout``: the program's own words go to stderr then).
- a FIFO or a character device (``/dev/null``, a terminal): written through, never
  replaced: the reader at the other end gets the output as it is written.
- a symbolic link: its final target, replaced atomically as a regular file is; the
  link stays a link. A dangling link's target is made (as the shell's ``>`` does).
- a regular file, or no file yet: written to a partial file next to it and renamed
  into place when complete (by the writer: ``tools/files.py``, ``bus/trace.py``).
- refused (``OutputError``): a folder, a link loop, a socket, a block device.

Nothing here opens a FIFO before it is written: an open would wait for a reader, and
the close after a mere check would end a waiting reader's input.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

STDOUT = "-"


class OutputError(ValueError):
    """An output path that cannot be written (the message names the option)."""


@dataclass(frozen=True)
class Target:
    """What an output path leads to: the file to replace (a link's final target), or
    the stream to write through (``stream``; ``STDOUT`` for standard output)."""

    path: Path
    stream: bool

    @property
    def stdout(self) -> bool:
        return self.stream and str(self.path) == STDOUT


def output_target(path: str | Path, option: str = "output") -> Target:
    """Where ``path`` leads (see the module's rules); ``OutputError`` naming ``option``
    for a path that must not be written."""
    if str(path) == STDOUT or str(path) in _taken_by:
        return Target(Path(STDOUT), stream=True)
    path = Path(path)
    try:
        mode = os.stat(path).st_mode  # follows every link, /proc's too
    except FileNotFoundError:  # a new file, or a dangling link: its target
        return Target(Path(os.path.realpath(path)), stream=False)
    except OSError as error:  # a link loop, a file where a folder should be
        loop = " (a symbolic link loop)" if error.errno == errno.ELOOP else ""
        raise OutputError(f"{option}: {path}: {error.strerror}{loop}") from None
    if _is_stdout(path):
        return Target(Path(STDOUT), stream=True)
    if stat.S_ISREG(mode):
        return Target(Path(os.path.realpath(path)), stream=False)
    if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode):
        return Target(path, stream=True)
    kind = "a folder" if stat.S_ISDIR(mode) else "a socket" if stat.S_ISSOCK(mode) else None
    raise OutputError(
        f"{option}: {path} is {kind or 'a block device'}: an output is a regular file "
        "(or a link to one), a FIFO, a character device or - (standard output)"
    )


def _is_stdout(path: Path) -> bool:
    """``path`` is the file this process's standard output is (``/dev/stdout``)."""
    try:
        return os.path.samestat(os.stat(path), os.fstat(_stdout_descriptor()))
    except OSError:  # standard output closed
        return False


_taken: int | None = None  # standard output's descriptor once an output took it
_taken_by: set[str] = set()  # the paths that named it (/dev/stdout now names stderr)


def take_stdout(paths: Iterable[str | Path] = (STDOUT,)) -> None:
    """Give standard output to the outputs at ``paths`` alone: from here on, whatever
    the program prints goes to standard error (as ``tar -cvf -`` does), so that a
    reader of the output (``| jq``, ``| candump``) gets nothing else."""
    global _taken
    _taken_by.update(map(str, paths))
    if _taken is None:
        sys.stdout.flush()
        _taken = os.dup(sys.stdout.fileno())
        os.dup2(sys.stderr.fileno(), sys.stdout.fileno())


def _stdout_descriptor() -> int:
    return sys.stdout.fileno() if _taken is None else _taken


@contextlib.contextmanager
def stream_output(target: Target, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """Open a stream target for writing, never creating a file: if the FIFO or the
    device went away since the check, the write fails instead of making a regular
    file in its place. Flushed and closed when the block ends."""
    if target.stdout:
        sys.stdout.flush()
        handle = open(os.dup(_stdout_descriptor()), mode, **open_kwargs)  # noqa: SIM115
    else:
        no_create = lambda name, flags: os.open(name, flags & ~os.O_CREAT)  # noqa: E731
        handle = open(target.path, mode, opener=no_create, **open_kwargs)  # noqa: SIM115
    with handle:
        yield handle
