"""A run's animation from its trace and scenario: ``wsan trace animate``.

The trace is read twice, streamed: once for its times (where it ends, when the UGV
first speaks: the end of the flood), once to apply its frames to a ``MissionState``,
which is drawn at each video frame's emulated time. Algorithm 1 floods in a few
emulated ms, so the flood plays slower than the rest (``flood_speed``) or no one would
see it spread.

Writers by suffix (``WRITERS``): ``.gif`` (Pillow), ``.mp4`` (H.264 through the
``imageio-ffmpeg`` package: its own ffmpeg or the system's), ``.png`` (one still, the
run at ``--to``), and a folder of PNGs with ``times.json`` (each file's emulated
time). They take the figure's rendered buffer, not a re-render (matplotlib's movie
writers save the figure again per frame: most of the time), and write each frame as it
comes: none holds more than a frame or two, however long the video. Every output is
written under a partial name and renamed into place once complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from wsan_nav.bus.channels import NETWORK
from wsan_nav.bus.outputs import STDOUT
from wsan_nav.bus.trace import TraceProblem, read_trace
from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, UGV_ID, load_database
from wsan_nav.dbc.protocol import secured_forms
from wsan_nav.tools.files import OutputError, check_outputs, partial_path
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.tools.trace.records import decoded_records
from wsan_nav.tools.view.figure import MissionFigure
from wsan_nav.tools.view.state import Field, MissionState

FLOOD_SECONDS = 3.0  # the flood's share of the video with the default --flood-speed
HOLD_SECONDS = 1.0  # the last picture stays this long
FOLDER = "folder"  # the output kind of a folder of PNGs
STILL = ".png"  # one picture, at --to
MAX_FRAMES = 100_000  # about 3 hours at 10 fps: more is a mistaken --speed


class AnimationError(ValueError):
    """An animation that cannot be made (the message names the option or file)."""


@dataclass(frozen=True)
class Timing:
    """Which stretch of the run the video shows, and how fast."""

    fps: float = 10.0
    speed: float = 1.0  # emulated seconds per second of video
    flood_speed: float | None = None  # ... during the flood (None: it lasts FLOOD_SECONDS)
    start_s: float | None = None  # emulated time of the first frame (None: the trace's)
    end_s: float | None = None  # ... and of the last


@dataclass(frozen=True)
class Animation:
    """What was written."""

    path: Path
    kind: str  # the writer's key in ``WRITERS``
    frames: int  # video frames
    start_s: float
    end_s: float
    flood_end_s: float | None
    trace_frames: int
    problems: list[TraceProblem]


def output_kind(out: str | Path) -> str:
    """The writer ``out`` asks for, by its suffix; a folder if it ends in ``/``, has no
    suffix or is a folder (``AnimationError`` for any other suffix)."""
    path = Path(out)
    if str(out).endswith(os.sep) or path.is_dir() or not path.suffix:
        return FOLDER
    suffix = path.suffix.lower()
    if suffix not in WRITERS or suffix == FOLDER:
        known = ", ".join([*(k for k in WRITERS if k != FOLDER), "a folder (no suffix)"])
        raise AnimationError(f"-o: {path}: no writer for {suffix!r}; one of {known}")
    return suffix


def check_output(out: str | Path, inputs: Mapping[str, Path | str | None] | None = None) -> str:
    """Refuse an output before anything is read: a folder that is not empty (frames
    would mix), a parent folder that does not exist, a file that is one of ``inputs``
    or not a regular one (``tools.files.check_outputs``; a link's target is written: an
    animation is made whole, then renamed into place, never into a FIFO or a device),
    an MP4 without ffmpeg."""
    kind, path = output_kind(out), Path(out)
    if str(out) == STDOUT or kind != FOLDER and check_outputs({"-o": out}, inputs)["-o"].stream:
        raise OutputError(
            f"-o: {path} is not a regular file: an animation is written whole, then "
            "renamed into place; give a file (or a link to one)"
        )
    parent = Path(os.path.realpath(path)).parent
    if not parent.is_dir():
        raise OutputError(f"-o: {path}: folder {parent} does not exist")
    if kind == FOLDER and path.is_dir() and any(path.iterdir()):
        raise OutputError(f"-o: {path}: the folder is not empty (its frames would mix)")
    if kind == FOLDER and path.exists() and not path.is_dir():
        raise OutputError(f"-o: {path}: is a file, not a folder")
    if kind == ".mp4":
        _mp4_encoder(path)
    return kind


def frame_times(start: float, end: float, timing: Timing, flood_end: float | None) -> list[float]:
    """The emulated time of every video frame: ``speed`` / ``fps`` apart, and
    ``flood_speed`` / ``fps`` before ``flood_end``; the last is ``end`` itself.
    ``AnimationError`` if that is more than ``MAX_FRAMES``."""
    flood = timing.flood_speed
    if flood is None and flood_end is not None and flood_end > start:
        flood = min(timing.speed, (flood_end - start) / FLOOD_SECONDS)
    if flood_end is None or flood is None:
        flood_end, flood = start, timing.speed
    flooding = max(0.0, min(end, flood_end) - start)
    count = (flooding / flood + (end - start - flooding) / timing.speed) * timing.fps
    if count > MAX_FRAMES:
        raise AnimationError(
            f"--speed/--flood-speed/--fps: {count:.3g} video frames for {end - start:g} s of "
            f"the run; at most {MAX_FRAMES:,} (a faster --speed, a lower --fps, or --from/--to)"
        )
    times, now = [], start
    while now < end:
        times.append(now)
        pace = flood if now < flood_end else timing.speed
        now += pace / timing.fps
    times.append(end)
    return times


@dataclass(frozen=True)
class Span:
    """What the first reading of a trace finds: what the video's timing needs."""

    first_s: float
    last_s: float
    flood_end_s: float | None  # the last LEVEL before the UGV first sends on the network
    frames: int
    peak_load: float  # the busiest window's load on any channel (the strip's height)


