"""The SecOC link layer: every radio frame authenticated, fresh and used once; a
response bound to the request it answers. Checked between independent devices."""

from __future__ import annotations

import pytest

from wsan_nav.dbc import NONE_ID, UGV_ID
from wsan_nav.dbc.protocol import secured_forms
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.secoc import REPLAY_SPAN, WINDOW_MS, SecuredLink, restore
from wsan_nav.tools.security import deployment_key

CODEC = Codec()
KEY = deployment_key(1)

#: one legitimate value set per plain radio message (signals as handlers see them)
PLAIN = {
    "UGV_REQUEST": (UGV_ID, {"Phase": 3}),
    "UGV_NB_ON": (UGV_ID, {"Dest": 9, "Phase": 3, "Beacon": 0}),
    "UGV_OFF": (UGV_ID, {"Phase": 3, "NodeA": NONE_ID, "NodeB": 9, "NodeC": NONE_ID, "Reason": 0}),
    "NB_QUERY": (7, {"Phase": 3, "Level": 4}),
    "NB_ACTUATE": (7, {"Dest": 9, "Frequency": 2, "Phase": 3}),
    "NB_OFF": (7, {"Phase": 3}),
    "LEVEL": (7, {"Level": 4}),
    "REFLOOD": (7, {"Epoch": 1}),
}


class Clock:
    def __init__(self, now: int = 10_000) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


def _pair(key_of_sender: bytes = KEY, sender: int = 7, receiver: int = 9):
    clock = Clock()
    return (
        SecuredLink(CODEC, key_of_sender, sender, clock),
        SecuredLink(CODEC, KEY, receiver, clock),
        clock,
    )


def test_every_radio_message_has_a_secured_form_within_8_bytes_with_a_real_mac():
    forms = secured_forms()
    assert set(forms) == {*PLAIN, "LEVEL_REPLY", "NB_REPLY", "NB_IDS"}
    for form in forms.values():
        assert CODEC.database.get_message_by_name(form.name).length <= 8
        # a forgery needs ~2^25 tries; a response's ~2^22 / CHALLENGES, online, matched
        # against its asker's last requests while they are recent (17-bit node ids leave
        # NB_IDS_AUTH no more: the DBC's comment on its Mac)
        assert form.mac_bits >= (25 if form.answers is None else 22), form.name
        # a time-based freshness must tell apart the whole acceptance window: a receiver
        # restores it within half its span, which must reach WINDOW_MS back
        assert form.answers is not None or (1 << form.fresh_bits) // 2 >= WINDOW_MS, form.name


@pytest.mark.parametrize("name", sorted(PLAIN))
def test_a_request_is_accepted_once_by_its_plain_meaning(name):
    sender, signals = PLAIN[name]
    sending, receiving, clock = _pair(sender=sender)
    frame = sending.encode(name, sender, **signals)
    assert CODEC.decode(frame).name == f"{name}_AUTH"  # on the wire: the secured form
    clock.now += 7  # the delivery delay
    decoded = receiving.decode(frame)
    assert (decoded.name, decoded.sender, decoded.signals) == (name, sender, signals)
    with pytest.raises(FrameError, match="replayed"):
        receiving.decode(frame)


@pytest.mark.parametrize("name", sorted(PLAIN))
def test_a_forged_request_is_refused(name):
    sender, signals = PLAIN[name]
    outsider, receiving, _ = _pair(key_of_sender=deployment_key(2), sender=sender)
    with pytest.raises(FrameError, match="bad_mac"):
        receiving.decode(outsider.encode(name, sender, **signals))
    plain = CODEC.encode(name, sender, **signals)
    with pytest.raises(FrameError, match="unauthenticated"):
        receiving.decode(plain)
    # a genuine frame of node 5, put under the sender's id, does not verify
    genuine = SecuredLink(CODEC, KEY, 5, Clock()).encode(name, 5, **signals)
    moved = genuine._replace(can_id=genuine.can_id - 5 + sender)
    with pytest.raises(FrameError, match="bad_mac"):
        receiving.decode(moved)


