"""The bus factory honours explicit options, python-can's environment and config file."""

from __future__ import annotations

import can
import pytest

from wsan_nav.bus.factory import resolve_bus_config


@pytest.fixture(autouse=True)
def _clean_can_env(monkeypatch, tmp_path):
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc of the machine
    monkeypatch.chdir(tmp_path)  # no can.ini of the project


def test_default_is_a_private_radio_channel():
    first, second = resolve_bus_config(), resolve_bus_config()
    assert first.interface == "radio" and first.channel != second.channel
    assert resolve_bus_config("virtual").channel != resolve_bus_config("virtual").channel


def test_explicit_options_win():
    config = resolve_bus_config("virtual", "mine")
    assert (config.interface, config.channel) == ("virtual", "mine")
    bus = config.open()
    try:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus)
    finally:
        bus.shutdown()


def test_environment_variables_are_honoured(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    config = resolve_bus_config()
    assert (config.interface, config.channel) == ("virtual", "from-env")


def test_config_file_is_honoured(tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    config = resolve_bus_config()
    assert config.channel == "from-file"


def test_unknown_interface_and_missing_channel():
    with pytest.raises(can.CanInterfaceNotImplementedError):
        resolve_bus_config("no_such_interface")
    with pytest.raises(ValueError, match="needs a channel"):
        resolve_bus_config("socketcan")


def test_python_can_s_configuration_is_read_once_per_network_and_still_applies(
    tmp_path, monkeypatch
):
    """A config file's option reaches every bus opened, read when the network's bus
    configuration is resolved, not once more per bus."""
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nreceive_own_messages = 1\n")
    reads = []
    load = can.util.load_config
    monkeypatch.setattr(can.util, "load_config", lambda *a, **k: reads.append(1) or load(*a, **k))
    config = resolve_bus_config(channel="own")
    buses = [config.open() for _ in range(5)]
    try:
        buses[0].send(can.Message(arbitration_id=1, data=b"x"))
        assert buses[0].recv(1.0) is not None  # receive_own_messages from the file
        assert len(reads) == 1
    finally:
        for bus in buses:
            bus.shutdown()