def trace_span(trace: Path, field: Field, window_s: float) -> Span:
    """Read ``trace`` once, frames undecoded, for its ``Span``."""
    first = last = flood_end = ugv_spoke = None
    frames, bits = 0, {}
    for item in read_trace(trace):
        if isinstance(item, TraceProblem):
            continue
        frames += 1
        first = item.timestamp if first is None else first
        last = item.timestamp
        key = (item.channel, int(item.timestamp // window_s))
        bits[key] = bits.get(key, 0) + frame_bits(
            item.can_id, item.extended, item.data, item.remote
        )
        if ugv_spoke is not None or not item.extended or item.channel != NETWORK:
            continue
        if item.can_id & SENDER_MASK == UGV_ID:
            ugv_spoke = item.timestamp
        elif item.can_id & TYPE_MASK in _level_types():
            flood_end = item.timestamp
    if first is None:
        raise AnimationError(f"{trace}: no frames to animate")
    peak = max(b / (field.bitrate(channel) * window_s) for (channel, _), b in bits.items())
    return Span(first, last, flood_end, frames, peak)


@cache
def _level_types() -> frozenset[int]:  # noqa: N802 - a constant, read from the DBC once
    """The message types of a level advertisement: ``LEVEL`` and its secured form."""
    database = load_database()
    names = {"LEVEL", secured_forms()["LEVEL"].name}
    return frozenset(database.get_message_by_name(n).frame_id & TYPE_MASK for n in names)


def animate(
    trace: Path,
    field: Field,
    out: str | Path,
    timing: Timing = Timing(),
    dpi: int = 80,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> Animation:
    """Render ``trace`` over ``field`` into ``out`` (a GIF, an MP4 or a folder)."""
    kind, out = check_output(out), Path(out)
    if kind == ".gif" and 1000 / timing.fps > _Gif.LONGEST_MS:
        raise AnimationError(
            f"--fps {timing.fps:g}: a GIF's frame lasts at most {_Gif.LONGEST_MS / 1000:g} s "
            f"(at least {1000 / _Gif.LONGEST_MS:.2g} frames per second)"
        )
    state = MissionState(field)
    span = trace_span(trace, field, state.window_s)
    start = span.first_s if timing.start_s is None else timing.start_s
    end = span.last_s if timing.end_s is None else timing.end_s
    if start > end or start == end and timing.start_s is not None:
        raise AnimationError(f"--from {start:g} s must come before --to {end:g} s")
    if kind == STILL:  # one picture: the run as it stood at the end (--to)
        times, hold = [end], 0
    else:
        times = frame_times(start, end, timing, span.flood_end_s)
        hold = max(0, round(HOLD_SECONDS * timing.fps))
    figure = MissionFigure(field, dpi=dpi, time_span=(start, end))
    figure.set_load_limit(span.peak_load)
    problems: list[TraceProblem] = []
    records = _records(trace, problems)
    pending = next(records, None)
    with _writer(kind, out, figure, timing.fps) as grab:
        for index, now in enumerate(times):
            while pending is not None and pending.timestamp <= now:
                state.apply(pending)
                pending = next(records, None)
            figure.draw(state, now)
            for _ in range(1 + (hold if index == len(times) - 1 else 0)):
                grab(now)
            progress(index + 1, len(times))
    for _ in records:  # read on past --to: a problem there (a trace cut short) is reported
        pass
    frames = len(times) + hold
    return Animation(out, kind, frames, start, end, span.flood_end_s, span.frames, problems)


def _records(trace: Path, problems: list[TraceProblem]) -> Iterator:
    for item in decoded_records(trace):
        if isinstance(item, TraceProblem):
            problems.append(item)
        else:
            yield item


@contextlib.contextmanager
def _writer(kind: str, out: Path, figure: MissionFigure, fps: float):
    """``grab(now)`` adds the figure as drawn; the output appears, complete, as the
    block ends, and nothing of it if the block fails or is interrupted. At a link, the
    link's target is replaced (the link stays)."""
    real = Path(os.path.realpath(out))
    staged = partial_path(real)
    try:
        writer = WRITERS[kind](staged, fps)
        yield lambda now: writer.add(figure.image(), now)
        writer.close()
        os.replace(staged, real)
    except BaseException:
        if staged.is_dir():
            shutil.rmtree(staged, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                staged.unlink()
        raise


class _Gif:
    """A GIF written as its frames come, in memory that does not grow with their number
    (Pillow's ``save_all`` holds every frame until the end: 1.3 GB for 1,140 of 880x560).
    A frame is the rectangle that changed since the last, quantized to a palette of its
    own (a local colour table) whose last index (``UNCHANGED``, transparent) marks the
    pixels there that did not change: they show the frame before, exactly, and compress
    to little. An unchanged frame lengthens the one before it, so one frame waits,
    unwritten, until its duration is known."""

    UNCHANGED = 255  # the palette index of an unchanged pixel (frames have 255 colours)
    LONGEST_MS = 655_350  # a GIF frame's longest delay (16 bits of 10 ms)

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.frame_ms = path, round(1000 / fps)
        self.shown = None  # the picture the GIF shows so far (RGBA rows)
        self.waiting = None  # the last frame (its rectangle quantized, where it goes)
        self.waiting_ms = 0
        path.write_bytes(b"")  # a stale file of that name (a pid used again) goes

    def add(self, rgba, now: float) -> None:
        from PIL import GifImagePlugin, Image

        differs = None if self.shown is None else _pixels(self.shown) != _pixels(rgba)
        box = _changed(differs, rgba.shape)
        if box is None:
            self.waiting_ms += self.frame_ms
            return
        part = Image.fromarray(rgba).crop(box).convert("RGB")
        picture = part.quantize(self.UNCHANGED, method=Image.Quantize.FASTOCTREE)
        colours = picture.getpalette()[: 3 * self.UNCHANGED]
        picture.putpalette(colours + [0] * (3 * (self.UNCHANGED + 1) - len(colours)))
        if differs is None:  # the screen (its size), looping for ever
            header, _ = GifImagePlugin.getheader(picture, info={"loop": 0})
            self._append(header)
        else:
            left, top, right, bottom = box
            same = ~differs[top:bottom, left:right]
            picture.paste(self.UNCHANGED, mask=Image.fromarray(same))
        self._write_waiting()
        self.waiting, self.waiting_ms = (picture, box[:2], differs is not None), self.frame_ms
        self.shown = rgba.copy()

    def close(self) -> None:
        self._write_waiting()
        self._append([b";"])  # the trailer

    def _write_waiting(self) -> None:
        """The waiting frame; held longer than a GIF's frame can last, then a frame of
        one unchanged pixel as often as it takes."""
        from PIL import GifImagePlugin, Image

        if self.waiting is None:
            return
        (picture, offset, over), left_ms = self.waiting, self.waiting_ms
        while left_ms > 0:
            options = {"duration": min(left_ms, self.LONGEST_MS), "include_color_table": True}
            if over:  # drawn over the frame before
                options["transparency"] = self.UNCHANGED
            self._append(GifImagePlugin.getdata(picture, offset, **options))
            left_ms -= options["duration"]
            picture, offset, over = Image.new("P", (1, 1), self.UNCHANGED), (0, 0), True
        self.waiting = None

    def _append(self, chunks: list[bytes]) -> None:
        """Opened for each frame: an interrupted render leaves no file open."""
        with open(self.path, "ab") as file:
            file.writelines(chunks)


def _changed(differs, shape) -> tuple[int, int, int, int] | None:
    """The smallest rectangle (left, top, right, bottom) holding every pixel that
    ``differs`` (a picture of ``shape``; all of it if ``differs`` is None); None if none
    does."""
    if differs is None:
        return 0, 0, shape[1], shape[0]
    rows, columns = np.flatnonzero(differs.any(axis=1)), np.flatnonzero(differs.any(axis=0))
    if not len(rows):
        return None
    return int(columns[0]), int(rows[0]), int(columns[-1]) + 1, int(rows[-1]) + 1


def _pixels(rgba) -> np.ndarray:
    """An RGBA picture's pixels, each as one number (compared at once, not by channel)."""
    return np.ascontiguousarray(rgba, dtype=np.uint8).view(np.uint32)[..., 0]


class _Mp4:
    """H.264 through imageio-ffmpeg (its ffmpeg, or the system's), frames piped in."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps, self.encoder = path, fps, None

    def add(self, rgba, now: float) -> None:
        if self.encoder is None:
            import imageio_ffmpeg

            height, width = rgba.shape[:2]
            self.encoder = imageio_ffmpeg.write_frames(
                str(self.path), (width, height), pix_fmt_in="rgba", fps=self.fps,
                codec="libx264", macro_block_size=2, ffmpeg_log_level="error",
                output_params=["-f", "mp4"],
            )  # fmt: skip
            self.encoder.send(None)
        self.encoder.send(rgba.tobytes())

    def close(self) -> None:
        self.encoder.close()


class _Still:
    """One PNG: the last frame added (a still of the run at ``--to``)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.picture = path, None

    def add(self, rgba, now: float) -> None:
        self.picture = rgba

    def close(self) -> None:
        from PIL import Image

        Image.fromarray(self.picture).save(self.path, format="PNG")


class _Folder:
    """A PNG per frame and ``times.json``: each file's emulated time."""

    def __init__(self, path: Path, fps: float) -> None:
        path.mkdir()
        self.path, self.index = path, []

    def add(self, rgba, now: float) -> None:
        from PIL import Image

        name = f"frame_{len(self.index) + 1:05d}.png"
        Image.fromarray(rgba).save(self.path / name)
        self.index.append({"file": name, "t_s": now})

    def close(self) -> None:
        (self.path / "times.json").write_text(json.dumps(self.index, indent=1) + "\n")


def _mp4_encoder(out: Path) -> None:
    """Refuse an MP4 before anything is read if no ffmpeg can be had."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        raise AnimationError(
            f"-o: {out}: an MP4 needs ffmpeg through the imageio-ffmpeg package "
            "(pip install 'wsan-nav[video]'); a .gif or a folder of PNGs needs nothing more"
        ) from None


#: output kind (a suffix, or a folder) -> its writer
WRITERS = {".gif": _Gif, ".mp4": _Mp4, STILL: _Still, FOLDER: _Folder}
