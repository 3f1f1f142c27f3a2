"""Attacks of a mission (a sinkhole, a replayer) and the authenticated mode's keys."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

import numpy as np

from firmware.attacks import Replayer, Sinkhole
from tools.network import Network
from ugv.plant.deployment import Deployment

_SPEC = re.compile(r"^(sinkhole)@(-?\d+(\.\d+)?),(-?\d+(\.\d+)?)$|^(replay):(\d+)$")


@dataclass(frozen=True)
class Attack:
    """A sinkhole at (x, y), or a replayer next to node ``victim``."""

    kind: str
    x: float = 0.0
    y: float = 0.0
    victim: int = -1


def parse_attack(text: str) -> Attack:
    """``sinkhole@X,Y`` or ``replay:NODE``."""
    match = _SPEC.match(text.strip())
    if match is None:
        raise ValueError(f"bad attack {text!r}: expected sinkhole@X,Y or replay:NODE")
    if match[1]:
        return Attack("sinkhole", float(match[2]), float(match[4]))
    return Attack("replay", victim=int(match[7]))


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
    runtime, devices = network._scheduler(), []
    for node in sinkholes:
        attacker = Sinkhole(node, network.hals[node], network.codec)
        runtime.replace(network.entries[node], attacker)
        network.hostile.add(node)
        devices.append(attacker)
    for attack in (a for a in attacks if a.kind == "replay"):
        if attack.victim not in network.nodes:
            raise ValueError(f"replay attack on node {attack.victim}: no such node")
        bus = network.medium.config.open(
            can_filters=[{"can_id": attack.victim, "can_mask": 0x7FFF, "extended": True}]
        )
        network.extra_buses.append(bus)
        hal = runtime.hal(bus, f"replayer-{attack.victim}")
        replayer = Replayer(hal, network.codec)
        runtime.add(replayer, hal)
        devices.append(replayer)
    return devices
