"""``wsan trace animate``: the pictures show what the trace carried, checked pixel by
pixel against the trace read on its own (python-can's ``LogReader``, cantools over
``dbc/wsan.dbc``): each node's colour is the level of its last LEVEL frame, a
phase's triplet is ringed while B's announcement stands, the path runs along the
scenario's, a crashed node is greyed from its crash on; bad input is refused in one
line, and nothing is left behind by a refusal or an interrupt."""

from __future__ import annotations

import bisect
import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.colors import to_rgba
from PIL import Image, ImageSequence

from tests.conftest import run_main, wsan
from wsan_nav.bus.trace import TRACE_EPOCH_S
from wsan_nav.tools.cli import main
from wsan_nav.tools.view.fields import field_of_scenario
from wsan_nav.tools.view.figure import DOWN_COLOUR, ROLE_COLOURS, UNKNOWN_COLOUR, MissionFigure

DBC = Path(__file__).resolve().parents[1] / "dbc" / "wsan.dbc"
TYPE_BITS = 0x1FFE0000  # an id's message type; the low 17 bits are its sender
SENDER_BITS = 0x1FFFF
PATH_COLOUR = "#ff7f0e"  # the UGV's path line
SMALL = ["--nodes", "60", "--seed", "3", "--resample"]
CLEAR_PX = 12  # no other marker's centre this near (a node's marker: 7 px across)
RING_PX = 70  # nor a triplet member (its ring, 20 px across; its label, to one side)


def _rgb(colour) -> np.ndarray:
    return np.round(np.array(to_rgba(colour)[:3]) * 255)


def _level_rgb(level: int, top: int) -> np.ndarray:
    return np.round(np.array(colormaps["viridis"](level / top)[:3]) * 255)


def _image(path: Path) -> np.ndarray:
    with Image.open(path) as picture:
        return np.asarray(picture.convert("RGB")).astype(int)


def _near(pixel, colour, tolerance: int) -> bool:
    return bool(np.abs(np.asarray(pixel, dtype=int) - colour).max() <= tolerance)


class Reference:
    """A trace as read without the project: every frame decoded by the DBC."""

    def __init__(self, trace: Path) -> None:
        database = cantools.database.load_file(str(DBC), frame_id_mask=TYPE_BITS, strict=True)
        self.frames = []  # (s, message name, sender, signals, sent by the UGV)
        with can.LogReader(str(trace)) as reader:
            for message in reader:
                frame = database.get_message_by_frame_id(message.arbitration_id)
                signals = frame.decode(message.data, decode_choices=False)
                sender = message.arbitration_id & SENDER_BITS
                when = round(message.timestamp - TRACE_EPOCH_S, 6)  # the file stamps from it, in us
                self.frames.append((when, frame.name, sender, signals, "UGV" in frame.senders))
        self.levels: dict[int, tuple[list[float], list[int]]] = {}
        for when, name, sender, signals, _ in self.frames:
            if name == "LEVEL":
                times, levels = self.levels.setdefault(sender, ([], []))
                times.append(when)
                levels.append(signals["Level"])
        self.ugv_first = min(when for when, *_, by_ugv in self.frames if by_ugv)
        self.flood_end = max(
            when for when, name, *_ in self.frames if name == "LEVEL" and when < self.ugv_first
        )
        self.top = max(levels[-1] for _, levels in self.levels.values())  # the final levels'
        self.last = self.frames[-1][0]

    def level_at(self, node: int, when: float) -> int | None:
        """The Level of the node's last LEVEL frame at or before ``when`` (None: none)."""
        times, levels = self.levels.get(node, ([], []))
        index = bisect.bisect_right(times, when)
        return levels[index - 1] if index else None

    def named(self, name: str) -> list[tuple[float, int, dict]]:
        return [(when, sender, signals) for when, n, sender, signals, _ in self.frames if n == name]


def _navigate(folder: Path, name: str, *options: str) -> tuple[Path, Path]:
    trace, scenario = folder / f"{name}.log", folder / f"{name}.json"
    with contextlib.redirect_stdout(io.StringIO()):
        status = main(
            ["navigate", *options, "--trace", str(trace), "--scenario-out", str(scenario)]
        )
    assert status == 0
    return trace, scenario


