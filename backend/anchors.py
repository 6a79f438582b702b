"""Per-session anchors: how a localization session is joined to the map frame.

A localization session starts in its own frame (its odometry's), and T_map_session is unknown.
The graph keeps such a session *pending*: its nodes, odometry and place constraints are buffered in
the session frame and not given to iSAM2. Each verified place constraint between a solved (map-frame)
node and a pending node implies one T_map_session; once ``anchor_min_votes`` of these agree, the
session is joined: the anchor variable Symbol('a', s) = T_map_session is created at the consensus,
every buffered node is initialised at T_map_session @ T_session_node, and the buffered factors go
into iSAM2. From then on the anchor is solved with everything else.

A pending session with GPS fixes is joined the same way by a rigid fit of its odometry positions
to the fixes (``_gps_vote``).

Why not an anchor variable in iSAM2 from the start: a robust kernel cannot pull a session that is
50 m / 90 deg off (every true constraint looks like an outlier and is down-weighted), and Gauss-
Newton from such a start is not reliable either. Initialising from consensus is what multi-session
systems do (e.g. ORB-SLAM3's map merging after a verified place match); the vote keeps a single
false match from placing the session.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from backend import factors as F
from backend.keys import anchor_key, node_key
from backend.records import FactorRecord
from backend.types import NodeKey, PlaceConstraint

log = logging.getLogger(__name__)


@dataclass
class SessionState:
    """Book-keeping of one session. ``local``: T_session_node (4, 4) of buffered nodes."""

    session: int
    anchored: bool
    guess: np.ndarray = field(default_factory=lambda: np.eye(4))  # T_map_session before anchoring
    local: dict[int, np.ndarray] = field(default_factory=dict)
    first_index: int | None = None
    votes: list[np.ndarray] = field(default_factory=list)  # candidate T_map_session (4, 4)
    gps: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (node index, map position (3,))
    join_on_first_node: bool = False  # anchor_session() was called before any node existed


def rotation_angle_deg(R: np.ndarray) -> float:
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def consensus(votes: list[np.ndarray], min_votes: int, trans_m: float, rot_deg: float) -> np.ndarray | None:
    """The vote with the most others within (trans_m, rot_deg) of it, if it has >= min_votes support
    (itself included); the consensus is that vote's pose. Returns None when no such cluster exists."""
    best, best_support = None, 0
    for a in votes:
        support = 0
        for b in votes:
            D = np.linalg.inv(a) @ b
            if np.linalg.norm(D[:3, 3]) <= trans_m and rotation_angle_deg(D[:3, :3]) <= rot_deg:
                support += 1
        if support > best_support:
            best, best_support = a, support
    return best if best_support >= min_votes else None


