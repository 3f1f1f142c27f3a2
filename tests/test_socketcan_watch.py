"""On a real Linux kernel's vcan: the live view follows a SocketCAN rehearsal.

``wsan hil --interface socketcan --watch`` starts ``wsan watch`` on vcan0 (the network)
and vcan2 (the UGV's channel) before the field powers on; the rehearsal must still equal
the in-process run, and the view must have seen every level, phase and step. Skips
itself where there is no vcan0-vcan2 (``tools/vcan-vm.sh -- .venv/bin/python -m pytest
tests/test_socketcan_watch.py``); with ``WSAN_REQUIRE_VCAN=1`` it fails instead.
"""

from __future__ import annotations

import json

from tests.conftest import needs_vcan, require_vcan

require_vcan()
pytestmark = needs_vcan


def test_a_watched_mission_on_vcan_equals_the_in_process_run_and_is_seen_whole(tmp_path):
    from wsan_nav.tools.hil.launcher import run_hil
    from wsan_nav.tools.hil.mission import compare_in_process
    from wsan_nav.tools.mission import load_mission, make_mission, write_mission
    from wsan_nav.tools.navigate import NavigationParams
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(30, 200, 150, density=10, seed=2, resample=True)
    mission_path = write_mission(
        make_mission(deployment, 2, NavigationParams()), tmp_path / "mission.json"
    )
    work = tmp_path / "work"
    summary = run_hil(mission_path, work, "socketcan", node_programs=1, watch="127.0.0.1:0")
    assert summary["reached"] and summary["levels_match_bfs"]
    assert compare_in_process(load_mission(mission_path), summary) == {}
    seen = json.loads((work / "watch.json").read_text())
    assert seen["problems"] == 0 and seen["ended"] == "stopped"
    assert seen["levels"] == summary["final_levels"]
    assert seen["phases"] == summary["phases"]
    assert len(seen["path"]) - 1 == summary["steps"]