def _animate(trace: Path, scenario: Path, out: Path, *options: str) -> Path:
    with contextlib.redirect_stdout(io.StringIO()):
        status = main(
            ["trace", "animate", str(trace), "--scenario", str(scenario), "-o", str(out), *options]
        )
    assert status == 0
    return out


def _times(folder: Path) -> list[dict]:
    return json.loads((folder / "times.json").read_text())


def _pixels(scenario: Path) -> tuple[np.ndarray, np.ndarray]:
    """Every device's centre in a frame (column, row), and the affine map from field
    coordinates to the frame's pixels (for the path, which is no device)."""
    field = field_of_scenario(scenario)
    pixels = MissionFigure(field).pixels()  # asked before any frame is drawn
    design = np.column_stack([field.positions, np.ones(len(field.positions))])
    affine = np.linalg.lstsq(design, pixels, rcond=None)[0]
    return pixels, affine


def _to_pixels(points, affine) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    return np.column_stack([points, np.ones(len(points))]) @ affine


def _dense(polyline: np.ndarray) -> np.ndarray:
    """Points along a polyline (pixels) at most a pixel apart."""
    parts = [polyline[:1]]
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        count = max(1, int(np.ceil(np.hypot(*(b - a)))))
        parts.append(a + (b - a) * np.linspace(0, 1, count + 1)[1:, None])
    return np.concatenate(parts)


def _clear(pixels: np.ndarray, nodes, avoid=(), avoid_px: float = CLEAR_PX) -> list[int]:
    """The nodes whose centre no other device's marker comes near, nor ``avoid``."""
    avoid = np.asarray(avoid, dtype=float).reshape(-1, 2)
    kept = []
    for node in nodes:
        others = np.delete(pixels, node, axis=0)
        if np.hypot(*(others - pixels[node]).T).min() <= CLEAR_PX:
            continue
        if len(avoid) and np.hypot(*(avoid - pixels[node]).T).min() <= avoid_px:
            continue
        kept.append(node)
    return kept


def _at(image: np.ndarray, pixel) -> np.ndarray:
    """The image's pixel that holds the point ``pixel`` (column, row)."""
    return image[int(pixel[1]), int(pixel[0])]


# the runs, each made once


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("animate")


@pytest.fixture(scope="module")
def small(runs):
    return _navigate(runs, "small", *SMALL)


@pytest.fixture(scope="module")
def default(runs):
    return _navigate(runs, "default")


@pytest.fixture(scope="module")
def flood_frames(small, runs) -> Path:
    """The small run's flood, to a folder: from the first frame to just after the last
    LEVEL before the UGV spoke."""
    reference = Reference(small[0])
    end = reference.flood_end + 0.005
    assert end < reference.ugv_first
    return _animate(*small, runs / "flood", "--from", "0", "--to", repr(end))


@pytest.fixture(scope="module")
def default_gif(default, runs) -> Path:
    return _animate(*default, runs / "default.gif")


@pytest.fixture(scope="module")
def default_frames(default, runs) -> Path:
    return _animate(*default, runs / "default_frames")


@pytest.fixture(scope="module")
def crash(small, runs):
    """The small run with a node crashed at 300 ms: one far from every other marker,
    the path and every triplet (the fault-free run's and the crashed run's)."""
    pixels, affine = _pixels(small[1])

    def covered(scenario: Path) -> tuple[np.ndarray, np.ndarray]:
        navigation = json.loads(scenario.read_text())["navigation"]
        path = _dense(_to_pixels(navigation["path"], affine))
        members = [t[r] for t in navigation["triplets"] for r in "ABC" if t.get(r) is not None]
        return path, pixels[members]

    path, members = covered(small[1])
    field_nodes = len(json.loads(small[1].read_text())["nodes"])
    nodes = _clear(pixels, range(field_nodes), path, 2 * CLEAR_PX)
    [node, *_] = _clear(pixels, nodes, members, RING_PX)
    trace, scenario = _navigate(runs, "crash", *SMALL, "--fail", f"crash:{node}@300ms")
    path, members = covered(scenario)
    assert _clear(pixels, [node], path, 2 * CLEAR_PX) == [node]
    assert _clear(pixels, [node], members, RING_PX) == [node]
    [(when, _, event)] = Reference(trace).named("SIM_EVENT")
    until = runs / "crash_until"  # frames 10 ms apart, the last at the crash itself
    _animate(
        trace, scenario, until, "--from", repr(when - 0.045), "--to", repr(when), "--speed", "0.1"
    )
    after = runs / "crash_after"  # from the crash to the run's end
    _animate(trace, scenario, after, "--from", repr(when), "--speed", "5")
    return trace, scenario, node, when, event, until, after