class SessionsMixin:
    """The session half of backend.graph.PoseGraph (state lives in the PoseGraph)."""

    def add_session_anchor(self, session: int, T_map_session_guess: np.ndarray | None = None) -> None:
        """Declare localization session ``session`` (>= 1), whose frame is unknown in the map frame.

        Its nodes are given in the session's own frame (add_node / add_odometry) and are buffered
        until ``anchor_min_votes`` verified place constraints to solved nodes agree on T_map_session
        (or :meth:`anchor_session` is called). The guess only places the session for display until then.
        """
        if session < 1:
            raise ValueError("session 0 is the map; localization sessions are 1, 2, ...")
        if session in self._sessions:
            raise ValueError(f"session {session} already exists")
        node_key(NodeKey(session, 0))  # validates the session number
        guess = np.eye(4) if T_map_session_guess is None else F.check_pose(T_map_session_guess, "T_map_session_guess")
        self._sessions[session] = SessionState(session, anchored=False, guess=guess.copy())
        self._nodes[session] = set()

    def anchor_session(self, session: int, T_map_session: np.ndarray, information: np.ndarray | None = None) -> None:
        """Join a pending session to the map at a known T_map_session (e.g. from GPS alignment).

        The anchor gets a prior there: ``information`` (6, 6), or by default the weak one, which
        keeps a session with no place constraints yet well posed without pinning it."""
        import gtsam

        st = self._session(session)
        if st.anchored or st.join_on_first_node:
            raise ValueError(f"session {session} is already anchored")
        T = F.check_pose(T_map_session, "T_map_session")
        info = self._weak_info if information is None else F.check_information(information, "anchor information")
        self._join(st, T)
        f = gtsam.PriorFactorPose3(anchor_key(session), F.to_pose3(T), F.gaussian(info, self._weak_info))
        self._add_record(FactorRecord("prior", f, f, frozenset() if st.anchored else frozenset({session})))

    def is_anchored(self, session: int) -> bool:
        return self._session(session).anchored

    def session_anchor(self, session: int) -> np.ndarray:
        """T_map_session (4, 4): the solved anchor (identity for session 0), or the guess if pending."""
        st = self._session(session)
        if session == 0:
            return np.eye(4)
        if not st.anchored:
            return st.guess.copy()
        return self._value(anchor_key(session))

    def _session(self, session: int) -> SessionState:
        if session not in self._sessions:
            raise KeyError(f"session {session} unknown: call add_session_anchor({session}) first")
        return self._sessions[session]

    def _join(self, st: SessionState, T_map_session: np.ndarray) -> None:
        if st.first_index is None:  # no node yet: join when the first one arrives
            st.guess, st.join_on_first_node = T_map_session.copy(), True
            return
        log.info("session %d joined to the map", st.session)
        st.anchored = True
        ka = anchor_key(st.session)
        self._new_values[ka] = T_map_session.copy()
        for idx, T_local in st.local.items():
            self._new_values[node_key(NodeKey(st.session, idx))] = T_map_session @ T_local
        first = st.local[st.first_index]
        link = F.to_pose3(first)
        import gtsam

        # bookkeeping link, stiff but not "fixed": 1e-6 against a weak anchor prior is a 1e16
        # condition number, which Cholesky reports as an indeterminate system
        noise = F.gaussian(F.sigmas_information(1e-3, 1e-3))
        f = gtsam.BetweenFactorPose3(ka, node_key(NodeKey(st.session, st.first_index)), link, noise)
        self._add_record(FactorRecord("anchor_link", f, f, frozenset()))
        st.local.clear()
        for rec in self.records:
            if not rec.inserted and rec.waits_on and all(self._sessions[s].anchored for s in rec.waits_on):
                rec.waits_on = frozenset()
                self._queue.append(rec)

    def _vote(self, c: PlaceConstraint, session: int) -> None:
        st = self._sessions[session]
        if c.j.session == session and self._sessions[c.i.session].anchored:
            T_map_session = self.pose(c.i) @ c.T_i_j @ np.linalg.inv(st.local[c.j.index])
        elif c.i.session == session and self._sessions[c.j.session].anchored:
            T_map_session = self.pose(c.j) @ np.linalg.inv(c.T_i_j) @ np.linalg.inv(st.local[c.i.index])
        else:
            return
        st.votes.append(T_map_session)
        p = self.params
        T = consensus(st.votes, p.anchor_min_votes, p.anchor_vote_trans_m, p.anchor_vote_rot_deg)
        if T is not None:
            self._join(st, T)

    def _gps_vote(self, session: int, index: int, position: np.ndarray) -> None:
        """Join a pending session by a rigid fit of its positions to its GPS fixes (when well posed)."""
        from evo.core.geometry import umeyama_alignment

        st = self._sessions[session]
        st.gps.append((index, position))
        p = self.params
        if len(st.gps) < p.anchor_min_gps:
            return
        local = np.array([st.local[i][:3, 3] for i, _ in st.gps])
        world = np.array([q for _, q in st.gps])
        sv = np.linalg.svd(local - local.mean(axis=0), compute_uv=False)
        if np.hypot(sv[1], sv[2]) / np.sqrt(len(local)) < p.anchor_gps_spread_m:
            return  # (nearly) on a line: the rotation about it is not observable yet
        R, t, _ = umeyama_alignment(local.T, world.T)
        rms = float(np.sqrt(np.mean(np.sum((local @ R.T + t - world) ** 2, axis=1))))
        if rms > p.anchor_gps_max_rms_m:
            log.debug("session %d: GPS fit rms %.2f m too large to anchor", session, rms)
            return
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        self._join(st, T)

