"""Deployments: where the nodes are, which are targets, and the unit-disk graph.

This is plant-side knowledge (geometry). Firmware never sees it; the radio medium
only gets each node's neighbour set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np

from wsan_nav.tools.files import InputError, read_json
from wsan_nav.ugv.adc import HUGE, ParamError, check_int, check_magnitude
from wsan_nav.ugv.plant.limits import (
    DEFAULT_AREA,
    DEFAULT_DENSITY,
    DEFAULT_NODES,
    MAX_EDGES,
    MAX_HOPS,
    MAX_NODES,
    check_seed,
)


class DeploymentError(ValueError):
    """A deployment that cannot be built or read."""


def check_geometry(nodes: int, width: float, height: float, rc: float) -> None:
    """A field and an r_c the emulation can compute with, or ``ParamError`` naming
    ``width``, ``height`` or ``rc``: magnitudes whose squares are normal floats, a
    finite density, and a field at most ``MAX_HOPS`` r_c across (levels are 16 bits,
    and the nodes' settle time grows with the field's width in hops)."""
    check_magnitude("width", width)
    check_magnitude("height", height)
    check_magnitude("rc", rc)
    hops = math.hypot(width, height) / rc
    if hops > MAX_HOPS:
        raise ParamError(
            "rc",
            f"{rc:g} makes the {width:g}x{height:g} field {hops:.3g} hops across, "
            f"more than a level counts ({MAX_HOPS})",
        )
    density = density_of(nodes, width, height, rc)
    if not density <= HUGE:
        raise ParamError("rc", f"{rc:g} gives the density {density:.3g}, beyond {HUGE:.3g}")
    edges = nodes * min(density, nodes - 1) / 2  # each node hears about sigma others
    if edges > MAX_EDGES:
        raise ParamError(
            "rc",
            f"{rc:g} makes every node hear about {min(density, nodes - 1):.0f} others: "
            f"{edges:.3g} links, more than the {MAX_EDGES:,} the graph may hold",
        )


def rc_for_density(nodes: int, width: float, height: float, density: float) -> float:
    """r_c giving density sigma = n * pi * r_c^2 / area."""
    return math.sqrt(density * width * height / (nodes * math.pi))


def density_of(nodes: int, width: float, height: float, rc: float) -> float:
    """The paper's network density sigma = n * pi * r_c^2 / area."""
    return nodes * math.pi * rc * rc / (width * height)


