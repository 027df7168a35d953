"""The state hash of PROTOCOL.md section 10, vectorised with NumPy.

The reference (Appendix A) walks each chunk's 64 lanes one block of 64 words at a time. Here every
full chunk of 1024 agents is hashed at once: the lanes of all chunks form one ``(C, 64)`` array,
and the 6 arrays × 16 blocks of a chunk are folded in order, so one NumPy operation advances 64·C
lanes. The result is bit for bit Appendix A's (tested against it and against the server).
"""

from __future__ import annotations

from typing import Any

import numpy as np

OFFSET = 0xCBF29CE484222325
PRIME = 0x00000100000001B3
MASK = (1 << 64) - 1
LANES = 64
CHUNK = 1024

_P = np.uint64(PRIME)
_LANE_START = np.uint64(OFFSET) ^ np.arange(LANES, dtype=np.uint64)


def _fmix64(x: np.ndarray) -> np.ndarray:
    """MurmurHash3's finaliser on a u64 array (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(33))
    x = x * np.uint64(0xFF51AFD7ED558CCD)
    x = x ^ (x >> np.uint64(33))
    x = x * np.uint64(0xC4CEB9FE1A85EC53)
    out: np.ndarray = x ^ (x >> np.uint64(33))
    return out


def _fold(h: np.ndarray) -> np.ndarray:
    """Folds the lanes ``h[..., 0..63]`` into one u64 per row, lane 0 first, then finalises."""
    x = np.full(h.shape[:-1], OFFSET, dtype=np.uint64)
    for j in range(LANES):
        x = (x ^ h[..., j]) * _P
    return _fmix64(x)


def _lane_hash(words: np.ndarray) -> np.ndarray:
    """Lane hashes of chunks: ``words[c, a, i]`` is word i of array a of chunk c (u64).

    Every chunk has the same length m; word i goes to lane ``i mod 64``.
    """
    chunks, arrays, m = words.shape
    h = np.broadcast_to(_LANE_START, (chunks, LANES)).copy()
    full, rest = divmod(m, LANES)
    for a in range(arrays):
        w = words[:, a, :]
        for b in range(full):
            h ^= w[:, b * LANES : (b + 1) * LANES]
            h *= _P
        if rest:
            tail = h[:, :rest]
            tail ^= w[:, full * LANES :]
            tail *= _P
    return _fold(h)


def state_hash_arrays(target_q: Any, target_p: Any, agents: Any) -> int:
    """The state hash of a target (3 + 3 floats) and agents as an ``(N, 6)`` float64 array
    (each row q then p, agents in index order)."""
    a = np.asarray(agents, dtype=np.float64).reshape(-1, 6)
    # The IEEE-754 bits (a copy only when the input is not already contiguous float64).
    bits = np.ascontiguousarray(a).view(np.uint64)
    target = np.array([*target_q, *target_p], dtype=np.float64).view(np.uint64)
    head = int(_lane_hash(target.reshape(1, 6, 1))[0])
    n = bits.shape[0]
    full = n // CHUNK
    hashes: list[int] = []
    with np.errstate(over="ignore"):
        if full:
            # words[c, a, i] = component a of agent c·1024 + i
            words = bits[: full * CHUNK].reshape(full, CHUNK, 6).transpose(0, 2, 1)
            hashes.extend(int(v) for v in _lane_hash(words))
        if n % CHUNK or n == 0:
            last = bits[full * CHUNK :]
            hashes.append(int(_lane_hash(last.T.reshape(1, 6, last.shape[0]))[0]))
    h = head
    for hc in hashes:
        h = (h * PRIME + hc) & MASK
    return h


def state_hash(snapshot: Any) -> int:
    """Recomputes the state hash of a snapshot (PROTOCOL.md section 10) from its target and its
    agents, so a client can check what it received: ``state_hash(s) == s.state_hash``."""
    return state_hash_arrays(snapshot.target_q, snapshot.target_p, snapshot.agents)


def reference_state_hash(target_q: Any, target_p: Any, q: Any, p: Any) -> int:
    """PROTOCOL.md Appendix A verbatim (slow at large N): the oracle of the tests."""

    def hash_words(arrays: list[np.ndarray]) -> int:
        h = np.uint64(OFFSET) ^ np.arange(LANES, dtype=np.uint64)
        for arr in arrays:
            w = np.ascontiguousarray(arr, dtype="<f8").view("<u8")
            for s in range(0, len(w), LANES):
                blk = w[s : s + LANES]
                h[: len(blk)] = (h[: len(blk)] ^ blk) * np.uint64(PRIME)
        x = OFFSET
        for lane in h.tolist():
            x = ((x ^ lane) * PRIME) & MASK
        x ^= x >> 33
        x = (x * 0xFF51AFD7ED558CCD) & MASK
        x ^= x >> 33
        x = (x * 0xC4CEB9FE1A85EC53) & MASK
        return x ^ (x >> 33)

    q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    H = hash_words([np.array([v], dtype=np.float64) for v in (*target_q, *target_p)])
    for s in range(0, max(len(q), 1), CHUNK):
        c = slice(s, s + CHUNK)
        hc = hash_words([q[c, 0], q[c, 1], q[c, 2], p[c, 0], p[c, 1], p[c, 2]])
        H = (H * PRIME + hc) & MASK
    return H
