"""Attacks of a mission and the authenticated mode's keys.

An attack is a sinkhole (a node of its own, ``sinkhole@X,Y``) or a radio next to a
victim node (``KIND:NODE``, one entry of ``NEXT_TO_VICTIM`` each: a new attack is its
firmware in ``firmware/attacks.py`` and one entry here)."""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from wsan_nav.dbc import UGV_ID
from wsan_nav.ugv.plant.limits import MAX_NODES

if TYPE_CHECKING:
    from wsan_nav.firmware.frames import Codec
    from wsan_nav.firmware.hal import Hal
    from wsan_nav.tools.network import Network
    from wsan_nav.ugv.plant.deployment import Deployment

_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(@(?P<x>[^,]+),(?P<y>.+)|:(?P<node>\d+))$")


@dataclass(frozen=True)
class Attack:
    """A sinkhole at (x, y), or an attacker's radio next to node ``victim``."""

    kind: str
    x: float = 0.0
    y: float = 0.0
    victim: int = -1

    def __str__(self) -> str:
        """The attack as ``parse_attack`` reads it (exactly: floats by ``repr``)."""
        if self.kind == "sinkhole":
            return f"sinkhole@{self.x!r},{self.y!r}"
        return f"{self.kind}:{self.victim}"


Neighbours = Mapping[int, Collection[int]]


def _claimed_neighbour(attack: Attack, neighbours: Neighbours) -> int:
    """The id a forger claims to reach the victim: one of its neighbours'."""
    heard = sorted(set(neighbours[attack.victim]) - {UGV_ID})
    return heard[0] if heard else attack.victim


def _firmware(name: str) -> Callable[..., object]:
    """An attacker's firmware class, imported when an attack is made (the options that
    name attacks are read by every ``--help``)."""
    from wsan_nav.firmware import attacks

    return getattr(attacks, name)


def _of_victim(firmware: str):
    """The maker of an attack whose firmware needs only its victim's id."""
    return lambda attack, hal, codec, neighbours: _firmware(firmware)(attack.victim, hal, codec)


@dataclass(frozen=True)
class AttackKind:
    """How an attack next to a victim is made: its firmware (from the attack, its HAL,
    a codec and the field's neighbour sets), what its radio hears (the victim only, or
    all the victim hears), and a line of help."""

    make: Callable[[Attack, Hal, Codec, Neighbours], object]
    help: str
    hears_victim_only: bool = False


#: attacks made as a radio next to a victim node: ``KIND:NODE``
NEXT_TO_VICTIM: dict[str, AttackKind] = {
    "replay": AttackKind(
        lambda a, hal, codec, nb: _firmware("Replayer")(hal, codec),
        "replays its levels later",
        True,
    ),
    "babble": AttackKind(_of_victim("Babbler"), "floods under its id"),
    "spoof": AttackKind(
        lambda a, hal, codec, nb: _firmware("Spoofer")(hal, codec),
        "sends level 0 under its neighbours' ids",
    ),
    "forge-actuate": AttackKind(
        lambda a, hal, codec, nb: _firmware("ForgeActuate")(
            a.victim, hal, codec, _claimed_neighbour(a, nb)
        ),
        "switches its actuator on (NB_ACTUATE)",
    ),
    "forge-off": AttackKind(
        _of_victim("ForgeOff"),
        "ends the phases of the triplets it hears early (UGV_OFF)",
    ),
    "forge-nb-on": AttackKind(
        _of_victim("ForgeNbOn"),
        "makes it act as B (UGV_NB_ON)",
    ),
    "forge-ids": AttackKind(
        _of_victim("ForgeIds"),
        "reports the UGV an empty triplet for the B it hears (NB_IDS)",
    ),
    "forge-reflood": AttackKind(
        _of_victim("ForgeReflood"),
        "asks the field to re-flood, again and again (REFLOOD)",
    ),
}
KINDS = ("sinkhole", *NEXT_TO_VICTIM)
SPECS = ", ".join(["sinkhole@X,Y", *(f"{kind}:NODE" for kind in NEXT_TO_VICTIM)])


