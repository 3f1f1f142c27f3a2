"""Rehearsals in every mode: the mission file carries the mode, faults and attacks; the
programs share one time base over the bus (SYNC/FUP); a rehearsal with hardening,
authentication, loss and a crashed B equals the in-process run, and so does an
attacked one, which ``--auth`` stops."""

from __future__ import annotations

import json
from dataclasses import replace

import can
import pytest

from tests.test_verify import failures
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.timesync import TimeMaster, TimeSlave
from wsan_nav.tools.cli import main
from wsan_nav.tools.experiments.faults import first_b
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.hil.launcher import run_hil
from wsan_nav.tools.hil.mission import (
    compare_in_process,
    expected_differences,
    rehearsal_scenario,
)
from wsan_nav.tools.mission import load_mission, make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.adc import AdcSpec
from wsan_nav.ugv.plant.deployment import DeploymentError, random_deployment


class _Clock:
    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_a_slave_reads_the_masters_time_from_a_sync_fup_pair():
    channel = "timesync-test"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        master_clock, slave_clock = _Clock(100.0), _Clock(7.25)  # unrelated local clocks
        master = TimeMaster([tx], master_clock)
        slave = TimeSlave(slave_clock)
        master_clock.now += 12.3456  # the master's time is now 12.3456 s
        master.poll()
        sync, fup = rx.recv(1), rx.recv(1)
        assert slave.consume(sync) and not slave.synced and slave.millis() == 0
        slave_clock.now += 0.5  # the FUP comes later: the time counts from SYNC
        assert slave.consume(fup) and slave.synced
        assert slave.millis() == 12845  # 12.3456 s + 0.5 s
        slave_clock.now += 1.0
        assert slave.millis() == 13845
        assert not slave.consume(can.Message(arbitration_id=0x12800, is_extended_id=True))


def test_a_fup_of_another_sync_and_a_broken_frame_do_not_set_the_time():
    channel = "timesync-test-2"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        master, slave = TimeMaster([tx], _Clock(0.0)), TimeSlave(_Clock(0.0))
        master.poll()
        sync, fup = rx.recv(1), rx.recv(1)
        assert slave.consume(fup) and not slave.synced  # no SYNC before it
        broken = can.Message(arbitration_id=sync.arbitration_id, data=b"\x10", is_extended_id=True)
        assert slave.consume(broken) and not slave.synced
        other = bytearray(fup.data)
        other[2] = (other[2] & 0xF0) | 0x05  # sequence counter 5, not 0
        slave.consume(sync)
        fup.data = other
        assert slave.consume(fup) and not slave.synced


def _field(n: int = 100, seed: int = 1):
    return random_deployment(n, 400, 300, density=10, seed=seed, resample=True)


def test_the_mission_file_holds_the_mode_the_faults_and_the_attacks(tmp_path):
    deployment = _field(40, seed=3)
    mission = make_mission(
        deployment,
        3,
        NavigationParams(adc=AdcSpec(noise_lsb=0.5)),
        hardened=True,
        auth=True,
        channel=ChannelFaults(loss=0.1, jitter_ms=3),
        faults=(parse_fault("crash:B@step20"), parse_fault("reboot:7@900ms")),
        attacks=(parse_attack("forge-ids:5"), parse_attack("sinkhole@10.5,20.25")),
    )
    path = write_mission(mission, tmp_path / "m.json")
    loaded = load_mission(path)
    assert (loaded.deployment.positions == mission.deployment.positions).all()
    assert replace(loaded, deployment=None) == replace(mission, deployment=None)
    document = json.loads(path.read_text())
    assert document["mission"]["node_faults"] == ["crash:B@step20", "reboot:7@900ms"]
    for change, message in (
        ({"mode": {"hardened": "yes", "auth": False}}, "mission.mode.hardened"),
        ({"mode": {"hardened": True}}, "'mission.mode' lacks keys: auth"),
        ({"channel_faults": {"loss": 2.0}}, "loss must be a probability"),
        ({"channel_faults": {"lost": 0.1}}, "has unknown keys: lost"),
        ({"node_faults": ["crash:999@5ms"]}, "no node 999"),
        ({"attacks": ["forge-ids"]}, "bad attack"),
        ({"attacks": "forge-ids:5"}, "must be a list of strings"),
    ):
        broken = json.loads(path.read_text())
        broken["mission"].update(change)
        (tmp_path / "bad.json").write_text(json.dumps(broken))
        with pytest.raises(DeploymentError, match=message):
            load_mission(tmp_path / "bad.json")


