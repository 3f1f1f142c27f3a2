"""The one mission model: what a run is, whichever way it runs.

A ``Mission`` is frozen and serialisable: the field, the seed, the UGV and its ADC,
the protocol mode (hardening, authentication), channel and node faults and attacks,
and the scheduler's delivery delays.
``wsan navigate`` builds one from its options, a rehearsal's mission file holds one
(``write_mission``/``load_mission``), and ``run_mission`` runs one in-process; every
program of a rehearsal reads the same file, so all of them agree on all of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.delays import DEFAULT_DELAYS, MAX_DELAY_MS, check_delays, delays_text
from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.wire import BITRATE_RANGE, UNTIMED, Bitrates
from wsan_nav.firmware.node import NodeConfig
from wsan_nav.tools.faults import NodeFault, check_faults, parse_fault
from wsan_nav.tools.files import InputError, read_json, write_json
from wsan_nav.tools.levels import LevelsResult, bfs_levels, run_levels
from wsan_nav.tools.navigate import (
    NavigationParams,
    NavigationResult,
    controller_config,
    run_navigation,
    starts_of,
)
from wsan_nav.tools.network import default_node_config
from wsan_nav.tools.progress import NO_PROGRESS, Progress
from wsan_nav.tools.security import (
    Attack,
    check_attacks,
    deployment_key,
    parse_attack,
    with_sinkholes,
)
from wsan_nav.ugv.adc import AdcSpec, ParamError
from wsan_nav.ugv.controller.controller import ControllerConfig
from wsan_nav.ugv.plant.deployment import (
    Deployment,
    DeploymentError,
    check_seed,
    deployment_from_json,
)

if TYPE_CHECKING:
    from wsan_nav.tools.view.live import LiveView


@dataclass(frozen=True)
class Mission:
    """Everything every way of running a mission must agree on."""

    deployment: Deployment
    seed: int
    params: NavigationParams
    hardened: bool = False
    auth: bool = False
    channel: ChannelFaults = field(default_factory=ChannelFaults)
    faults: tuple[NodeFault, ...] = ()
    attacks: tuple[Attack, ...] = ()
    bitrates: Bitrates = UNTIMED
    delays: tuple[int, int] = DEFAULT_DELAYS  # the scheduler's delivery delays, MIN..MAX ms

    def __post_init__(self) -> None:
        check_delays(self.delays)

    @property
    def start(self) -> tuple[float, float]:
        """The UGV's start (a mission made by ``make_mission`` always has one)."""
        assert self.params.start is not None
        return self.params.start

    @property
    def paper_mode(self) -> bool:
        """The paper's protocol on a perfect channel, nobody failing or attacking."""
        return self == replace(
            self,
            hardened=False,
            auth=False,
            channel=ChannelFaults(),
            faults=(),
            attacks=(),
            bitrates=UNTIMED,
        )


def make_mission(deployment: Deployment, seed: int, params: NavigationParams, **mode) -> Mission:
    """A mission (``mode``: the other fields of ``Mission``), checked against its field;
    without a given start, the one ``wsan navigate`` would choose."""
    mission = Mission(deployment, seed, params, **mode)
    check_faults(list(mission.faults), deployment.n, navigation=True)
    check_attacks(list(mission.attacks), deployment.n)
    if params.start is None or len(params.other_starts) < params.ugvs - 1:
        levels = bfs_levels(deployment)
        first, *others = starts_of(params, deployment, [levels.get(n) for n in range(deployment.n)])
        starts = replace(params, start=first, other_starts=tuple(others))
        mission = replace(mission, params=starts)
    return mission


def check_rehearsable(mission: Mission, source: str) -> None:
    """A rehearsal's programs drive one UGV: refuse a mission of more, naming its
    ``source`` (the option or the mission file) and why."""
    if mission.params.ugvs > 1:
        raise ValueError(
            f"{source}: {mission.params.ugvs} UGVs, but a rehearsal runs one (its simulation "
            "frames SIM_RANGE and SIM_ACTUATOR name no UGV); run it with wsan navigate"
        )
    if mission.bitrates.timed:
        raise ValueError(
            f"{source}: bitrate {mission.bitrates}, but a rehearsal's buses (vcan, "
            "python-can-remote) have no bit timing; bit-time a mission with wsan navigate"
        )
    if mission.delays != DEFAULT_DELAYS:
        raise ValueError(
            f"{source}: delays {delays_text(mission.delays)} ms, but a rehearsal delivers on "
            "real time, with no delay model; give delays to wsan levels --delays"
        )