# 1. colours


def test_node_colours_follow_the_levels_of_the_traces_level_frames(small, flood_frames):
    trace, scenario = small
    reference = Reference(trace)
    final = [node.get("level") for node in json.loads(scenario.read_text())["nodes"]]
    assert reference.top == max(level for level in final if level is not None)  # the scale's top
    times = _times(flood_frames)
    assert len(times) >= 20 and times[0]["t_s"] == 0.0
    assert all(entry["t_s"] < reference.ugv_first for entry in times)  # no triplet, no move
    pixels, affine = _pixels(scenario)
    document = json.loads(scenario.read_text())
    start = _to_pixels(document["navigation"]["path"][:1], affine)
    nodes = _clear(pixels, range(len(document["nodes"])), start, 2 * CLEAR_PX)
    assert len(nodes) >= 30
    unknown, mismatches, seen = _rgb(UNKNOWN_COLOUR), [], {node: [] for node in nodes}
    grey_counts = []
    for entry in times:
        image = _image(flood_frames / entry["file"])
        grey = 0
        for node in nodes:
            level = reference.level_at(node, entry["t_s"])
            expected = unknown if level is None else _level_rgb(level, reference.top)
            got = _at(image, pixels[node])
            if not _near(got, expected, 1):
                mismatches.append((entry["t_s"], node, level, tuple(got), tuple(expected)))
            grey += _near(got, unknown, 1)
            seen[node].append(tuple(got))
        grey_counts.append(grey)
    assert mismatches == []
    # the flood seen spreading: fewer grey nodes frame by frame, none at its end
    assert grey_counts[0] >= 0.9 * len(nodes) and grey_counts[-1] == 0
    assert all(a >= b for a, b in zip(grey_counts, grey_counts[1:], strict=False))
    assert len(set(grey_counts)) >= 5
    # ... and nodes whose colour changed from one level's to another's (a shorter path)
    relevelled = [n for n, colours in seen.items() if len(set(colours) - {tuple(unknown)}) >= 2]
    assert relevelled


def _sectors(image: np.ndarray, pixel, colour: str, inner=5, outer=10, tolerance=20) -> int:
    """In how many of 8 sectors of the ring ``inner``..``outer`` px around ``pixel``
    some pixel has ``colour``: a ring around it shows in most, a label in few."""
    column, row = int(round(pixel[0])), int(round(pixel[1]))
    dy, dx = np.mgrid[-outer : outer + 1, -outer : outer + 1]
    patch = image[row - outer : row + outer + 1, column - outer : column + outer + 1]
    hit = (np.abs(patch - _rgb(colour)).max(axis=2) <= tolerance) & (
        (np.hypot(dx, dy) >= inner) & (np.hypot(dx, dy) <= outer)
    )
    return len(set((((np.arctan2(dy, dx)[hit] + np.pi) / (np.pi / 4)).astype(int) % 8).tolist()))


# 2. the default mission


