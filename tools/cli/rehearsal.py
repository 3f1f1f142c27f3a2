"""Options shared by the rehearsal programs ``wsan node|plant|ugv|hil``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.tools.cli.options import (
    MODE_OPTIONS,
    add_fault_options,
    check_run_outputs,
    mode_from_args,
    mode_options_given,
)

if TYPE_CHECKING:
    from wsan_nav.bus.factory import BusConfig
    from wsan_nav.tools.mission import Mission


def add_mission_option(parser: argparse.ArgumentParser) -> None:
    """--mission FILE (written by ``wsan hil --mission-out``), and the mode options of
    ``wsan navigate``, which must say what the file says."""
    parser.add_argument(
        "--mission", type=Path, required=True, metavar="FILE", help="the mission file (JSON)"
    )
    add_fault_options(parser)


def add_bus_options(parser: argparse.ArgumentParser, *channels: str) -> None:
    """--interface and one --NAME-channel option per channel this program uses."""
    group = parser.add_argument_group("bus")
    group.add_argument(
        "--interface", help="python-can interface, e.g. remote or socketcan (python-can config)"
    )
    helps = {
        "channel": "network channel, e.g. vcan0 or 127.0.0.1:54701",
        "radio-channel": "the UGV's radio channel, e.g. vcan1",
        "ugv-channel": "the UGV's internal channel (ADC, drive), e.g. vcan2",
    }
    for name in channels:
        group.add_argument(f"--{name}", required=True, help=helps[name])


def add_hold_option(parser: argparse.ArgumentParser) -> None:
    """--hold: wait for a line on stdin between "ready" and power-on (``wsan hil`` sends
    it once every program listens, so that none misses the first frames)."""
    parser.add_argument(
        "--hold", action="store_true", help="after 'ready', power on at a line on stdin"
    )


def hold_from_args(args: argparse.Namespace) -> Callable[[], object] | None:
    """What the program calls before power-on: read a line (--hold), or nothing."""
    return sys.stdin.readline if args.hold else None


def mission_from_args(args: argparse.Namespace) -> Mission:
    """The mission file the options name, checked as ``wsan hil`` checks it, after
    --report (before anything starts)."""
    from wsan_nav.tools.mission import check_rehearsable, load_mission

    check_run_outputs({"--report": args.report}, {"--mission": args.mission})
    mission = load_mission(args.mission)
    check_rehearsable(mission, str(args.mission))
    check_mode_agrees(args, mission)
    return mission


def check_mode_agrees(args: argparse.Namespace, mission: Mission) -> None:
    """Mode options given to one program of a rehearsal must say what its mission file
    says: every program reads its mode from that one file, so that all of them agree;
    a program that ran another mode than the others would make the rehearsal wrong."""
    wanted = mode_from_args(args)
    for option in mode_options_given(args):
        field, channel_fields = MODE_OPTIONS[option.removeprefix("--")]
        have, want = getattr(mission, field), wanted[field]
        if channel_fields:  # only what this option sets
            have = [getattr(have, name) for name in channel_fields]
            want = [getattr(want, name) for name in channel_fields]
            field = " and ".join(channel_fields)
        if have != want:
            raise ValueError(
                f"{option}: the mission file {args.mission} says {field} {_shown(have)}, "
                f"the options {_shown(want)}; every program takes its mode from the one "
                "file (make it with wsan hil --mission-out and these options)"
            )


def _shown(value: object) -> str:
    if isinstance(value, tuple):  # node faults, attacks: in order
        return f"[{', '.join(map(str, value))}]"
    if isinstance(value, list):
        return ",".join(f"{part:g}" for part in value)
    return str(value).lower()


def bus(args: argparse.Namespace, channel: str) -> BusConfig:
    """The bus of one channel option (e.g. ``"radio_channel"``): one that other
    programs can share (not ``virtual`` or ``radio``, which live in one process)."""
    from wsan_nav.bus.factory import IN_PROCESS_INTERFACES, resolve_bus_config

    config = resolve_bus_config(args.interface, getattr(args, channel))
    if config.interface in IN_PROCESS_INTERFACES:
        raise ValueError(
            f"interface {config.interface!r} lives inside one process: "
            "give --interface (e.g. socketcan or remote)"
        )
    return config


def status(word: str) -> None:
    """One progress word on stdout, flushed (``wsan hil`` reads it)."""
    print(word, flush=True)