def test_a_mission_file_of_an_earlier_version_is_the_papers_mode(tmp_path):
    path = write_mission(make_mission(_field(40), 1, NavigationParams()), tmp_path / "m.json")
    document = json.loads(path.read_text())
    for key in ("mode", "channel_faults", "node_faults", "attacks"):
        del document["mission"][key]
    path.write_text(json.dumps(document))
    assert load_mission(path).paper_mode


def test_mode_options_beside_a_mission_file_are_refused(tmp_path, capsys):
    path = write_mission(make_mission(_field(40), 1, NavigationParams()), tmp_path / "m.json")
    for option in (["--hardened"], ["--loss", "0.1"], ["--attack", "forge-ids:3"]):
        assert main(["hil", "--mission", str(path), *option]) != 0
        assert option[0] in capsys.readouterr().err


PROGRAMS = {  # each rehearsal program, with every channel it needs
    "master": ["--channel", "c", "--radio-channel", "r", "--ugv-channel", "u"],
    "node": ["--nodes", "0-3", "--channel", "c"],
    "attack": ["--channel", "c"],
    "plant": ["--channel", "c", "--radio-channel", "r", "--ugv-channel", "u"],
    "ugv": ["--radio-channel", "r", "--ugv-channel", "u"],
}


def test_every_program_takes_the_mode_options_and_refuses_any_the_file_does_not_say(
    tmp_path, capsys
):
    mission = make_mission(
        _field(40),
        1,
        NavigationParams(),
        hardened=True,
        channel=ChannelFaults(loss=0.1, jitter_ms=3),
        faults=(parse_fault("crash:B@step20"),),
        attacks=(parse_attack("forge-off:3"),),
    )
    path = write_mission(mission, tmp_path / "m.json")
    agreeing = [
        "--hardened",
        "--loss",
        "0.1",
        "--fail",
        "crash:B@step20",
        "--attack",
        "forge-off:3",
    ]
    for program, channels in PROGRAMS.items():
        base = [program, "--mission", str(path), "--interface", "virtual", *channels]
        # the file's own mode is accepted: the program gets as far as its bus (refused)
        assert main([*base, *agreeing]) == 2
        assert "lives inside one process" in capsys.readouterr().err
        for given, says in (
            (["--auth"], "says auth false, the options true"),
            (["--loss", "0.2"], "says loss 0.1, the options 0.2"),
            (["--loss", "0"], "says loss 0.1, the options 0"),  # a default given is given
            (["--jitter", "4"], "says jitter_ms 3, the options 4"),
            (["--jitter", "3", "--duplicate", "0"], None),  # agrees: only what is given
            (["--burst", "0.1,0.5"], "says burst_enter and burst_exit 0,0.5, the options 0.1,0.5"),
            (["--fail", "crash:A@step20"], "faults [crash:B@step20], the options [crash:A@step20]"),
            (["--attack", "forge-ids:3"], "attacks [forge-off:3], the options [forge-ids:3]"),
        ):
            assert main([*base, *given]) == 2
            error = capsys.readouterr().err.strip()
            if says is None:
                assert "lives inside one process" in error
                continue
            assert error.startswith(f"wsan {program}: error: {given[0]}: the mission file")
            assert says in error and "\n" not in error


def test_differences_a_mode_may_have_are_named_and_only_those():
    deployment, params = _field(40), NavigationParams()
    assert expected_differences(make_mission(deployment, 1, params)) == {}
    hardened = make_mission(deployment, 1, params, hardened=True, auth=True)
    lossy = make_mission(
        deployment,
        1,
        params,
        channel=ChannelFaults(loss=0.2),
        faults=(parse_fault("crash:B@step5"),),
    )
    assert expected_differences(hardened) == {} and expected_differences(lossy) == {}
    noisy = make_mission(deployment, 1, NavigationParams(adc=AdcSpec(noise_lsb=1.0)))
    assert "ADC noise" in expected_differences(noisy)["path"]
    assert "levels" not in expected_differences(noisy)
    timed = make_mission(deployment, 1, params, faults=(parse_fault("crash:3@400ms"),))
    assert set(expected_differences(timed)) == {"levels", "triplets", "path", "outcome", "faults"}