def test_the_default_missions_gif_shows_the_flood_every_triplet_and_the_path(
    default, default_gif, default_frames
):
    trace, scenario = default
    reference = Reference(trace)
    times = _times(default_frames)
    pngs = [_image(default_frames / entry["file"]) for entry in times]
    with Image.open(default_gif) as gif:
        assert gif.format == "GIF" and gif.size == (880, 560)  # --dpi 80: 880x560
        assert gif.n_frames >= 50
        frames = [np.asarray(f.convert("RGB")).astype(int) for f in ImageSequence.Iterator(gif)]
        durations = [f.info["duration"] for f in ImageSequence.Iterator(gif)]
    # every frame rendered is in the GIF, in order (the last held: Pillow merges repeats)
    assert sum(durations) == len(times) * 100 and durations[-1] >= 1000  # the end held 1 s
    assert len(frames) >= len({entry["t_s"] for entry in times})
    for index, frame in enumerate(frames):
        assert np.abs(frame - pngs[index]).mean() < 3, index
    pixels, affine = _pixels(scenario)
    navigation = json.loads(scenario.read_text())["navigation"]
    start = _to_pixels(navigation["path"][:1], affine)
    n = len(json.loads(scenario.read_text())["nodes"])

    # the flood in the GIF: the nodes still grey are those that sent no LEVEL yet
    nodes = _clear(pixels, range(n), start, 2 * CLEAR_PX)
    assert len(nodes) >= 100
    grey = []
    for entry, frame in zip(times, frames, strict=False):
        if entry["t_s"] > reference.flood_end:
            break
        expected = {node for node in nodes if reference.level_at(node, entry["t_s"]) is None}
        shown = {node for node in nodes if _near(_at(frame, pixels[node]), _rgb(UNKNOWN_COLOUR), 8)}
        assert shown == expected, entry["t_s"]
        grey.append(len(shown))
    assert len(grey) >= 20 and grey[0] >= 0.9 * len(nodes) and grey[-1] == 0
    assert len(set(grey)) >= 10

    # every phase's triplet, ringed while it stands: from B's NB_IDS to the UGV's UGV_OFF
    announced = {
        signals["Phase"]: (when, b, signals) for when, b, signals in reference.named("NB_IDS")
    }
    ended = {signals["Phase"]: when for when, _, signals in reference.named("UGV_OFF")}
    triplets = navigation["triplets"]
    assert len(triplets) >= 10 and set(announced) == {t["phase"] for t in triplets}
    for triplet in triplets:
        begun, b, signals = announced[triplet["phase"]]
        assert (b, signals["NodeA"], signals["NodeC"]) == (triplet["B"], triplet["A"], triplet["C"])
        # (a phase lasts 0.18 s or more, frames are 0.1 s apart)
        during = [k for k, e in enumerate(times) if begun <= e["t_s"] < ended[triplet["phase"]]]
        assert during, triplet
        rings = [
            {role: _sectors(pngs[k], pixels[triplet[role]], ROLE_COLOURS[role]) for role in "ABC"}
            for k in during
        ]
        assert any(min(ring.values()) >= 5 for ring in rings), (triplet, rings)
        before = max(k for k, e in enumerate(times) if e["t_s"] < begun)
        assert _sectors(pngs[before], pixels[triplet["B"]], ROLE_COLOURS["B"]) < 3, triplet

    # ... and none once the UGV turned it off, until the next one stands
    gaps = 0
    for triplet, following in zip(triplets, [*triplets[1:], None], strict=True):
        until = announced[following["phase"]][0] if following else float("inf")
        members = {t[r] for t in (triplet, following or triplet) for r in "ABC"}
        for k, entry in enumerate(times):
            if ended[triplet["phase"]] <= entry["t_s"] < until:
                gaps += 1
                rings = {
                    (node, role): _sectors(pngs[k], pixels[node], colour)
                    for node in members
                    for role, colour in ROLE_COLOURS.items()
                }
                assert max(rings.values()) < 3, (entry, rings)
    assert gaps >= 5

    # the path, along the scenario's: drawn by the end, not at the start
    path = _to_pixels(navigation["path"], affine)
    middles = (path[1:] + path[:-1]) / 2
    assert len(middles) >= 100

    def drawn(image: np.ndarray, tolerance: int) -> float:
        hits = [
            (np.abs(image[int(r) - 1 : int(r) + 2, int(c) - 1 : int(c) + 2] - _rgb(PATH_COLOUR))
             .max(axis=2) <= tolerance).any()
            for c, r in middles
        ]  # fmt: skip
        return float(np.mean(hits))

    assert drawn(pngs[-1], 30) >= 0.9 and drawn(frames[-1], 40) >= 0.9
    assert drawn(pngs[0], 30) <= 0.05


