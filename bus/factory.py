"""Open python-can buses from configuration.

The interface and channel come from the caller, else from python-can's own
configuration (``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_CONFIG``, ``~/.canrc``,
``can.ini``), else the defaults here.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from typing import Any

import can

DEFAULT_INTERFACE = "radio"
#: In-process interfaces: without a channel, each run gets a private one.
IN_PROCESS_INTERFACES = frozenset({"virtual", "radio"})
#: Interfaces that take python-can's ``preserve_timestamps`` option, so frames carry
#: the emulation's clock instead of the host's.
TIMESTAMPING_INTERFACES = frozenset({"virtual", "radio"})
_channel_counter = itertools.count()


@dataclass(frozen=True)
class BusConfig:
    """Where the network lives: a python-can interface, a channel, extra options."""

    interface: str
    channel: Any
    options: dict[str, Any] = field(default_factory=dict)

    def open(self, **overrides: Any) -> can.BusABC:
        """Open one bus on this channel (``overrides`` replace options).

        Where the interface allows it, frames keep the timestamp their sender gave
        them (the emulation's clock). python-can's configuration was read once, when
        this one was resolved: ``can.Bus`` would read its files again for every bus
        (two thirds of building a 1,600-node network).
        """
        kwargs = {**self.options, **overrides}
        if self.interface in TIMESTAMPING_INTERFACES:
            kwargs.setdefault("preserve_timestamps", True)
        return can.Bus(interface=self.interface, channel=self.channel, ignore_config=True, **kwargs)

    def with_channel(self, channel: Any) -> BusConfig:
        """The same interface and options on another channel."""
        return BusConfig(self.interface, channel, dict(self.options))


def resolve_bus_config(
    interface: str | None = None, channel: Any = None, **options: Any
) -> BusConfig:
    """Merge explicit settings with python-can's configuration sources.

    An unknown interface raises ``can.CanInterfaceNotImplementedError``. With the
    ``virtual`` interface and no channel, a channel private to this process is made up,
    so that two missions never hear each other.
    """
    given = {"interface": interface, "channel": channel, **options}
    given = {key: value for key, value in given.items() if value is not None}
    if "interface" not in given and not _configured_interface():
        given["interface"] = DEFAULT_INTERFACE
    config = dict(can.util.load_config(config=given))
    interface = config.pop("interface")
    channel = config.pop("channel", None)
    if channel is None:
        if interface not in IN_PROCESS_INTERFACES:
            raise ValueError(f"interface {interface!r} needs a channel (--channel)")
        channel = f"wsan-{os.getpid()}-{next(_channel_counter)}"
    return BusConfig(interface, channel, config)


def _configured_interface() -> str | None:
    """The interface python-can's own configuration names, if any."""
    for source in (
        can.rc,
        can.util.load_environment_config(),
        can.util.load_file_config(),
    ):
        name = source.get("interface") or source.get("bustype")
        if name:
            return str(name)
    return None