def run_mission(
    mission: Mission,
    bus_config: BusConfig,
    runtime: str = "sched",
    trace_path: str | Path | None = None,
    view: LiveView | None = None,
    progress: Progress = NO_PROGRESS,
) -> NavigationResult:
    """Run ``mission`` in one process on ``runtime`` over ``bus_config`` (so far on the
    default delivery delays only: Algorithm 2's run takes no others), ``view`` watching,
    ``progress`` told the stages."""
    if mission.delays != DEFAULT_DELAYS:
        raise ValueError(
            f"--delays {delays_text(mission.delays)}: a mission with Algorithm 2 runs on the "
            f"default {delays_text(DEFAULT_DELAYS)} ms so far; run Algorithm 1 alone with "
            "other delays: wsan levels --delays"
        )
    return run_navigation(
        mission.deployment,
        bus_config,
        runtime,
        mission.seed,
        mission.params,
        trace_path=trace_path,
        view=view,
        progress=progress,
        **_mode(mission),
    )


def run_mission_levels(
    mission: Mission,
    bus_config: BusConfig,
    runtime: str = "sched",
    trace_path: str | Path | None = None,
    progress: Progress = NO_PROGRESS,
) -> LevelsResult:
    """Run only Algorithm 1 of ``mission`` (its UGV parameters play no part)."""
    return run_levels(
        mission.deployment,
        bus_config,
        runtime,
        mission.seed,
        trace_path=trace_path,
        delays=mission.delays,
        progress=progress,
        **_mode(mission),
    )


def _mode(mission: Mission) -> dict:
    """The mission's mode as the keyword arguments of ``run_levels``/``run_navigation``."""
    return {
        "faults": mission.channel,
        "node_faults": list(mission.faults),
        "hardened": mission.hardened,
        "attacks": list(mission.attacks),
        "auth": mission.auth,
        "bitrates": mission.bitrates,
    }


def write_mission(mission: Mission, path: str | Path) -> Path:
    """Write the mission file (atomically): the deployment's JSON and ``mission``."""
    document = mission.deployment.to_json()
    params = asdict(mission.params)
    params["start"] = list(mission.start)
    document["mission"] = {
        "seed": mission.seed,
        "params": params,
        "mode": {"hardened": mission.hardened, "auth": mission.auth},
        "channel_faults": mission.channel.to_json(),
        "node_faults": [str(fault) for fault in mission.faults],
        "attacks": [str(attack) for attack in mission.attacks],
    }
    if mission.bitrates.timed:  # files of untimed missions stay as they were
        document["mission"]["bitrates"] = mission.bitrates.to_json()
    if mission.delays != DEFAULT_DELAYS:  # ... and of missions on the default delays
        document["mission"]["delays"] = list(mission.delays)
    write_json(path, document)
    return Path(path)


def load_mission(path: str | Path) -> Mission:
    """Read a mission file, checked exactly as the command line's options are, so that
    a bad value is refused before any program starts: ``DeploymentError`` naming the
    file and the key (``m.json: mission.params.adc.bits must be ...``). A file of an
    earlier version, without the mode, faults and attacks, is the paper's mode."""
    try:
        document = read_json(path, "mission file")
    except InputError as error:
        raise DeploymentError(str(error)) from None
    try:
        deployment = deployment_from_json(document)
        return _mission(_object(document.get("mission"), "mission"), deployment)
    except (DeploymentError, ParamError) as error:
        raise DeploymentError(f"{path}: {error}") from None


_OPTIONAL = {"mode", "channel_faults", "node_faults", "attacks", "bitrates", "delays"}


def _mission(entry: dict, deployment: Deployment) -> Mission:
    _keys(entry, {"seed", "params"}, _OPTIONAL, "mission")
    try:
        seed, params = check_seed(entry.get("seed")), _params(entry.get("params"), deployment)
    except ParamError as error:
        raise error.within("mission") from None
    mode = _object(entry.get("mode", {"hardened": False, "auth": False}), "mission.mode")
    _keys(mode, {"hardened", "auth"}, set(), "mission.mode")
    for key, value in mode.items():
        if not isinstance(value, bool):
            raise DeploymentError(f"'mission.mode.{key}' must be true or false, got {value!r}")
    channel = _object(entry.get("channel_faults", {}), "mission.channel_faults")
    _keys(channel, set(), {f.name for f in fields(ChannelFaults)}, "mission.channel_faults")
    try:
        faults = ChannelFaults(**channel)
    except (TypeError, ValueError) as error:
        raise DeploymentError(f"'mission.channel_faults': {error}") from None
    bitrates = _bitrates(entry.get("bitrates", {}))
    delays = _delays(entry.get("delays", list(DEFAULT_DELAYS)))
    try:
        return make_mission(
            deployment,
            seed,
            params,
            bitrates=bitrates,
            delays=delays,
            hardened=mode["hardened"],
            auth=mode["auth"],
            channel=faults,
            faults=tuple(parse_fault(t) for t in _strings(entry, "node_faults")),
            attacks=tuple(parse_attack(t) for t in _strings(entry, "attacks")),
        )
    except ValueError as error:
        raise DeploymentError(f"'mission': {error}") from None