# 3. a crash


def test_a_crashed_node_is_greyed_out_at_and_after_its_crash_and_not_before(crash):
    trace, scenario, node, when, event, until, after = crash
    reference = Reference(trace)
    database = cantools.database.load_file(str(DBC), strict=True)
    choices = database.get_message_by_name("SIM_EVENT").get_signal_by_name("Event").choices
    assert event["Node"] == node and choices[event["Event"]] == "CRASH"
    assert abs(when - 0.3) < 1e-9
    column, row = (int(v) for v in _pixels(scenario)[0][node])
    centre = np.s_[row - 1 : row + 2, column - 1 : column + 2]  # inside its marker (7 px)
    marker = np.s_[row - 3 : row + 4, column - 3 : column + 4]
    down = _rgb(DOWN_COLOUR)
    entries = [(until, e) for e in _times(until)] + [(after, e) for e in _times(after)]
    before = at = later = 0
    for folder, entry in entries:
        image = _image(folder / entry["file"])
        greyed = int((np.abs(image[marker] - down).max(axis=2) <= 3).sum())
        crossed = bool((image[centre].max(axis=2) < 60).any())  # the x's strokes cross there
        if entry["t_s"] < when:
            level = _level_rgb(reference.level_at(node, entry["t_s"]), reference.top)
            assert (np.abs(image[centre] - level).max(axis=2) <= 1).all(), entry
            assert greyed == 0 and not crossed, entry
            before += 1
        else:
            assert greyed >= 4 and crossed, (entry, greyed)
            at += entry["t_s"] == when
            later += entry["t_s"] > when
    assert before >= 4 and at >= 2 and later >= 3
    assert _times(after)[-1]["t_s"] == reference.last  # greyed to the run's end


# 4. hostile and extreme input


