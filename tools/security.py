"""Attacks of a mission (a sinkhole, a replayer) and the authenticated mode's keys."""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass

import numpy as np

from wsan_nav.bus.medium import sender_filters
from wsan_nav.firmware.attacks import Babbler, Replayer, Sinkhole, Spoofer
from wsan_nav.tools.network import Network
from wsan_nav.ugv.plant.deployment import MAX_NODES, Deployment

_SPEC = re.compile(r"^(sinkhole)@(-?\d+(\.\d+)?),(-?\d+(\.\d+)?)$|^(replay|babble|spoof):(\d+)$")


@dataclass(frozen=True)
class Attack:
    """A sinkhole at (x, y), or a replayer, babbler or spoofer next to node ``victim``."""

    kind: str
    x: float = 0.0
    y: float = 0.0
    victim: int = -1


def parse_attack(text: str) -> Attack:
    """``sinkhole@X,Y``, ``replay:NODE``, ``babble:NODE`` or ``spoof:NODE``."""
    match = _SPEC.match(text.strip())
    if match is None:
        raise ValueError(
            f"bad attack {text!r}: expected sinkhole@X,Y, replay:NODE, babble:NODE or spoof:NODE"
        )
    if match[1]:
        x, y = float(match[2]), float(match[4])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"bad attack {text!r}: the sinkhole's X,Y must be finite numbers")
        return Attack("sinkhole", x, y)
    return Attack(match[6], victim=int(match[7]))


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


def install(network: Network, attacks: list[Attack], sinkholes: list[int]) -> list:
    """Flash the attackers' firmware; a replayer gets its own radio next to its victim."""
    devices: list = []
    if not attacks:
        return devices
    runtime = network._scheduler()
    for node in sinkholes:
        attacker = Sinkhole(node, network.hals[node], network.codec)
        runtime.replace(network.entries[node], attacker)
        network.hostile.add(node)
        devices.append(attacker)
    for attack in (a for a in attacks if a.kind != "sinkhole"):
        if attack.victim not in network.nodes:
            raise ValueError(f"{attack.kind} attack on node {attack.victim}: no such node")
        # a radio next to the victim: it hears what the victim hears, and is heard by
        # the victim's neighbours when it sends with the victim's id
        heard = sorted(network.medium.neighbours(attack.victim) | {attack.victim})
        bus = network.medium.config.open(can_filters=sender_filters(heard))
        network.extra_buses.append(bus)
        hal = runtime.hal(bus, f"{attack.kind}-{attack.victim}")
        if attack.kind == "replay":
            device = Replayer(hal, network.codec)
            bus.set_filters(sender_filters({attack.victim}))
        elif attack.kind == "babble":
            device = Babbler(attack.victim, hal, network.codec)
        else:
            device = Spoofer(hal, network.codec)
        runtime.add(device, hal)
        devices.append(device)
    return devices
