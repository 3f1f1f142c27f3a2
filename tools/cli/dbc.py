"""``wsan dbc export``: the database of one deployment, every message at its exact id,
for tools that match exact frame ids (asammdf, canmatrix, cantools without a mask)."""

from __future__ import annotations

import argparse
from pathlib import Path

from wsan_nav.dbc import MAX_NODE_ID
from wsan_nav.dbc.concrete import FORMATS, concrete_database, dump
from wsan_nav.dbc.protocol import ugv_ids
from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.options import check_run_outputs
from wsan_nav.tools.files import atomic_output, read_json
from wsan_nav.tools.progress import add_quiet_option, progress_for


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("dbc", help=SUBCOMMANDS["dbc"])
    commands = parser.add_subparsers(dest="dbc_command", required=True)
    export = commands.add_parser(
        "export",
        help="every message at each sender's exact id, one BU_ per device",
        description="Write the database of one deployment: each message at every "
        "sender's exact frame id (LEVEL_N17 = LEVEL's type | 17), one node per device, "
        "so that tools matching exact ids decode every frame of its traces.",
    )
    export.add_argument(
        "--scenario",
        type=Path,
        required=True,
        metavar="FILE",
        help="a scenario (--scenario-out) or deployment file: its nodes, attackers, UGVs",
    )
    export.add_argument("-o", "--output", type=Path, required=True, metavar="FILE")
    export.add_argument(
        "--format",
        choices=sorted(FORMATS),
        help="default: the output's suffix",
    )
    add_quiet_option(export)
    export.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from wsan_nav.tools.trace.verify.model import layout_problem  # verify's: not at start-up

    kind = args.format or args.output.suffix.lstrip(".").lower()
    if kind not in FORMATS:
        choices = ", ".join(sorted(FORMATS))
        raise ValueError(f"--output {args.output}: a suffix of {choices}, or --format")
    check_run_outputs({"--output": args.output}, {"--scenario": args.scenario})
    document = read_json(args.scenario, "scenario")
    problem = layout_problem(document)
    if problem is not None:  # its ids mean other senders: a database of this layout misreads it
        raise ValueError(f"{args.scenario}: {problem}")
    nodes, ugvs = devices(document, args.scenario)
    with progress_for(args) as progress:  # stages: the time goes into cantools' calls
        progress.stage(f"building the database of {len(nodes)} nodes")
        database = concrete_database(nodes, ugvs)
        progress.stage(f"writing {len(database.messages)} messages as {kind}")
        text = dump(database, kind)
    with atomic_output(args.output, "w") as handle:
        handle.write(text)
    print(
        f"{args.output}: {len(database.messages)} messages, {len(database.nodes)} devices "
        f"({len(nodes)} node{'s' if len(nodes) != 1 else ''}, {ugvs} UGV{'s' if ugvs > 1 else ''})"
    )
    return 0


def devices(document: object, path: Path) -> tuple[list[int], int]:
    """The radio devices of a scenario or deployment file: node ids (the field's, the
    attackers' own, and any node id an attacker sent under) and the number of UGVs."""
    if not isinstance(document, dict) or not isinstance(document.get("nodes"), list):
        raise ValueError(f"{path}: not a scenario or deployment (no list of nodes)")
    nodes = {
        _id(node.get("id") if isinstance(node, dict) else None, path) for node in document["nodes"]
    }
    for attacker in document.get("attackers") or []:
        if isinstance(attacker, dict) and attacker.get("id") is not None:
            nodes.add(_id(attacker["id"], path))
        for sender in (attacker.get("sent") or {}) if isinstance(attacker, dict) else ():
            if str(sender).isdigit() and int(sender) <= MAX_NODE_ID:
                nodes.add(int(sender))
    navigation = document.get("navigation") or {}
    ugvs = (navigation.get("params") or {}).get("ugvs", 1) if isinstance(navigation, dict) else 1
    if isinstance(ugvs, bool) or ugvs not in range(1, len(ugv_ids()) + 1):
        raise ValueError(
            f"{path}: navigation.params.ugvs must be 1..{len(ugv_ids())}, got {ugvs!r}"
        )
    return sorted(nodes), ugvs


def _id(value: object, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_NODE_ID:
        raise ValueError(f"{path}: node ids must be integers 0..{MAX_NODE_ID}, got {value!r:.40}")
    return value