def _cut(trace: Path, folder: Path) -> Path:
    """The trace cut in the middle of a line, half way: no end record."""
    data = trace.read_bytes()
    cut = data.index(b"\n", len(data) // 2) - 5
    (folder / "cut.log").write_bytes(data[:cut])
    return folder / "cut.log"


def _names(line: str, *words: str) -> bool:
    """Whether ``line`` has each of ``words`` as a word of its own (``-o``, not the
    ``-o`` of ``pytest-of-root``)."""
    return all(re.search(rf"(?<![\w-]){re.escape(word)}(?![\w-])", line) for word in words)


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


T, S = "<trace>", "<scenario>"  # the small run's; "@name": a file of the test's folder
GIF = ["--scenario", S, "-o", "@r.gif"]
HOSTILE = {  # the command line after ``wsan trace animate``; what its error line names
    "unknown suffix": ([T, "--scenario", S, "-o", "@run.avi"], ["-o", "run.avi", "'.avi'"]),
    "a folder not empty": ([T, "--scenario", S, "-o", "@full"], ["-o", "full", "not empty"]),
    "a file for a folder": ([T, "--scenario", S, "-o", "@afile"], ["-o", "afile", "folder"]),
    "no parent folder": ([T, "--scenario", S, "-o", "@no/r.gif"], ["-o", "r.gif", "exist"]),
    "no trace": (["@none.log", *GIF], ["none.log"]),
    "a folder for a trace": (["@full", *GIF], ["full"]),
    "no scenario": ([T, "--scenario", "@none.json", "-o", "@r.gif"], ["none.json"]),
    "scenario not JSON": ([T, "--scenario", T, "-o", "@r.gif"], ["small.log", "JSON"]),
    "scenario of another format": ([T, "--scenario", "@mission.json", "-o", "@r.gif"], ["mission"]),
    "scenario of a former version": ([T, "--scenario", "@old.json", "-o", "@r.gif"], ["old.json"]),
    "--from after --to": ([T, *GIF, "--from", "0.5", "--to", "0.2"], ["--from", "--to"]),
    "--from past the end": ([T, *GIF, "--from", "1e6"], ["--from"]),
    "--speed 1e-9": ([T, *GIF, "--speed", "1e-9"], ["--speed"]),
    "--fps 0": ([T, *GIF, "--fps", "0"], ["--fps"]),
    "--fps 1000": ([T, *GIF, "--fps", "1000"], ["--fps"]),
    "--fps nan": ([T, *GIF, "--fps", "nan"], ["--fps"]),
    "--dpi 5": ([T, *GIF, "--dpi", "5"], ["--dpi"]),
    "garbage trace": (["@garbage.log", *GIF], ["garbage.log"]),
    "empty trace": (["@empty.log", *GIF], ["empty.log"]),
}


@pytest.mark.parametrize("case", HOSTILE)
def test_hostile_input_is_refused_in_one_line_and_leaves_nothing(case, small, tmp_path, capsys):
    trace, scenario = small
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "kept.txt").write_text("mine\n")
    (tmp_path / "afile").write_text("mine\n")
    (tmp_path / "mission.json").write_text(
        json.dumps({"format": {"name": "wsan-nav mission", "version": 1}})
    )
    old = json.loads(scenario.read_text())
    old["format"]["version"] -= 1
    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "garbage.log").write_bytes(b"(0.1) net0 zz#\n\x00\xffnot a frame\n" * 50)
    (tmp_path / "empty.log").write_bytes(b"")
    before = _files(tmp_path)
    words, needles = HOSTILE[case]
    named = {T: trace, S: scenario}
    argv = [named.get(w, tmp_path / w[1:] if w.startswith("@") else w) for w in words]
    status, out, err = run_main(["trace", "animate", *argv], capsys)
    assert status == 2, (out, err)
    assert out == "" and "Traceback" not in err
    [line] = err.strip().splitlines()
    assert line.startswith("wsan trace") and "error" in line
    assert _names(line, *needles), line
    assert _files(tmp_path) == before  # no output, no partial file
    assert not list(trace.parent.glob("*partial*"))


@pytest.mark.parametrize("shown", ["all", "the start"])
def test_a_trace_cut_short_renders_exits_1_and_says_incomplete(shown, small, tmp_path, capsys):
    trace, scenario = small
    cut, out = _cut(trace, tmp_path), tmp_path / "cut.gif"
    options = ["--speed", "5"] if shown == "all" else ["--to", "0.05"]  # its end not shown
    argv = ["trace", "animate", cut, "--scenario", scenario, "-o", out, "--dpi", "20", *options]
    status, stdout, err = run_main(argv, capsys)
    assert status == 1, err
    assert "incomplete" in err and "Traceback" not in err
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.n_frames > 1
    assert _files(tmp_path) == ["cut.gif", "cut.log"]


# 5. interrupted


