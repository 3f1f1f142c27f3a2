"""How long the firmware waits for the radio: one profile per kind of clock.

On the emulated clock of the cooperative scheduler a hop takes 1-10 ms; on the wall
clock (threads, a rehearsal's programs) a frame crosses threads, sockets and servers,
so every window is wider. Node and controller configurations read them from here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Timing:
    """The waits of one clock kind (ms)."""

    hop_ms: int  # a node: how long one hop of a flood may take
    query_window_ms: int  # B: how long it collects its neighbours' NB_REPLY
    reply_window_ms: int  # the UGV: how long it collects LEVEL_REPLY
    ids_timeout_ms: int  # the UGV: how long it waits for B's NB_IDS
    actuation_settle_ms: int  # the UGV: from NB_IDS to its first reading
    adc_period_floor_ms: int  # the shortest listener sampling period the clock keeps up with
    lease_ms: int  # a member: off unless its B renews the actuation this often


#: runtime -> its timing (a rehearsal's programs run on the wall clock: "threads")
TIMING = {
    "sched": Timing(10, 30, 30, 80, 25, 1, 150),
    "threads": Timing(40, 250, 250, 1000, 150, 20, 1000),
}
WALL_CLOCK = "threads"  # the profile of every runtime on the wall clock
RUNTIMES = tuple(TIMING)  # the runtimes a mission runs on (``tools/network.py`` makes them)
