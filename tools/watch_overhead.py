"""What a live view costs the rehearsal it watches: the same mission rehearsed without
and with ``wsan hil --watch`` (its page asked for pictures at its frame rate throughout,
as a browser does), side by side::

    python -m wsan_nav.tools.watch_overhead               # 100 nodes, 2 rounds
    python -m wsan_nav.tools.watch_overhead --nodes 400 --rounds 3

Issue 16's goal: the rehearsal's result and timing are the same with the viewer as
without. The result (outcome, phases, steps, levels, triplets, path) must be equal; the
timing is the rehearsal's own, read from its trace in the rehearsal's time (the
master's): how long the flood and the navigation took, and the mean phase. The viewer's
start (an import of matplotlib before the field powers on) is in the wall time only.
It exits 1 if a result differs or the navigation takes more than ``GOAL`` times as long.
Rounds alternate (without, with, without, ...) so that a machine's drift hits both.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

GOAL = 1.15  # the watched navigation's time over the unwatched one's, at most
RESULT_KEYS = ("outcome", "phases", "steps", "final_levels", "triplets", "levels_match_bfs")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wsan_nav.tools.watch_overhead")
    parser.add_argument("--nodes", type=int, default=100, help="field size (100)")
    parser.add_argument("--seed", type=int, default=2, help="the mission's seed (2)")
    parser.add_argument("--rounds", type=int, default=2, help="rehearsals of each kind (2)")
    args = parser.parse_args(argv)
    if args.nodes < 10 or args.rounds < 1:
        parser.error("--nodes at least 10, --rounds at least 1")
    print(f"load average before: {_load()}")
    with tempfile.TemporaryDirectory(prefix="watch-overhead-") as folder:
        mission = Path(folder) / "mission.json"
        _wsan(
            "hil",
            "--nodes",
            str(args.nodes),
            "--seed",
            str(args.seed),
            "--resample",
            "--mission-out",
            str(mission),
        )
        runs: dict[bool, list[dict]] = {False: [], True: []}
        for round_ in range(args.rounds):
            for watched in (False, True):
                runs[watched].append(_rehearse(mission, Path(folder), round_, watched))
    print(f"load average after:  {_load()}")
    return _report(runs)


def _rehearse(mission: Path, folder: Path, round_: int, watched: bool) -> dict:
    trace = folder / f"{'watched' if watched else 'alone'}-{round_}.log"
    argv = ["hil", "--mission", str(mission), "--trace", str(trace), "--json"]
    poller = None
    if watched:
        port = _free_port()
        argv += ["--watch", f"127.0.0.1:{port}"]
        poller = _Poller(f"http://127.0.0.1:{port}/frame.png", fps=4.0)
    began = time.monotonic()
    summary = json.loads(_wsan(*argv))
    wall = time.monotonic() - began
    pictures = poller.stop() if poller is not None else 0
    scenario = json.loads(trace.with_suffix(".json").read_text())
    return {
        "summary": summary,
        "path": scenario["navigation"]["path"],
        "wall_s": wall,
        "pictures": pictures,
        **_spans(trace),
    }


def _spans(trace: Path) -> dict:
    """The rehearsal's own timing from its trace (rehearsal time, s): the flood (first
    to last LEVEL before the UGV speaks), the navigation (the UGV's first network frame
    to the last frame) and its mean phase (UGV_NB_ON to UGV_NB_ON)."""
    from wsan_nav.tools.trace.records import load

    records, _ = load(trace)
    ugv = [r for r in records if r.name.startswith("UGV_") and r.channel == "net"]
    start = ugv[0].timestamp
    levels = [r.timestamp for r in records if r.name.startswith("LEVEL") and r.timestamp < start]
    phases = sorted(
        {
            r.signals["Phase"]: r.timestamp for r in reversed(ugv) if r.name.startswith("UGV_NB_ON")
        }.values()
    )
    gaps = [b - a for a, b in zip(phases, phases[1:], strict=False)]
    return {
        "flood_s": levels[-1] - levels[0] if levels else 0.0,
        "navigation_s": records[-1].timestamp - start,
        "phase_s": statistics.mean(gaps) if gaps else 0.0,
    }


def _report(runs: dict[bool, list[dict]]) -> int:
    alone, watched = runs[False], runs[True]
    same = all(
        run["summary"][key] == alone[0]["summary"][key] and run["path"] == alone[0]["path"]
        for run in alone + watched
        for key in RESULT_KEYS
    )
    print(f"{'':22}{'alone':>10}{'watched':>10}{'ratio':>8}")
    ratios = {}
    for key, name in (
        ("wall_s", "wall time (s)"),
        ("flood_s", "flood (s)"),
        ("navigation_s", "navigation (s)"),
        ("phase_s", "mean phase (s)"),
    ):
        a, w = (statistics.median(run[key] for run in kind) for kind in (alone, watched))
        ratios[key] = w / a if a else float("nan")
        print(f"{name:22}{a:10.3f}{w:10.3f}{ratios[key]:8.3f}")
    print(f"pictures drawn while watched: {[run['pictures'] for run in watched]}")
    print(f"results the same with and without the viewer: {'yes' if same else 'NO'}")
    met = same and ratios["navigation_s"] <= GOAL
    print(
        f"{'MET' if met else 'MISSED'}: navigation with the viewer {ratios['navigation_s']:.3f}x "
        f"(goal at most {GOAL}x), results {'equal' if same else 'different'}"
    )
    return 0 if met else 1


class _Poller:
    """A browser's part: a picture at a time, the next one ``1/fps`` after the last."""

    def __init__(self, url: str, fps: float) -> None:
        self.url, self.period, self.pictures = url, 1.0 / fps, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            try:
                with urllib.request.urlopen(self.url, timeout=10) as reply:
                    reply.read()
                self.pictures += 1
            except OSError:
                continue  # not serving yet, or already stopped

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.pictures


def _wsan(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", *args], capture_output=True, text=True
    )
    if done.returncode != 0:
        sys.exit(f"wsan {args[0]} failed ({done.returncode}): {done.stderr.strip()[-500:]}")
    return done.stdout


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


if __name__ == "__main__":
    sys.exit(main())
