"""The paper's mode is pinned: options added later (faults, hardening, baselines) must not
change a single frame of it. The digest below was taken when the reliability work landed
and equals that of the earlier issues' code, with one exception: the listener ADC's frames
(issue 13 packed its codes four to a frame and halved its rate to fit a 125 kbit/s bus).
Their count is left out of the digest, which was re-taken without it before the packing
and is unchanged after it: the path, the triplets, R and every other frame count.

Issue 14 added B's relay of ``UGV_OFF`` (``NB_OFF``, one per phase): with its count
left out, the run digests to the earlier pin, so the relay changed nothing else. It then
added B's lease on its members (``NB_ACTUATE`` again while the phase lasts): with the
renewals left out of the count (the first ``NB_ACTUATE`` to each member of each
triplet kept), the run digests to the same pins: the renewals changed nothing else."""

from __future__ import annotations

import hashlib
import json

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.ugv.plant.deployment import random_deployment

PINNED = "fba3b5f954c8f8c2859114e1347f278edd1ac476c9678c33c1d1240c10cef291"
BEFORE_THE_RELAY = "24d567cdf0d1fb2e9000a8850abd7b255e04abf9dba4971abb1b84c78fd0eee8"


def test_paper_mode_reproduces_the_pinned_run_bit_for_bit():
    deployment = random_deployment(150, 500, 400, seed=2, resample=True)
    navigation = run_navigation(deployment, resolve_bus_config(), "sched", 2)
    levels = run_levels(deployment, resolve_bus_config(), "sched", 2)

    def digest(left_out: tuple[str, ...]) -> str:
        counts = {k: n for k, n in navigation.frames_by_type.items() if k not in left_out}
        if "NB_ACTUATE" in counts:
            counts["NB_ACTUATE"] = switched_on
        facts = [
            navigation.path,
            navigation.triplets,
            counts,
            navigation.R,
            navigation.levels.levels,
            navigation.levels.node_broadcasts,
            levels.node_broadcasts,
            levels.deliveries,
        ]
        return hashlib.sha256(json.dumps(facts).encode()).hexdigest()

    members = [(t["A"], t["C"]) for t in navigation.triplets]
    switched_on = sum(member is not None for pair in members for member in pair)
    assert navigation.frames_by_type["NB_ACTUATE"] > switched_on  # renewed while it lasted
    assert navigation.frames_by_type["NB_OFF"] == navigation.phases  # one relay per phase
    assert digest(("ADC_SAMPLE", "NB_OFF")) == BEFORE_THE_RELAY
    assert digest(("ADC_SAMPLE",)) == PINNED
