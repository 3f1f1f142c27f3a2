"""The paper's mode is pinned: options added later (faults, hardening, baselines) must not
change a single frame of it. The digest below was taken when the reliability work landed
and equals that of the earlier issues' code."""

from __future__ import annotations

import hashlib
import json

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.ugv.plant.deployment import random_deployment

PINNED = "eb5c5460b6b10ea9cc4ee75cd372f4bc9b4cd96cde503e9aed2e5c1c54658cad"


def test_paper_mode_reproduces_the_pinned_run_bit_for_bit():
    deployment = random_deployment(150, 500, 400, seed=2, resample=True)
    navigation = run_navigation(deployment, resolve_bus_config(), "sched", 2)
    levels = run_levels(deployment, resolve_bus_config(), "sched", 2)
    digest = hashlib.sha256(
        json.dumps(
            [
                navigation.path,
                navigation.triplets,
                navigation.frames_by_type,
                navigation.R,
                navigation.levels.levels,
                navigation.levels.node_broadcasts,
                levels.node_broadcasts,
                levels.deliveries,
            ]
        ).encode()
    ).hexdigest()
    assert digest == PINNED