def parse_attack(text: str) -> Attack:
    """``sinkhole@X,Y`` (a fake target at X,Y) or ``KIND:NODE`` (a radio next to NODE)."""
    match = _SPEC.match(text.strip())
    kind = match["kind"] if match else None
    if match is None or (kind == "sinkhole") != (match["x"] is not None) or kind not in KINDS:
        raise ValueError(f"bad attack {text!r}: expected one of {SPECS}")
    if kind != "sinkhole":
        return Attack(kind, victim=int(match["node"]))
    try:
        x, y = float(match["x"]), float(match["y"])
    except ValueError:
        x = y = math.nan
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"bad attack {text!r}: the sinkhole's X,Y must be finite numbers")
    return Attack("sinkhole", x, y)


def check_attacks(attacks: list[Attack], nodes: int) -> None:
    """Refuse, before a run starts, an attack on a node not in the field, or more
    sinkholes (extra nodes) than the frame ids leave room for."""
    for attack in attacks:
        if attack.kind != "sinkhole" and attack.victim >= nodes:
            raise ValueError(
                f"{attack.kind}:{attack.victim}: no node {attack.victim} "
                f"(the field has 0..{nodes - 1})"
            )
    sinkholes = sum(attack.kind == "sinkhole" for attack in attacks)
    if nodes + sinkholes > MAX_NODES:
        raise ValueError(f"{sinkholes} sinkholes do not fit beside {nodes} nodes ({MAX_NODES} ids)")


def deployment_key(seed: int | None, secret: str = "") -> bytes:
    """The deployment's master key: provisioned into every legitimate device."""
    return hashlib.sha256(f"wsan-nav deployment key|{seed}|{secret}".encode()).digest()[:16]


def with_sinkholes(deployment: Deployment, attacks: list[Attack]) -> tuple[Deployment, list[int]]:
    """The deployment with one extra (hostile) node per sinkhole, and their ids."""
    import numpy as np

    from wsan_nav.ugv.plant.deployment import Deployment

    spots = [(a.x, a.y) for a in attacks if a.kind == "sinkhole"]
    if not spots:
        return deployment, []
    positions = np.vstack([deployment.positions, np.array(spots)])
    extended = Deployment(
        positions,
        deployment.rc,
        deployment.targets,
        deployment.width,
        deployment.height,
        deployment.kind,
        deployment.seed,
    )
    return extended, list(range(deployment.n, extended.n))


def heard_by_attacker(attack: Attack, neighbours: Neighbours) -> list[int]:
    """The senders an attacker's radio next to its victim hears: the victim's, and
    (unless it hears the victim only) its neighbours' (its filters are set once, when
    it is installed, so the UGV, which comes later, is not among them)."""
    heard = {attack.victim}
    if not NEXT_TO_VICTIM[attack.kind].hears_victim_only:
        heard |= set(neighbours[attack.victim])
    return sorted(heard)


def attacker_name(attack: Attack) -> str:
    """The attacker's name as a receiver (it seeds its channel faults)."""
    return f"{attack.kind}-{attack.victim}"


def install(network: Network, attacks: list[Attack], sinkholes: list[int]) -> list:
    """Flash the attackers' firmware: a sinkhole in its own node, any other attack on
    its own radio next to its victim."""
    from wsan_nav.bus.medium import sender_filters

    devices: list = []
    if not attacks:
        return devices
    runtime = network.runtime
    for node in sinkholes:
        attacker = _firmware("Sinkhole")(node, network.hals[node], network.codec)
        runtime.replace(network.entries[node], attacker)
        network.hostile.add(node)
        devices.append(attacker)
    for attack in (a for a in attacks if a.kind != "sinkhole"):
        if attack.victim not in network.nodes:
            raise ValueError(f"{attack.kind} attack on node {attack.victim}: no such node")
        # a radio next to the victim: it hears what the victim hears, and is heard by
        # the victim's neighbours when it sends with the victim's id
        kind = NEXT_TO_VICTIM[attack.kind]
        heard = heard_by_attacker(attack, network.deployment.neighbours())
        bus = network.medium.config.open(can_filters=sender_filters(heard))
        network.extra_buses.append(bus)
        hal = runtime.hal(bus, attacker_name(attack))
        device = kind.make(attack, hal, network.codec, network.deployment.neighbours())
        runtime.add(device, hal)
        devices.append(device)
    return devices
