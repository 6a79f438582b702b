"""g2o SE(3) pose graphs (VERTEX_SE3:QUAT / EDGE_SE3:QUAT) in via gtsam.readG2o, out by hand.

gtsam converts g2o's (t, r) information order into its own (r, t) order on reading, so
``G2oEdge.information`` is in this package's (rx, ry, rz, tx, ty, tz) order; the writer permutes it
back. Written by hand because gtsam.writeG2o prints 6 significant digits: a vertex at 98765.4321 m
came back 3.2 cm off, an information of 123456.789 as 123457. Here every number is written with
17 significant digits (a float64 round trip is exact), in the lines writeG2o gives.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend import factors as F
from backend.errors import G2oFormatError
from backend.types import NodeKey

log = logging.getLogger(__name__)


@dataclass
class G2oEdge:
    """T_i_j between vertex ids i and j; information (6, 6) in (rx, ry, rz, tx, ty, tz) order."""

    i: int
    j: int
    T_i_j: np.ndarray
    information: np.ndarray


@dataclass
class G2oGraph:
    """ids: (N,) vertex ids; poses: (N, 4, 4) vertex poses; edges in file order.
    node_keys: the NodeKey of each vertex when exported from a PoseGraph (else empty)."""

    ids: np.ndarray
    poses: np.ndarray
    edges: list[G2oEdge]
    node_keys: list[NodeKey] = field(default_factory=list)

    def index_of(self) -> dict[int, int]:
        return {int(v): n for n, v in enumerate(self.ids)}


def read_g2o(path: Path | str) -> G2oGraph:
    """Read a 3-D g2o file; raises G2oFormatError for a missing, empty or non-SE3 file."""
    import gtsam

    path = Path(path)
    if not path.is_file():
        raise G2oFormatError(path, "file not found (expected a g2o file with VERTEX_SE3:QUAT / EDGE_SE3:QUAT lines)")
    try:
        graph, values = gtsam.readG2o(str(path), True)
    except RuntimeError as exc:
        raise G2oFormatError(path, f"gtsam could not parse it as a 3-D g2o graph: {exc}") from exc
    ids = np.array(sorted(int(k) for k in values.keys()), dtype=np.int64)
    if len(ids) == 0:
        raise G2oFormatError(path, "no VERTEX_SE3:QUAT lines (is it a 2-D graph or another format?)")
    poses = np.array([F.from_pose3(values.atPose3(int(k))) for k in ids])
    edges = []
    for n in range(graph.size()):
        f = graph.at(n)
        if not isinstance(f, gtsam.BetweenFactorPose3):
            continue  # readG2o adds no priors for 3-D files; anything else is not an SE3 edge
        k = f.keys()
        edges.append(G2oEdge(int(k[0]), int(k[1]), F.from_pose3(f.measured()), np.asarray(f.noiseModel().information())))
    if not edges:
        raise G2oFormatError(path, "no EDGE_SE3:QUAT lines")
    return G2oGraph(ids, poses, edges)


def to_gtsam(g: G2oGraph):
    """(NonlinearFactorGraph of BetweenFactorPose3, Values) with the g2o vertex ids as keys."""
    import gtsam

    graph = gtsam.NonlinearFactorGraph()
    for e in g.edges:
        noise = gtsam.noiseModel.Gaussian.Information(F.check_information(e.information, f"g2o edge {e.i}-{e.j}"))
        graph.add(gtsam.BetweenFactorPose3(e.i, e.j, F.to_pose3(e.T_i_j), noise))
    values = gtsam.Values()
    for v, T in zip(g.ids, g.poses):
        values.insert(int(v), F.to_pose3(T))
    return graph, values


# g2o's (tx, ty, tz, rx, ry, rz) from this package's (rx, ry, rz, tx, ty, tz)
_G2O_ORDER = np.array([3, 4, 5, 0, 1, 2])


def _pose_fields(T: np.ndarray) -> list[float]:
    """x y z qx qy qz qw of a pose (the quaternion with qw >= 0, as gtsam writes it)."""
    q = F.to_pose3(T).rotation().toQuaternion()
    xyzw = np.array([q.x(), q.y(), q.z(), q.w()])
    if xyzw[3] < 0:
        xyzw = -xyzw
    return [*np.asarray(T, np.float64)[:3, 3], *xyzw]


def g2o_text(g: G2oGraph) -> str:
    """The g2o text of ``g``: VERTEX_SE3:QUAT lines in id order, then EDGE_SE3:QUAT lines with the
    upper triangle of each information in g2o's (t, r) order; 17 significant digits."""
    num = lambda vals: " ".join(f"{float(v):.17g}" for v in vals)  # noqa: E731
    lines = [f"VERTEX_SE3:QUAT {int(v)} {num(_pose_fields(T))}" for v, T in zip(g.ids, g.poses)]
    iu = np.triu_indices(6)
    for e in g.edges:
        info = F.check_information(e.information, f"g2o edge {e.i}-{e.j}")[np.ix_(_G2O_ORDER, _G2O_ORDER)]
        lines.append(f"EDGE_SE3:QUAT {int(e.i)} {int(e.j)} {num(_pose_fields(e.T_i_j))} {num(info[iu])}")
    return "\n".join(lines) + "\n"


def write_g2o(path: Path | str, g: G2oGraph) -> Path:
    """Write ``g`` as a 3-D g2o file, atomically (temp file in the same folder, then os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = g2o_text(g)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        Path(tmp).write_text(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def from_posegraph(pg) -> G2oGraph:
    """Export a backend.graph.PoseGraph's nodes (current estimates) and its between factors
    (odometry, verified place constraints, anchor links: without their robust kernels) as a
    G2oGraph with vertex ids 0..N-1 in (session, index) order; ``node_keys`` maps them back.
    Priors, GPS and position-only factors have no EDGE_SE3 form and are left out (logged)."""
    import gtsam

    from backend.keys import node_key

    node_keys = [NodeKey(s, i) for s in sorted(pg._sessions) for i in pg.keys(s)]
    gid = {node_key(k): n for n, k in enumerate(node_keys)}
    poses = np.array([pg.pose(k) for k in node_keys]).reshape(-1, 4, 4)
    edges, skipped = [], 0
    for rec in pg.records:
        f = rec.plain
        if rec.rejected or not isinstance(f, gtsam.BetweenFactorPose3):
            skipped += 1
            continue
        a, b = (int(k) for k in f.keys())
        if a not in gid or b not in gid:  # anchor links: the anchor is not a pose node
            skipped += 1
            continue
        edges.append(G2oEdge(gid[a], gid[b], F.from_pose3(f.measured()), np.asarray(f.noiseModel().information())))
    if skipped:
        log.info("g2o export: %d factors without an EDGE_SE3 form left out", skipped)
    return G2oGraph(np.arange(len(node_keys), dtype=np.int64), poses, edges, node_keys)


def to_posegraph(g: G2oGraph, params=None):
    """A backend.graph.PoseGraph holding ``g`` in session 0 (node index = vertex id): the first
    vertex gets a fixed prior (g2o fixes the gauge that way), every edge a between factor; the
    graph is not solved yet (call update() or optimize_batch())."""
    from backend.graph import PoseGraph

    pg = PoseGraph(params)
    for n, (v, T) in enumerate(zip(g.ids, g.poses)):
        if n == 0:
            pg.add_prior(NodeKey(0, int(v)), T, np.eye(6), fixed=True)
        else:
            pg.add_node(NodeKey(0, int(v)), T)
    for e in g.edges:
        pg.add_odometry(NodeKey(0, e.i), NodeKey(0, e.j), e.T_i_j, e.information)
    return pg