def _rehearse(tmp_path, mission, name: str) -> tuple[dict, dict]:
    path = write_mission(mission, tmp_path / f"{name}.json")
    trace = tmp_path / f"{name}.log"
    summary = run_hil(path, tmp_path / f"work-{name}", "remote", trace=trace, timeout_s=300)
    scenario = rehearsal_scenario(load_mission(path), summary)
    assert failures(trace, scenario) == []
    return summary, scenario


def test_a_hardened_authenticated_rehearsal_with_loss_and_a_crashed_b_equals_in_process(
    tmp_path,
    one_rehearsal_at_a_time,
):
    mission = make_mission(
        _field(100, seed=1),
        1,
        NavigationParams(),
        hardened=True,
        auth=True,
        channel=ChannelFaults(loss=0.1),
        faults=(parse_fault("crash:B@step20"),),
    )
    summary, scenario = _rehearse(tmp_path, mission, "done-when")
    assert summary["reached"] and compare_in_process(mission, summary) == {}
    # it really ran in that mode: frames were lost, the B of step 20 crashed, all of
    # the radio frames were secured forms
    assert scenario["faults"]["deliveries_lost"] > 0
    (crash,) = summary["faults_applied"]
    steps_before = 0
    for row in summary["triplets"]:
        if steps_before + row["steps"] >= 20:
            break
        steps_before += row["steps"]
    assert (crash["kind"], crash["node"], crash["at_step"]) == ("crash", row["B"], 20)
    sent = scenario["navigation"]["summary"]["frames_by_type"]
    radio = [name for name in sent if name not in ("ADC_SAMPLE", "MOVE_CMD")]
    assert radio and all(name.endswith("_AUTH") for name in radio)


def test_an_attacker_program_jams_the_papers_rehearsal_and_auth_stops_it(
    tmp_path, one_rehearsal_at_a_time
):
    deployment = _field(60, seed=2)
    attack = (parse_attack(f"forge-ids:{first_b(deployment)}"),)
    for auth, reached in ((False, False), (True, True)):
        mission = make_mission(deployment, 2, NavigationParams(), auth=auth, attacks=attack)
        summary, scenario = _rehearse(tmp_path, mission, f"forge-{auth}")
        assert summary["reached"] is reached
        assert compare_in_process(mission, summary) == {}
        (attacker,) = scenario["attackers"]
        assert attacker["kind"] == "forge-ids" and attacker["frames"]


def test_a_down_node_may_be_heard_within_one_trip_of_its_fault_on_the_wall_clock():
    from types import SimpleNamespace as Fake

    from wsan_nav.tools.trace.verify.faults import silent_when_down
    from wsan_nav.tools.trace.verify.model import WALL_CLOCK_TRIP_MS

    crash = Fake(line=10, kind="crash", node=22, ms=5000.0)
    faults = Fake(events=[crash], touched={22})

    def frame(line: int, ms: float):
        return Fake(line=line, ms=ms, sender=22, name="LEVEL_AUTH", hostile=False)

    late = [frame(11, 5000.0 + WALL_CLOCK_TRIP_MS - 1), frame(12, 5000.0 + WALL_CLOCK_TRIP_MS + 50)]
    wall, emulated = (Fake(mode=Fake(delay_ms=d, frame_ms=0.0)) for d in (None, (1, 10)))
    assert silent_when_down(late[:1], faults, wall).status == "PASS"
    assert "line 12" in silent_when_down(late, faults, wall).detail
    assert "line 11" in silent_when_down(late[:1], faults, emulated).detail
    # on a bit-timed bus the frame on the wire at the crash still ends, nothing later
    bit_timed = Fake(mode=Fake(delay_ms=(1, 10), frame_ms=0.32))
    ending = [frame(11, 5000.3), frame(12, 5001.0)]
    assert silent_when_down(ending[:1], faults, bit_timed).status == "PASS"
    assert "line 12" in silent_when_down(ending, faults, bit_timed).detail
