"""A live view of a run: a ``MissionState`` fed from tapped buses as frames come, and a
small web page on 127.0.0.1 that shows it (``wsan watch``, ``wsan navigate --watch``).

Why a web page and not a matplotlib window: it needs no GUI toolkit or display (the
rehearsal machines here, CI and a board's test rig over SSH have none; a browser
anywhere opens the page through a forwarded port), and a request is served from the
latest state, so drawing can never hold frames up. Every frame is applied as it is
read (an O(1) step per frame, so the view's levels, triplet and path are exact);
pictures are drawn only when the page asks for one, at most ``fps`` a second, always
of the newest state: a picture that cannot be drawn in time is skipped, never queued.
The page asks for the next picture only once the last one arrived. matplotlib is
imported at the first picture, so a viewer listens (and a rehearsal powers on) at once.
"""

from __future__ import annotations

import io
import json
import sys
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING

import can

from wsan_nav.bus.channels import SIMULATION
from wsan_nav.bus.trace import Taps, TraceFrame
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.records import Record, decode
from wsan_nav.tools.view.state import Field, MissionState

if TYPE_CHECKING:
    from wsan_nav.tools.view.figure import MissionFigure

_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>wsan watch</title></head>
<body style="margin:0;font-family:sans-serif">
<img id="view" src="frame.png" alt="the run" style="max-width:100%">
<script>
const view = document.getElementById("view");
const next = () => setTimeout(() => { view.src = "frame.png?" + Date.now(); }, PERIOD_MS);
view.onload = next;
view.onerror = () => setTimeout(next, 1000);
</script>
</body></html>
"""


class LiveView:
    """The newest state of a run, from taps (``tap``) read by ``poll``.

    ``pace``: in one process, ``poll`` (the runtime's observer) holds the emulation
    back to ``pace`` emulated seconds per wall-clock second, so that a person can
    follow a run that would be over in a blink; the emulated clock, and so the run,
    does not change."""

    def __init__(
        self,
        field: Field,
        clock: Callable[[], float] | None = None,
        observe: Callable[[can.Message], object] | None = None,
        fps: float = 4.0,
        pace: float | None = None,
    ) -> None:
        self.state = MissionState(field)
        self.taps = Taps(clock, observe)
        self.fps = fps
        self.pictures = 0  # pictures drawn
        self.problems = 0  # frames that are not ours (counted, not drawn)
        self._pace = pace
        self._began: float | None = None
        self._codec = Codec()
        self._lock = threading.Lock()
        self._figure: MissionFigure | None = None  # made at the first picture (matplotlib)
        self._png: bytes | None = None
        self._drawn_at = -1.0
        self._drawn_frames = -1

    def tap(self, bus: can.BusABC, label: str) -> None:
        self.taps.tap(bus, label)

    def poll(self, wait_s: float = 0.0) -> None:
        """Apply every frame the taps hold now, after waiting up to ``wait_s`` for one
        (then, with ``pace``, wait for the wall clock to catch up with the newest)."""
        batch = self.taps.take(wait_s)
        with self._lock:
            for stamp, label, message in batch:
                self._apply(stamp, label, message)
        if self._pace is not None and batch:
            self._hold_back(batch[-1][0])

    def event(self, can_id: int, data: bytes, timestamp: float) -> None:
        """A simulation event of the run (a node fault injected in this process)."""
        message = can.Message(arbitration_id=can_id, data=data, is_extended_id=True)
        with self._lock:
            self._apply(timestamp, SIMULATION, message)

    def close(self) -> None:
        self.taps.shut()

    def start_at(self, point: tuple[float, float]) -> None:
        """Where the UGV starts, once the run chose it (its default start needs the
        levels): no frame says where the UGV is, only where it moves."""
        with self._lock:
            if not self.state.path:
                self.state.path.append(tuple(point))

    def _apply(self, stamp: float, label: str, message: can.Message) -> None:
        frame = TraceFrame(
            self.state.frames + self.problems + 1,
            stamp,
            label,
            message.arbitration_id,
            message.is_extended_id,
            bytes(message.data),
            message.is_remote_frame,
            message.is_error_frame,
        )
        record = decode(frame, self._codec)
        if isinstance(record, Record):
            self.state.apply(record)
        else:
            self.problems += 1

    def _hold_back(self, emulated_s: float) -> None:
        now = time.monotonic()
        if self._began is None:
            self._began = now - emulated_s / self._pace
        ahead = self._began + emulated_s / self._pace - now
        if ahead > 0:
            time.sleep(ahead)

    def png(self) -> bytes:
        """The newest state as a PNG: drawn again only if frames came since the last
        picture and 1/fps has passed; else the last picture."""
        with self._lock:
            fresh = time.monotonic() - self._drawn_at < 1.0 / self.fps
            if self._png is not None and (fresh or self._drawn_frames == self.state.frames):
                return self._png
            if self._figure is None:
                from wsan_nav.tools.view.figure import MissionFigure

                self._figure = MissionFigure(self.state.field)
            self._figure.follow(self.state)
            self._figure.draw(self.state)
            self._drawn_at, self._drawn_frames = time.monotonic(), self.state.frames
            image = self._figure.image().copy()
        self._png = _encode(image)
        self.pictures += 1
        return self._png

    def summary(self) -> dict:
        """The state in numbers (``/state.json``): what the picture shows."""
        with self._lock:
            state = self.state
            triplet = state.triplet
            return {
                "time_s": state.time_s,
                "frames": state.frames,
                "problems": self.problems,
                "levels": [int(level) if level >= 0 else None for level in state.levels],
                "down": sorted(state.down),
                "phases": state.phases,
                "triplet": None
                if triplet is None
                else {role: node for role, (node, _) in triplet.members.items()},
                "path": [list(point) for point in state.path],
                "faults": [list(fault) for fault in state.faults],
                "pictures": self.pictures,
            }


def _encode(image) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def serve(view: LiveView, host: str, port: int) -> ThreadingHTTPServer:
    """Serve ``view`` on http://host:port/ from a daemon thread (``shutdown()`` ends it):
    ``/`` the page, ``/frame.png`` the newest picture, ``/state.json`` its numbers."""
    period_ms = round(1000 / view.fps)

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            path = self.path.split("?", 1)[0]
            if path == "/":
                page = _PAGE.replace("PERIOD_MS", str(period_ms))
                self._send("text/html; charset=utf-8", page.encode())
            elif path == "/frame.png":
                self._send("image/png", view.png())
            elif path == "/state.json":
                self._send("application/json", json.dumps(view.summary()).encode())
            else:
                self.send_error(HTTPStatus.NOT_FOUND)

        def _send(self, kind: str, body: bytes) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base's name
            pass  # a request per picture: not worth a line each

    server = _Server((host, port), Handler)
    try:
        threading.Thread(target=server.serve_forever, daemon=True, name="wsan-watch-http").start()
    except RuntimeError as error:  # "can't start new thread": the system's limit
        server.server_close()
        raise OSError(f"--watch: the system would not start the view's server ({error})") from None
    return server


class _Server(ThreadingHTTPServer):
    """A thread per request; a client that hangs up before its answer is all sent (a
    browser leaving the page, a picture no longer wanted) is no error of the view's."""

    daemon_threads = True

    def handle_error(self, request, client_address) -> None:
        if not isinstance(sys.exc_info()[1], ConnectionError):  # reset, broken pipe
            super().handle_error(request, client_address)