def test_old_future_and_reordered_frames():
    sending, receiving, clock = _pair()
    old = sending.encode("LEVEL", 7, Level=4)
    newer = [sending.encode("LEVEL", 7, Level=level) for level in (5, 6)]
    clock.now += 1_000
    with pytest.raises(FrameError, match="stale"):
        receiving.decode(old)
    clock.now -= 1_000
    for frame in reversed(newer):  # reordered by the channel: both accepted, once
        assert receiving.decode(frame).name == "LEVEL"
    ahead = SecuredLink(CODEC, KEY, 3, Clock(clock.now + 300))
    with pytest.raises(FrameError, match="future"):
        receiving.decode(ahead.encode("LEVEL", 3, Level=1))


def test_a_burst_gets_distinct_freshness_and_every_frame_passes():
    sending, receiving, _ = _pair()
    frames = [sending.encode("NB_ACTUATE", 7, Dest=9, Frequency=0, Phase=1) for _ in range(5)]
    assert len(set(frames)) == 5  # identical payloads, yet five distinct frames
    assert all(receiving.decode(frame).name == "NB_ACTUATE" for frame in frames)
    with pytest.raises(FrameError, match="replayed"):
        receiving.decode(frames[2])


def test_the_replay_window_forgets_nothing_it_should_refuse():
    sending, receiving, clock = _pair()
    first = sending.encode("LEVEL", 7, Level=1)
    for _ in range(REPLAY_SPAN + 1):
        clock.now += 1
        receiving.decode(sending.encode("LEVEL", 7, Level=2))
    with pytest.raises(FrameError, match="replayed|stale"):
        receiving.decode(first)  # too far behind the newest to tell: refused


@pytest.mark.parametrize(
    ("request_name", "asked", "response_name", "response"),
    [
        ("UGV_REQUEST", {"Phase": 3}, "LEVEL_REPLY", {"Phase": 3, "Level": 2, "IsTarget": 0}),
        (
            "UGV_NB_ON",
            {"Dest": 7, "Phase": 3, "Beacon": 0},
            "NB_IDS",
            {"Phase": 3, "NodeA": 4, "NodeC": 5},
        ),
    ],
)
def test_a_response_answers_only_a_recent_request(request_name, asked, response_name, response):
    clock = Clock()
    ugv, node = SecuredLink(CODEC, KEY, UGV_ID, clock), SecuredLink(CODEC, KEY, 7, clock)
    node.decode(ugv.encode(request_name, UGV_ID, **asked))
    answer = node.encode(response_name, 7, Dest=UGV_ID, **response)
    assert ugv.decode(answer).signals == {"Dest": UGV_ID, **response}
    for _ in range(4):  # the UGV asks again and again: the old answer goes stale
        clock.now += 50
        ugv.encode(request_name, UGV_ID, **asked)
    with pytest.raises(FrameError, match="answers no request"):
        ugv.decode(answer)
    stranger = SecuredLink(CODEC, KEY, UGV_ID, clock)  # never asked: not its answer
    assert stranger.decode(answer).signals["Dest"] != UGV_ID


def test_b_accepts_neighbour_replies_to_its_own_query_only():
    clock = Clock()
    b, neighbour, other = (SecuredLink(CODEC, KEY, n, clock) for n in (7, 8, 6))
    neighbour.decode(b.encode("NB_QUERY", 7, Phase=1, Level=3))
    neighbour.decode(other.encode("NB_QUERY", 6, Phase=1, Level=3))
    to_b = neighbour.encode("NB_REPLY", 8, Dest=7, Phase=1, Level=2)
    assert b.decode(to_b).signals["Level"] == 2
    # a reply for another B is passed up unverified (its handler ignores it: Dest)
    to_other = neighbour.encode("NB_REPLY", 8, Dest=6, Phase=1, Level=2)
    assert b.decode(to_other).signals["Dest"] == 6
    # only the requester can check it: a reply forged for 6 is refused by 6
    forged = CODEC.encode("NB_REPLY_AUTH", 8, Dest=6, Phase=1, Level=0, Mac=0x1234)
    with pytest.raises(FrameError, match="answers no request"):
        other.decode(forged)


def test_restore_picks_the_value_nearest_the_receivers_clock():
    for value in (0, 5, 1023, 1024, 99_999, 100_500):
        for now in (value - 400, value, value + 100):
            assert restore(value & 0x3FF, 10, now) == value
