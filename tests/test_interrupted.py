"""A run interrupted while it records leaves its previous trace (or none) at the path,
and a partial file that every reader calls incomplete; a finished run is complete."""

from __future__ import annotations

import pytest

from wsan_nav.bus import runtime as runtime_module
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import partial_trace_path
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.trace.records import load
from wsan_nav.ugv.plant.deployment import random_deployment


def _deployment():
    return random_deployment(60, 300, 200, density=10, seed=2, resample=True)


def test_an_interrupted_run_keeps_the_previous_trace_and_leaves_a_partial(tmp_path, monkeypatch):
    trace = tmp_path / "run.log"
    trace.write_text("the previous run's trace\n")
    calls = []
    real_run = runtime_module.CooperativeScheduler.run

    def interrupted(self, until, time_limit_ms):
        calls.append(1)
        if len(calls) == 2:  # Algorithm 1 done, the UGV under way: Ctrl-C
            raise KeyboardInterrupt
        return real_run(self, until, time_limit_ms)

    monkeypatch.setattr(runtime_module.CooperativeScheduler, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_navigation(_deployment(), resolve_bus_config(), "sched", 2, trace_path=trace)
    assert trace.read_text() == "the previous run's trace\n"
    partial = partial_trace_path(trace)
    records, problems = load(partial)
    assert records and any(p.message.startswith("incomplete trace") for p in problems)


def test_a_finished_run_leaves_a_complete_trace_and_no_partial(tmp_path):
    trace = tmp_path / "run.log"
    result = run_navigation(_deployment(), resolve_bus_config(), "sched", 2, trace_path=trace)
    records, problems = load(trace)
    assert result.reached and problems == [] and len(records) == result.frames
    assert not partial_trace_path(trace).exists()


class _Opened:
    """A bus config that records every bus it opens and is interrupted at the n-th."""

    def __init__(self, interrupt_at: int) -> None:
        self.config, self.buses, self.interrupt_at = resolve_bus_config("radio"), [], interrupt_at

    def open(self, **overrides):
        if len(self.buses) + 1 == self.interrupt_at:
            raise KeyboardInterrupt  # Ctrl-C or SIGTERM (Stopped) while the field is built
        self.buses.append(self.config.open(**overrides))
        return self.buses[-1]


@pytest.mark.parametrize("interrupt_at", [1, 30, 61, 62])  # first node ... the trace's tap
def test_a_run_interrupted_while_its_buses_open_closes_every_one(tmp_path, interrupt_at):
    # python-can warns "RadioBus was not properly shut down" for each one left open
    opened = _Opened(interrupt_at)
    with pytest.raises(KeyboardInterrupt):
        run_navigation(_deployment(), opened, "sched", 2, trace_path=tmp_path / "run.log")
    assert len(opened.buses) == interrupt_at - 1
    assert all(bus._is_shutdown for bus in opened.buses)


def test_a_run_interrupted_while_its_firmware_is_flashed_closes_every_bus(monkeypatch):
    from wsan_nav.tools import network as network_module

    opened, flashed = _Opened(0), []
    real_firmware = network_module.NodeFirmware

    def firmware(*args, **kwargs):
        if len(flashed) == 20:
            raise KeyboardInterrupt
        flashed.append(1)
        return real_firmware(*args, **kwargs)

    monkeypatch.setattr(network_module, "NodeFirmware", firmware)
    with pytest.raises(KeyboardInterrupt):
        run_navigation(_deployment(), opened, "sched", 2)
    assert len(opened.buses) == 61 and all(bus._is_shutdown for bus in opened.buses)
