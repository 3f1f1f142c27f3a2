"""The listener ADC and the controller's handling of zero and saturated readings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.conftest import ListHal
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import UGV_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.ugv.adc import AdcSpec, ParamError, frames_per_set, sample_frames, sample_rows
from wsan_nav.ugv.controller.controller import ControllerConfig, Outcome, State, UgvController
from wsan_nav.ugv.move import toward_listener
from wsan_nav.ugv.plant.deployment import random_deployment
from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray


@given(
    value=st.floats(1e-9, 10.0),
    bits=st.integers(4, 12),
    transfer=st.sampled_from(["log", "linear"]),
)
def test_codes_are_monotone_and_invert_within_one_lsb(value, bits, transfer):
    spec = AdcSpec(bits=bits, transfer=transfer)
    code = spec.to_code(value)
    assert 0 <= code <= spec.max_code
    assert spec.to_code(value * 1.5) >= code
    back = spec.from_code(code)
    assert back > 0 and math.isfinite(back)
    if 0 < code < spec.max_code:
        assert abs(spec.ideal_code(back) - spec.ideal_code(value)) <= 0.5 + 1e-6


def test_saturation_and_zero():
    spec = AdcSpec(bits=10, transfer="linear", full_scale=2.0)
    assert spec.to_code(5.0) == spec.max_code and spec.saturated(spec.max_code)
    assert spec.from_code(spec.max_code) == 2.0
    assert spec.to_code(0.0) == 0 and spec.from_code(0) == pytest.approx(spec.floor / 2)
    log = AdcSpec(bits=12, transfer="log", full_scale=1.0, dynamic_range_db=40)
    assert log.to_code(1e-5) == 0 and log.to_code(0.0) == 0
    assert log.to_code(1e-4 * 1.0001) >= 0 and log.to_code(100.0) == log.max_code
    assert log.to_code(float("nan")) == 0


def test_noise_moves_codes_and_is_clipped():
    spec = AdcSpec(bits=8)
    assert spec.to_code(1e-3, noise=+3.0) == spec.to_code(1e-3) + 3
    assert spec.to_code(1e-9, noise=-50.0) == 0
    assert spec.to_code(1.0, noise=+50.0) == spec.max_code


def test_no_signal_beyond_the_actuation_range():
    physics = ActuatorPhysics(a=1.0, m=2.0, ra=100.0)
    values = physics.field(
        np.array([[0.0, 0.0]]), np.array([[50.0, 0.0], [100.0, 0.0], [101.0, 0.0]])
    )
    assert values[0] == pytest.approx(1 / 2500) and values[1] == pytest.approx(1e-4)
    assert values[2] == 0.0
    at_source = physics.field(np.array([[0.0, 0.0]]), np.array([[0.0, 0.0]]))
    assert math.isfinite(at_source[0])


@pytest.mark.parametrize("bad", [{"a": 0}, {"m": 0.5}, {"ra": -1}, {"a": 1e200}, {"m": True}])
def test_physics_parameters_are_checked(bad):
    with pytest.raises(ParamError) as error:
        ActuatorPhysics(**{"a": 1.0, "m": 2.0, "ra": 10.0, **bad})
    assert error.value.name == next(iter(bad))


@pytest.mark.parametrize("transfer", ["log", "linear"])
def test_an_infinite_field_saturates(transfer):
    """A field too strong for a float (a large m close to a source) reads as the top
    code: it once raised OverflowError inside the plant."""
    spec = AdcSpec(transfer=transfer)
    assert spec.to_code(math.inf) == spec.max_code
    assert spec.to_code(1e300, noise=1e300) == spec.max_code
    strong = ActuatorPhysics(a=1.0, m=200.0, ra=10.0).field(
        np.array([[0.0, 0.0]]), np.array([[1e-3, 0.0]])
    )
    assert strong[0] == math.inf and spec.to_code(float(strong[0])) == spec.max_code


@pytest.mark.parametrize(
    "bad",
    [
        {"bits": 12.0},
        {"bits": True},
        {"full_scale": 1e-320},
        {"dynamic_range_db": 4000.0},  # the floor underflows: Eq. 3 divides by it
        {"noise_lsb": float("nan")},
    ],
)
def test_adc_parameters_are_checked(bad):
    with pytest.raises(ParamError) as error:
        AdcSpec(**bad)
    assert error.value.name == next(iter(bad))


@pytest.mark.parametrize("count", [2, 65])
def test_listener_count_is_checked(count):
    with pytest.raises(ValueError):
        ListenerArray(count, 1.0)


def test_listener_geometry():
    offsets = ListenerArray(4, 2.0).offsets()
    assert np.allclose(offsets, [[0, 0], [2, 0], [0, 2], [-2, 0], [0, -2]])
    assert np.allclose(ListenerArray.direction(2, 4), [0, 1])


def _moving_controller(listeners=4):
    codec = Codec()
    net, internal = ListHal(), ListHal()
    controller = UgvController(net, internal, codec, ControllerConfig(listeners=listeners))
    controller.setup()
    net.inbox.append(codec.encode("LEVEL_REPLY", 7, Dest=UGV_ID, Phase=0, Level=5, IsTarget=0))
    net.now = 100
    controller.loop()
    net.inbox.append(codec.encode("NB_IDS", 7, Dest=UGV_ID, Phase=0, NodeA=8, NodeC=9))
    controller.loop()
    assert controller.state is State.MOVING
    net.now = 1000
    return controller, codec, internal


def _packed(rows, seq, number=0):
    """The ADC_SAMPLE signals of a set, laid out by hand as the DBC's comment says:
    codes listener by listener, four to a frame, the last frame padded with 0."""
    flat = [code for row in rows for code in row]
    flat += [0] * (-len(flat) % 4)
    return [
        {
            "Seq": seq,
            "Part": part,
            "Set": number % 4,
            **{f"Code{k + 1}": flat[4 * part + k] for k in range(4)},
        }
        for part in range(len(flat) // 4)
    ]


def _feed(controller, codec, internal, rows, parts=None, number=0):
    for signals in _packed(rows, controller.steps % 256, number)[:parts]:
        internal.inbox.append(codec.encode("ADC_SAMPLE", 1, **signals))
    controller.loop()


def test_zero_and_saturated_readings_give_a_finite_move():
    controller, codec, internal = _moving_controller()
    top = AdcSpec().max_code
    # listener 2 is saturated on two channels, listener 3 reads zero everywhere
    rows = [(100, 100, 100), (100, 90, 100), (top, top, 100), (0, 0, 0), (120, 100, 100)]
    _feed(controller, codec, internal, rows)
    assert controller.saturated_readings == 2 and controller.zero_readings == 3
    move = codec.decode(internal.sent[-1])
    assert move.name == "MOVE_CMD" and move.signals["Heading"] == toward_listener(2, 4)


def test_all_zero_readings_end_with_no_signal_not_a_nan_move():
    controller, codec, internal = _moving_controller()
    _feed(controller, codec, internal, [(0, 0, 0)] * 5)
    assert controller.outcome is Outcome.NO_SIGNAL
    assert not any(codec.decode(frame).name == "MOVE_CMD" for frame in internal.sent)


def test_navigation_with_noise_and_saturation_still_reaches():
    deployment = random_deployment(100, 400, 300, density=10, seed=4, resample=True)
    for spec in (AdcSpec(noise_lsb=5.0), AdcSpec(full_scale=1e-3), AdcSpec(bits=8)):
        result = run_navigation(
            deployment, resolve_bus_config(), "sched", 4, NavigationParams(adc=spec)
        )
        assert result.reached, (spec, result.outcome)
        assert all(math.isfinite(c) for point in result.path for c in point)
    assert result.lemma1_violations == 0


def test_a_blind_adc_fails_loudly():
    deployment = random_deployment(100, 400, 300, density=10, seed=0, resample=True)
    spec = AdcSpec(transfer="linear", full_scale=1.0)  # far too coarse for these fields
    result = run_navigation(
        deployment, resolve_bus_config(), "sched", 0, NavigationParams(adc=spec)
    )
    assert not result.reached and result.outcome in ("no_signal", "stuck")


@given(
    listeners=st.integers(3, 64),
    data=st.data(),
)
def test_a_sample_set_packs_four_codes_to_a_frame_and_unpacks_exactly(listeners, data):
    rows = data.draw(
        st.lists(
            st.tuples(*[st.integers(0, 4095)] * 3), min_size=listeners + 1, max_size=listeners + 1
        )
    )
    seq, number = data.draw(st.integers(0, 255)), data.draw(st.integers(0, 10**6))
    frames = sample_frames(seq, rows, number)
    assert frames == _packed(rows, seq, number)
    assert len(frames) == frames_per_set(listeners) == math.ceil(3 * (listeners + 1) / 4)
    codec = Codec()
    decoded = [codec.decode(codec.encode("ADC_SAMPLE", 1, **signals)) for signals in frames]
    assert all(len(codec.encode("ADC_SAMPLE", 1, **signals).data) == 8 for signals in frames)
    parts = {d.signals["Part"]: d.signals for d in reversed(decoded)}  # any order
    assert sample_rows(parts, listeners) == [tuple(row) for row in rows]


def test_nine_listeners_take_seven_frames_not_nine():
    assert frames_per_set(8) == 7


def test_codes_finer_than_the_dbc_carries_are_refused():
    with pytest.raises(ParamError, match="bits must be an integer in 4..12"):
        AdcSpec(bits=13)


def test_an_incomplete_or_foreign_set_moves_nothing():
    rows = [(100, 100, 100), (130, 100, 100), (100, 100, 90), (100, 100, 100), (100, 100, 100)]
    controller, codec, internal = _moving_controller()
    _feed(controller, codec, internal, rows, parts=frames_per_set(4) - 1)
    assert controller.steps == 0 and controller.frames_handled > 0
    beyond = {**_packed(rows, 0)[0], "Part": frames_per_set(4)}  # no such part of 4 listeners
    internal.inbox.append(codec.encode("ADC_SAMPLE", 1, **beyond))
    ignored = controller.frames_ignored
    controller.loop()
    assert controller.steps == 0 and controller.frames_ignored == ignored + 1
    _feed(controller, codec, internal, rows)  # the whole set
    assert controller.steps == 1
    move = codec.decode(internal.sent[-1])
    assert move.name == "MOVE_CMD" and move.signals["Heading"] == toward_listener(1, 4)


def test_the_parts_of_two_sets_are_never_mixed():
    """The first set's last parts, then the whole next set, which reads otherwise (an
    actuator went off between them): the move follows the next set alone."""
    before = [(100, 100, 100), (100, 100, 100), (100, 100, 100), (100, 100, 100), (200, 200, 200)]
    after = [(100, 100, 100), (130, 130, 130), (100, 100, 100), (100, 100, 100), (100, 100, 100)]
    controller, codec, internal = _moving_controller()
    for signals in _packed(before, 0, number=5)[2:]:  # its first parts came too early
        internal.inbox.append(codec.encode("ADC_SAMPLE", 1, **signals))
    _feed(controller, codec, internal, after, number=6)
    assert controller.steps == 1
    heading = codec.decode(internal.sent[-1]).signals["Heading"]
    assert heading == toward_listener(1, 4)  # a mix would say listener 4


def test_a_set_carries_the_count_and_the_field_of_one_pose_when_the_drive_moves_midway():
    """With a thread per device the drive may make a move while the ADC samples: the
    Seq a set carries and its codes must still be of one pose (the plant reads both
    together), never the count after a move with the field before it."""
    from wsan_nav.dbc.protocol import frequency_set
    from wsan_nav.ugv.adc import sample_rows
    from wsan_nav.ugv.plant.deployment import random_deployment
    from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray
    from wsan_nav.ugv.plant.world import AdcFrontEnd, Plant

    deployment = random_deployment(nodes=40, width=200, height=150, density=10, seed=2)
    physics = ActuatorPhysics(1.0, 2.0, 2.0 * deployment.rc)
    start = tuple(deployment.positions[5] + 3.0)
    plant = Plant(deployment, physics, ListenerArray(8, 5.0), start, 5.0)
    for node, frequency in zip((5, 6, 7), frequency_set(UGV_ID), strict=True):
        plant.field.changed(node, frequency)
    codec, spec = Codec(), AdcSpec()
    field, moved = physics.field, []

    def field_with_a_move_midway(sources, points):  # the drive's thread, mid-sample
        if not moved:
            moved.append(True)
            plant.move(0, 1024)
        return field(sources, points)

    hal = ListHal()
    physics_of_the_run = plant.physics
    object.__setattr__(physics_of_the_run, "field", field_with_a_move_midway)
    AdcFrontEnd(hal, codec, plant, spec, 20, np.random.default_rng(0))._publish()
    parts = {}
    for frame in hal.sent:
        signals = codec.decode(frame).signals
        parts[signals["Part"]] = signals
    seq = parts[0]["Seq"]
    points = np.array(plant.path[seq]) + ListenerArray(8, 5.0).offsets()
    positions = deployment.positions
    columns = [field(positions[[node]], points) for node in (5, 6, 7)]  # one per frequency
    expected = [tuple(spec.to_code(float(c[j]), 0.0) for c in columns) for j in range(9)]
    assert moved and sample_rows(parts, 8) == expected
