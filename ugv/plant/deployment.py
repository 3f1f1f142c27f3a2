"""Deployments: where the nodes are, which are targets, and the unit-disk graph.

This is plant-side knowledge (geometry). Firmware never sees it; the radio medium
only gets each node's neighbour set.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np

DEFAULT_NODES = 400
DEFAULT_AREA = (800.0, 600.0)
DEFAULT_DENSITY = 10.0
MAX_NODES = 32766  # node ids 0..32765 fit the frame id's sender bits


class DeploymentError(ValueError):
    """A deployment that cannot be built or read."""


def rc_for_density(nodes: int, width: float, height: float, density: float) -> float:
    """r_c giving density sigma = n * pi * r_c^2 / area."""
    return math.sqrt(density * width * height / (nodes * math.pi))


def density_of(nodes: int, width: float, height: float, rc: float) -> float:
    """The paper's network density sigma = n * pi * r_c^2 / area."""
    return nodes * math.pi * rc * rc / (width * height)


def unit_disk_edges(positions: np.ndarray, rc: float) -> list[tuple[int, int]]:
    """Every pair of nodes at distance <= r_c, found through a grid of r_c cells."""
    cells: dict[tuple[int, int], list[int]] = {}
    for index, (x, y) in enumerate(positions):
        cells.setdefault((int(x // rc), int(y // rc)), []).append(index)
    limit = rc * rc * (1 + 1e-9)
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
        if not (math.isfinite(self.rc) and self.rc > 0):
            raise DeploymentError(f"r_c must be a positive number, got {self.rc}")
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
    if not 1 <= count <= n:
        raise DeploymentError(f"--targets must be between 1 and the number of nodes ({n})")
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
    rc = _resolve_rc(nodes, width, height, rc, density)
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
    if rc is None:
        rc = math.sqrt(2.0 * width * height / (math.sqrt(3.0) * nodes))
    elif not (math.isfinite(rc) and rc > 0):
        raise DeploymentError(f"r_c must be a positive number, got {rc}")
    row_height = rc * math.sqrt(3.0) / 2.0
    points = []
    for row in range(int(height // row_height) + 1):
        offset = rc / 2.0 if row % 2 else 0.0
        x = offset
        while x <= width:
            points.append((x, row * row_height))
            x += rc
    if len(points) > MAX_NODES:
        raise DeploymentError(f"lattice of {len(points)} nodes exceeds {MAX_NODES}")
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
    """Read a deployment (or a scenario file written by ``--scenario-out``)."""
    try:
        document = json.loads(Path(path).read_text())
        nodes = sorted(document["nodes"], key=lambda node: int(node["id"]))
        if [int(node["id"]) for node in nodes] != list(range(len(nodes))):
            raise DeploymentError(f"{path}: node ids must be 0..n-1")
        positions = np.array([[float(node["x"]), float(node["y"])] for node in nodes])
        targets = tuple(int(node["id"]) for node in nodes if node.get("target"))
        xs, ys = (positions[:, 0], positions[:, 1]) if len(nodes) else ([0.0], [0.0])
        width = float(document.get("width", max(xs)))
        height = float(document.get("height", max(ys)))
        return Deployment(
            positions, float(document["rc"]), targets, width, height, "file", document.get("seed")
        )
    except FileNotFoundError:
        raise DeploymentError(f"{path}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError) as error:
        if isinstance(error, DeploymentError):
            raise
        raise DeploymentError(f"{path}: not a deployment file ({error})") from None


def _check_field(nodes: int, width: float, height: float) -> None:
    if not 1 <= nodes <= MAX_NODES:
        raise DeploymentError(f"--nodes must be between 1 and {MAX_NODES}, got {nodes}")
    if not (width > 0 and height > 0 and math.isfinite(width) and math.isfinite(height)):
        raise DeploymentError(f"--area must be two positive numbers, got {width}x{height}")


def _resolve_rc(
    nodes: int, width: float, height: float, rc: float | None, density: float | None
) -> float:
    if rc is not None and density is not None:
        raise DeploymentError("give r_c or the density, not both")
    if rc is None:
        density = DEFAULT_DENSITY if density is None else density
        if not (math.isfinite(density) and density > 0):
            raise DeploymentError(f"density must be a positive number, got {density}")
        rc = rc_for_density(nodes, width, height, density)
    if not (math.isfinite(rc) and rc > 0):
        raise DeploymentError(f"r_c must be a positive number, got {rc}")
    return rc