def unit_disk_edges(positions: np.ndarray, rc: float) -> list[tuple[int, int]]:
    """Every pair of nodes at distance <= r_c (with a relative tolerance of 1e-9, as
    float error makes a lattice's edges a hair longer than r_c), found through a grid
    whose cells are as wide as that tolerance allows: then every pair within reach lies
    in neighbouring cells (with cells of exactly r_c, a pair a hair beyond r_c could lie
    two cells apart and be missed)."""
    reach = rc * (1 + 1e-9)
    cells: dict[tuple[int, int], list[int]] = {}
    for index, (x, y) in enumerate(positions):
        cells.setdefault((int(x // reach), int(y // reach)), []).append(index)
    limit = rc * rc * (1 + 1e-9) ** 2
    edges = []
    for (cx, cy), members in cells.items():
        near = [
            other
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            for other in cells.get((cx + dx, cy + dy), ())
        ]
        near_xy = positions[near]
        for i in members:
            d2 = ((near_xy - positions[i]) ** 2).sum(axis=1)
            edges.extend((i, near[k]) for k in np.flatnonzero(d2 <= limit) if near[k] > i)
    return edges


@dataclass
class Deployment:
    """Node positions, targets and r_c in a width x height field."""

    positions: np.ndarray
    rc: float
    targets: tuple[int, ...]
    width: float
    height: float
    kind: str = "random"
    seed: int | None = None
    _graph: nx.Graph | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=float).reshape(-1, 2)
        n = len(self.positions)
        if n == 0:
            raise DeploymentError("a deployment needs at least one node")
        if n > MAX_NODES:
            raise DeploymentError(f"at most {MAX_NODES} nodes fit the frame ids, got {n}")
        check_geometry(n, self.width, self.height, self.rc)
        if not np.isfinite(self.positions).all():
            raise DeploymentError("node positions must be finite numbers")
        if not self.targets:
            raise DeploymentError("a deployment needs at least one target node")
        bad = [t for t in self.targets if not 0 <= t < n]
        if bad:
            raise DeploymentError(f"target ids out of range 0..{n - 1}: {bad}")
        self.targets = tuple(sorted(set(self.targets)))

    @property
    def n(self) -> int:
        """Number of nodes."""
        return len(self.positions)

    @property
    def density(self) -> float:
        """sigma = n * pi * r_c^2 / area."""
        return density_of(self.n, self.width, self.height, self.rc)

    @property
    def graph(self) -> nx.Graph:
        """The unit-disk communication graph (nodes 0..n-1)."""
        if self._graph is None:
            graph = nx.Graph()
            graph.add_nodes_from(range(self.n))
            graph.add_edges_from(unit_disk_edges(self.positions, self.rc))
            self._graph = graph
        return self._graph

    def neighbours(self) -> dict[int, set[int]]:
        """Each node's neighbour set."""
        return {node: set(self.graph.adj[node]) for node in self.graph}

    def unreachable(self) -> list[int]:
        """Nodes with no path to any target."""
        reached = set().union(*(nx.node_connected_component(self.graph, t) for t in self.targets))
        return [node for node in range(self.n) if node not in reached]

    def d_estimate(self) -> int:
        """An operator's estimate of D in hops, from the field size alone."""
        return max(1, math.ceil(math.hypot(self.width, self.height) / self.rc))

    def to_json(self) -> dict:
        """The deployment as a JSON-able dict (the scenario file's core)."""
        return {
            "kind": self.kind,
            "seed": self.seed,
            "rc": self.rc,
            "width": self.width,
            "height": self.height,
            "nodes": [
                {"id": i, "x": float(x), "y": float(y), "target": i in self.targets}
                for i, (x, y) in enumerate(self.positions)
            ],
        }


def _pick_targets(rng: np.random.Generator, n: int, count: int) -> tuple[int, ...]:
    check_int("targets", count, 1, n)
    return tuple(int(t) for t in rng.choice(n, size=count, replace=False))


def random_deployment(
    nodes: int = DEFAULT_NODES,
    width: float = DEFAULT_AREA[0],
    height: float = DEFAULT_AREA[1],
    rc: float | None = None,
    density: float | None = None,
    targets: int = 1,
    seed: int = 1,
    resample: bool = False,
    max_attempts: int = 1000,
) -> Deployment:
    """n nodes uniform in the field; r_c given or from density; optionally resampled
    until every node can reach a target."""
    _check_field(nodes, width, height)
    check_seed(seed)
    rc = resolve_rc(nodes, width, height, rc, density)
    rng = np.random.default_rng(seed)
    for _ in range(max_attempts):
        positions = rng.uniform((0.0, 0.0), (width, height), size=(nodes, 2))
        deployment = Deployment(
            positions, rc, _pick_targets(rng, nodes, targets), width, height, "random", seed
        )
        if not resample or not deployment.unreachable():
            return deployment
    raise DeploymentError(
        f"no connected deployment in {max_attempts} draws: raise r_c or the density"
    )


def lattice_deployment(
    nodes: int = DEFAULT_NODES,
    width: float = DEFAULT_AREA[0],
    height: float = DEFAULT_AREA[1],
    rc: float | None = None,
    targets: int = 1,
    seed: int = 1,
) -> Deployment:
    """The equilateral-triangle lattice of the paper's Fig. 3, edge length r_c.

    Without r_c the edge is chosen so that about ``nodes`` points fill the field.
    """
    _check_field(nodes, width, height)
    check_seed(seed)
    if rc is None:
        rc = math.sqrt(2.0 * width * height / (math.sqrt(3.0) * nodes))
    check_geometry(1, width, height, rc)
    row_height = rc * math.sqrt(3.0) / 2.0
    points = []
    for row in range(int(height // row_height) + 1):
        offset = rc / 2.0 if row % 2 else 0.0
        x = offset
        while x <= width:
            points.append((x, row * row_height))
            if len(points) > MAX_NODES:  # stop here: memory follows the field, not r_c
                about = (height // row_height + 1) * (width // rc + 1)
                problem = f"{rc:g} makes a lattice of about {about:.3g} nodes, over {MAX_NODES}"
                raise ParamError("rc", problem)
            x += rc
    rng = np.random.default_rng(seed)
    return Deployment(
        np.array(points),
        rc,
        _pick_targets(rng, len(points), targets),
        width,
        height,
        "lattice",
        seed,
    )


def load_deployment(path: str | Path) -> Deployment:
    """Read a deployment (or a scenario file written by ``--scenario-out``).

    Everything in the file is checked before anything is built, and every problem is
    a one-line error naming the file: not JSON, not an object, a missing key, more
    nodes than frame ids, ids that are not exactly 0..n-1 (integers, not 1.5 or
    true), ``target`` other than true or false, a node outside the field.
    """
    try:
        document = read_json(path, "deployment file")
    except InputError as error:
        raise DeploymentError(str(error)) from None
    try:
        return deployment_from_json(document)
    except (DeploymentError, ParamError) as error:
        raise DeploymentError(f"{path}: {error}") from None


def deployment_from_json(document: object) -> Deployment:
    """The deployment a parsed deployment file describes (see ``load_deployment``)."""
    if not isinstance(document, dict):
        raise DeploymentError("not a deployment (a JSON object with 'nodes' and 'rc')")
    for key in ("nodes", "rc"):
        if key not in document:
            raise DeploymentError(f"not a deployment: no '{key}'")
    nodes = document["nodes"]
    if not isinstance(nodes, list) or not 1 <= len(nodes) <= MAX_NODES:
        raise DeploymentError(f"'nodes' must be a list of 1..{MAX_NODES} nodes")
    positions = np.empty((len(nodes), 2))
    seen = np.zeros(len(nodes), dtype=bool)
    targets = []
    for entry in nodes:
        node = _node_id(entry, len(nodes))
        if seen[node]:
            raise DeploymentError(f"node id {node} appears twice")
        seen[node] = True
        positions[node] = (_number(entry, "x", node), _number(entry, "y", node))
        target = entry.get("target", False)
        if not isinstance(target, bool):
            raise DeploymentError(f"node {node}: 'target' must be true or false, got {target!r}")
        if target:
            targets.append(node)
    width = document.get("width", float(positions[:, 0].max()))
    height = document.get("height", float(positions[:, 1].max()))
    _check_inside(positions, width, height)
    seed = document.get("seed")
    if seed is not None:
        check_seed(seed)
    return Deployment(positions, document["rc"], tuple(targets), width, height, "file", seed)


def _node_id(entry: object, n: int) -> int:
    if not isinstance(entry, dict):
        raise DeploymentError(f"a node must be an object with id, x, y, got {entry!r:.40}")
    node = entry.get("id")
    if not (isinstance(node, int) and not isinstance(node, bool) and 0 <= node < n):
        raise DeploymentError(f"node ids must be the integers 0..{n - 1}, got {node!r:.40}")
    return node


def _number(entry: dict, key: str, node: int) -> float:
    value = entry.get(key)
    if not (isinstance(value, int | float) and not isinstance(value, bool)):
        raise DeploymentError(f"node {node}: '{key}' must be a number, got {value!r:.40}")
    return float(value)


def _check_inside(positions: np.ndarray, width: object, height: object) -> None:
    check_magnitude("width", width)
    check_magnitude("height", height)
    outside = np.flatnonzero(
        ~((positions >= 0) & (positions <= np.array([width, height]))).all(axis=1)
    )
    if len(outside):
        x, y = positions[outside[0]]
        raise DeploymentError(
            f"node {outside[0]} at ({x:g}, {y:g}) is outside the {width:g}x{height:g} field"
        )


def _check_field(nodes: int, width: float, height: float) -> None:
    check_int("nodes", nodes, 1, MAX_NODES)
    check_magnitude("width", width)
    check_magnitude("height", height)


def resolve_rc(
    nodes: int, width: float, height: float, rc: float | None, density: float | None
) -> float:
    """r_c as given, or from the density; checked with the field (``ParamError``)."""
    if rc is not None and density is not None:
        raise DeploymentError("give r_c or the density, not both")
    if rc is None:
        density = check_magnitude("density", DEFAULT_DENSITY if density is None else density)
        rc = rc_for_density(nodes, width, height, density)
        try:
            check_geometry(nodes, width, height, rc)
        except ParamError as error:  # the density chose this r_c: name the density
            raise ParamError(
                "density", f"{density:g} gives r_c = {rc:.3g}, and r_c {error.problem}"
            ) from None
    check_geometry(nodes, width, height, rc)
    return rc
