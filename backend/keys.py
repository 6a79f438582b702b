"""Node keys: one gtsam symbol letter per session, 'a' for the per-session anchors.

Session 0 (the map) uses 'x' (X(i) in gtsam.symbol_shorthand), sessions 1.. use the letters of
``SESSION_LETTERS``; anchor of session s is Symbol('a', s) = T_map_session.
"""

from __future__ import annotations

from backend.types import NodeKey

SESSION_LETTERS = "xyzbcdefghijklmnopqrstuvw"  # 'a' is reserved for anchors
ANCHOR_LETTER = "a"
_MAX_INDEX = (1 << 56) - 1  # gtsam.Symbol packs the index into 56 bits


def session_letter(session: int) -> str:
    if not 0 <= session < len(SESSION_LETTERS):
        raise ValueError(f"session {session} out of range: the graph supports sessions 0..{len(SESSION_LETTERS) - 1}")
    return SESSION_LETTERS[session]


def node_key(key: NodeKey) -> int:
    """NodeKey -> gtsam integer key (Symbol(letter(session), index))."""
    import gtsam

    if not isinstance(key, NodeKey):
        raise TypeError(f"expected a backend.types.NodeKey, got {type(key).__name__}")
    if not 0 <= key.index <= _MAX_INDEX:
        raise ValueError(f"node index {key.index} out of range 0..2^56-1")
    return gtsam.Symbol(session_letter(key.session), key.index).key()


def anchor_key(session: int) -> int:
    import gtsam

    return gtsam.Symbol(ANCHOR_LETTER, session).key()


def from_gtsam_key(k: int) -> NodeKey:
    """gtsam integer key -> NodeKey (raises ValueError for an anchor or foreign key)."""
    import gtsam

    sym = gtsam.Symbol(k)
    letter = chr(sym.chr())
    if letter not in SESSION_LETTERS:
        raise ValueError(f"key {sym.string()} is not a pose node key")
    return NodeKey(SESSION_LETTERS.index(letter), int(sym.index()))