def _bitrates(value: object) -> Bitrates:
    rates = _object(value, "mission.bitrates")
    _keys(rates, set(), {"net", "ugv"}, "mission.bitrates")
    for channel, rate in rates.items():
        low, high = BITRATE_RANGE
        if rate is not None and not (type(rate) is int and low <= rate <= high):
            raise DeploymentError(
                f"'mission.bitrates.{channel}' must be null or bit/s in {low}..{high}, "
                f"got {rate!r:.40}"
            )
    return Bitrates(**rates)


def _delays(value: object) -> tuple[int, int]:
    try:
        return check_delays(tuple(value) if isinstance(value, list) else value)
    except ValueError:
        raise DeploymentError(
            f"'mission.delays' must be [MIN, MAX] ms with 1 <= MIN <= MAX <= {MAX_DELAY_MS}, "
            f"got {value!r:.40}"
        ) from None


def _strings(entry: dict, key: str) -> list[str]:
    value = entry.get(key, [])
    if not (isinstance(value, list) and all(isinstance(item, str) for item in value)):
        raise DeploymentError(f"'mission.{key}' must be a list of strings, got {value!r:.40}")
    return value


_ONE_UGV = {"ugvs", "other_starts"}  # a file of an earlier version has one UGV


def _params(document: object, deployment: Deployment) -> NavigationParams:
    params = _object(document, "mission.params")
    expected = {f.name for f in fields(NavigationParams)} - _ONE_UGV
    _keys(params, expected, _ONE_UGV, "mission.params")
    adc = _object(params["adc"], "mission.params.adc")
    _keys(adc, {f.name for f in fields(AdcSpec)}, set(), "mission.params.adc")
    start = params["start"]
    try:
        try:
            spec = AdcSpec(**adc)
        except ParamError as error:
            raise error.within("adc") from None
        if start is None:
            raise ParamError("start", "is missing (a mission file always has one)")
        start = tuple(start) if isinstance(start, list) else start
        others = params.get("other_starts", [])
        if isinstance(others, list):
            others = tuple(tuple(p) if isinstance(p, list) else p for p in others)
        points = {"start": start, "other_starts": others}
        navigation = NavigationParams(**{**params, "adc": spec, **points})
        navigation.check_against(deployment)
    except ParamError as error:
        raise error.within("params") from None
    return navigation


def _object(value: object, key: str) -> dict:
    if not isinstance(value, dict):
        raise DeploymentError(f"not a mission file: '{key}' must be an object, got {value!r:.40}")
    return value


def _keys(document: dict, required: set[str], optional: set[str], key: str) -> None:
    """``document`` has every key of ``required`` and no key outside both sets."""
    for problem, names in (
        ("lacks", required - set(document)),
        ("has unknown", set(document) - required - optional),
    ):
        if names:
            raise DeploymentError(f"'{key}' {problem} keys: {', '.join(sorted(names))}")


def field_of(mission: Mission) -> tuple[Deployment, list[int]]:
    """The field every device sees: the deployment plus a node per sinkhole (their ids)."""
    return with_sinkholes(mission.deployment, list(mission.attacks))


def node_config(mission: Mission, runtime: str) -> NodeConfig:
    """The nodes' configuration of ``mission`` on ``runtime``'s clock, as the in-process
    run derives it (``run_navigation``)."""
    key = deployment_key(mission.seed) if mission.auth else None
    late_ms = mission.channel.extra_delay_ms
    deployment, _ = field_of(mission)
    return default_node_config(
        deployment, runtime, mission.seed, mission.hardened, key, late_ms, mission.params.ugvs
    )


def ugv_config(mission: Mission, runtime: str) -> ControllerConfig:
    """The controller's configuration of ``mission`` on ``runtime``'s clock."""
    config = controller_config(
        mission.params, runtime, mission.seed, mission.hardened, mission.channel.extra_delay_ms
    )
    return replace(config, auth_key=deployment_key(mission.seed) if mission.auth else None)