@pytest.mark.parametrize(
    ("signum", "name"),
    [(signal.SIGINT, "frames"), (signal.SIGTERM, "run.mp4"), (signal.SIGTERM, "run.gif")],
)
def test_an_interrupted_render_leaves_no_output_and_no_partial(signum, name, small, tmp_path):
    trace, scenario = small  # --speed 0.01: some 3,300 frames, minutes of rendering
    out = tmp_path / name
    child = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "trace", "animate", str(trace)]
        + ["--scenario", str(scenario), "-o", str(out), "--speed", "0.01"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # under way: its partial output holds frames
            partial = list(tmp_path.glob("*partial*"))
            if partial and _holds_frames(partial[0]):
                break
            assert child.poll() is None, child.communicate()
            time.sleep(0.05)
        else:
            pytest.fail("no partial output within 60 s")
        child.send_signal(signum)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 128 + signum, err
    *before, line = err.strip().splitlines()
    assert "interrupted" in line and "Traceback" not in err
    # ffmpeg (on the inherited stderr) may complain of a frame the interrupt cut short:
    # imageio-ffmpeg closes its input before it kills it; nothing else may be said
    assert all(ffmpeg.startswith("[") for ffmpeg in before), err
    staged = partial[0].name
    deadline = time.monotonic() + 5  # nothing writes it any more (an encoder left behind)
    while _writing(staged) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _writing(staged)
    assert _files(tmp_path) == []


def _holds_frames(partial: Path) -> bool:
    if partial.is_dir():
        return len(list(partial.iterdir())) >= 3
    return partial.is_file() and partial.stat().st_size > 0


def _writing(name: str) -> list[int]:
    """Processes whose command line names ``name`` (ffmpeg names its output)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            with contextlib.suppress(OSError):
                if name.encode() in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
    return found


# 6. determinism


def test_renders_of_one_trace_are_byte_identical(small, flood_frames, runs):
    trace, scenario = small
    once = _animate(trace, scenario, runs / "once.gif")
    again = runs / "again.gif"  # in another interpreter (another hash seed)
    done = wsan("trace", "animate", str(trace), "--scenario", str(scenario), "-o", str(again))
    assert done.returncode == 0, done.stderr
    assert again.read_bytes() == once.read_bytes()
    with Image.open(again) as gif:
        assert gif.n_frames >= 30
    options = ["--from", "0", "--to", repr(Reference(small[0]).flood_end + 0.005)]
    frames = _animate(*small, runs / "flood_again", *options)
    assert _files(frames) == _files(flood_frames) and len(_files(frames)) >= 21
    for name in _files(frames):
        assert (frames / name).read_bytes() == (flood_frames / name).read_bytes(), name


# 7. MP4


def test_an_mp4_holds_every_frame_in_order(small, flood_frames, runs):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    options = ["--from", "0", "--to", repr(Reference(small[0]).flood_end + 0.005)]
    out = _animate(*small, runs / "flood.mp4", *options)
    data = out.read_bytes()
    assert len(data) > 1000 and data[4:8] == b"ftyp"
    times = _times(flood_frames)
    reader = imageio_ffmpeg.read_frames(str(out))
    width, height = next(reader)["size"]
    assert (width, height) == (880, 560)
    frames = [np.frombuffer(f, np.uint8).reshape(height, width, 3).astype(int) for f in reader]
    assert len(frames) == len(times)
    picks = [0, len(times) // 3, len(times) - 1]
    pngs = {k: _image(flood_frames / times[k]["file"]) for k in picks}
    for k in picks:  # each frame nearest its own PNG (H.264 is lossy)
        error = {j: np.abs(frames[k] - pngs[j]).mean() for j in picks}
        assert min(error, key=error.get) == k and error[k] < 2, error


def test_an_mp4_without_imageio_ffmpeg_is_refused_in_one_line(small, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    trace, scenario = small
    argv = ["trace", "animate", trace, "--scenario", scenario, "-o", tmp_path / "run.mp4"]
    status, out, err = run_main(argv, capsys)
    assert status == 2 and out == ""
    [line] = err.strip().splitlines()
    assert _names(line, "-o", "run.mp4", "imageio-ffmpeg") and "Traceback" not in err
    assert _files(tmp_path) == []


# 8. help


HELP = """
import contextlib, io, json, sys
from wsan_nav.tools.cli import main
report = {}
for words in (["trace"], ["trace", "animate"]):
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        try:
            main([*words, "--help"])
        except SystemExit as stop:
            status = stop.code
    heavy = ("matplotlib", "PIL", "numpy", "imageio_ffmpeg", "can", "cantools")
    report[" ".join(words)] = {
        "status": status,
        "help": text.getvalue(),
        "imported": [m for m in sys.modules if m.split(".")[0] in heavy
                     or m.startswith("wsan_nav.tools.view")],
    }
print(json.dumps(report))
"""


def test_the_helps_import_no_matplotlib():
    done = subprocess.run(
        [sys.executable, "-c", HELP], capture_output=True, text=True, timeout=60, check=True
    )
    report = json.loads(done.stdout)
    assert report["trace"]["status"] == 0 and "animate" in report["trace"]["help"]
    animate = report["trace animate"]
    assert animate["status"] == 0 and "--flood-speed" in animate["help"]
    assert report["trace"]["imported"] == [] and animate["imported"] == []
