"""Log-normal shadowing correlated over distance, one process per unordered link (Gudmundson 1991).

Model. Each link {a, b} carries a zero-mean Gaussian shadowing S (dB) of standard deviation sigma that
moves as a Gauss-Markov (AR(1)) process in the distance travelled (Gudmundson, Electronics Letters
27(23), 1991; the update TR 36.885 Annex A.1.4 uses):

    S_new = rho S_old + sqrt(1 - rho^2) sigma N,     rho = exp(-delta_d / d_corr),     N ~ N(0, 1),

so that corr(S(x), S(x + D)) = exp(-D / d_corr) for any split of D into steps: the update is the exact
discretisation of an Ornstein-Uhlenbeck process in distance, not an approximation valid for small steps.

Distance travelled by a link (`mode`):
- "travelled" (default): delta_d = |p_a - p_a,last| + |p_b - p_b,last|, the sum of both ends'
  displacements since the link was last updated. The correlation is then exp(-|da|/d_corr) *
  exp(-|db|/d_corr): Gudmundson's single-mobility model applied at each end, which reduces to it when
  one end is static, and keeps a platoon's links changing while the vehicles move together.
- "link_distance": delta_d = | |p_a - p_b| - |p_a - p_b|_last |, the change of the link length (one
  reading of TR 36.885's "change in distance"); a platoon at constant spacing then keeps its shadowing.

Reciprocity. The process is keyed by the unordered pair: (a, b) and (b, a) are the same link and get
the same value, as a reciprocal channel must.

Reproducibility. The innovation N of link {i, j} (i < j, node indices = rows of `positions`) at its
n-th update is a pure function of (seed, i, j, n): counter-based (SplitMix64 hashing, then Box-Muller),
not drawn from a shared stream. So a link's shadowing does not depend on which other links are updated,
or in which order, and the same calls with the same seed give the same values bit for bit.

Stationary start. A link's first value is drawn from N(0, sigma^2): the process is stationary from
its first sample, with no warm-up transient.

Cost. One `update` call for all 496 links of 32 vehicles is one numba loop over the links, about
25 us (see benchmarks/bench_link.py). The state is dense, one 64-byte record (a cache line) per node
pair (64 kB for 32 nodes, 23 MB for 600): meant for up to several hundred nodes.
"""
from __future__ import annotations

import functools
import math
import numbers

import numpy as np
from numba import njit

__all__ = ["ShadowingField", "all_pairs"]

_MODES = ("travelled", "link_distance")
_MASK64 = (1 << 64) - 1
_TWO_PI = 2.0 * math.pi
_TWO_POW_M53 = 2.0 ** -53


@njit(cache=True)
def _splitmix64(z):
    # SplitMix64 finaliser (Steele, Lea & Flood 2014): a bijection of uint64 with full avalanche.
    # Every operand is uint64 so the arithmetic wraps modulo 2^64, which the mixer relies on.
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def _normal(key, counter):
    # N(0, 1) from (link key, counter): Box-Muller on two hashed 53-bit uniforms, u1 in (0, 1].
    base = key + counter * np.uint64(2)
    h1 = _splitmix64(base)
    h2 = _splitmix64(base + np.uint64(1))
    u1 = (float(h1 >> np.uint64(11)) + 1.0) * _TWO_POW_M53
    u2 = float(h2 >> np.uint64(11)) * _TWO_POW_M53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(_TWO_PI * u2)


# A link's state, one 64-byte record (a cache line: a dense road updates ~10^6 scattered links a
# second): its value, its update count (0: never updated; exact in float64 up to 2^53) and where its
# two ends were at its last update (mode "travelled"), or its length then (mode "link_distance", in A).
_Z, _COUNT, _A, _B = 0, 1, 2, 5
_RECORD = 8


@njit(cache=True)
def _advance(pos, i, j, seed_key, state, by_link_distance, inv_dcorr):
    """Link {i, j} (i < j) advanced to the current positions; its new value (units of sigma). Indexes
    state[i, j, ...] element by element: a view of the record would cost an allocation per link."""
    key = _splitmix64(((np.uint64(i) << np.uint64(32)) | np.uint64(j)) ^ seed_key)
    noise = _normal(key, np.uint64(state[i, j, _COUNT]))
    if by_link_distance:
        d2 = 0.0
        for c in range(3):
            d2 += (pos[i, c] - pos[j, c]) ** 2
        dist = math.sqrt(d2)
        step = abs(dist - state[i, j, _A])
        state[i, j, _A] = dist
    else:
        da = 0.0
        db = 0.0
        for c in range(3):
            da += (pos[i, c] - state[i, j, _A + c]) ** 2
            db += (pos[j, c] - state[i, j, _B + c]) ** 2
            state[i, j, _A + c] = pos[i, c]
            state[i, j, _B + c] = pos[j, c]
        step = math.sqrt(da) + math.sqrt(db)
    if state[i, j, _COUNT] > 0:
        rho = math.exp(-step * inv_dcorr)
        state[i, j, _Z] = rho * state[i, j, _Z] + math.sqrt(1.0 - rho * rho) * noise
    else:
        state[i, j, _Z] = noise
    state[i, j, _COUNT] += 1.0
    return state[i, j, _Z]


@njit(cache=True)
def _update_links(pos, ii, jj, seed_key, state, by_link_distance, inv_dcorr, out):
    # Sequential over links, so a link listed twice in one call is advanced by 0 m the second time and
    # returns the same value both times.
    for p in range(ii.size):
        out[p] = _advance(pos, ii[p], jj[p], seed_key, state, by_link_distance, inv_dcorr)


@njit(cache=True)
def _add_grid(pos, tx, rx, seed_key, state, by_link_distance, inv_dcorr, std_db, loss_db):
    # Every (tx[t], rx[r]) link, row-major, as _update_links of those pairs, each link's shadowing in dB
    # (std_db times its value) added to loss_db[t, r].
    for t in range(tx.size):
        for r in range(rx.size):
            i, j = min(tx[t], rx[r]), max(tx[t], rx[r])
            if i == j:
                raise ValueError("a node has no link to itself: tx and rx must not share a node")
            loss_db[t, r] += std_db * _advance(pos, i, j, seed_key, state, by_link_distance, inv_dcorr)


def _cache_aligned(shape) -> np.ndarray:
    """Zeros of `shape` (float64, last axis one 64-byte record) starting on a 64-byte boundary."""
    n = int(np.prod(shape))
    raw = np.zeros(n + _RECORD)
    skip = (-raw.ctypes.data % 64) // 8
    return raw[skip:skip + n].reshape(shape)


def all_pairs(n_nodes: int) -> np.ndarray:
    """All unordered links (i, j), i < j, of n_nodes nodes, shape (n(n-1)/2, 2), row-major upper triangle."""
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, numbers.Integral) or n_nodes < 0:
        raise ValueError(f"n_nodes must be an integer >= 0, got {n_nodes!r}")
    return _all_pairs(int(n_nodes)).copy()


@functools.lru_cache(maxsize=64)
def _all_pairs(n: int) -> np.ndarray:
    i, j = np.triu_indices(n, 1)
    out = np.stack([i, j], axis=1).astype(np.int64)
    out.flags.writeable = False
    return out


class ShadowingField:
    """Per-link log-normal shadowing, AR(1) in distance travelled, reciprocal and seeded (Gudmundson 1991).

    Parameters
    ----------
    std_db : shadowing standard deviation sigma in dB (TR 36.885 Table A.1.4-1: 3 LOS, 4 NLOS); 0 gives 0.
    decorrelation_m : d_corr in metres (TR 36.885: 10 urban, 25 freeway).
    seed : integer >= 0; the whole field is a pure function of it and of the positions passed.
    mode : "travelled" (default) or "link_distance", see the module docstring.

    Use: call `update(positions)` once per subframe with the current positions (N, 3) in metres, row i
    being node i (keep rows stable across calls); it returns the shadowing in dB of every link in
    `all_pairs(N)` order, or of the links in `pairs` (L, 2) if given (either order of a pair is fine).
    `matrix_db(positions)` does the same and returns the symmetric (N, N) matrix (zero diagonal) that an
    emulator indexes by [tx, rx]. The sign convention is the caller's: `radio.channel.link` treats it
    as a loss added to the path loss.
    """

    def __init__(self, std_db: float, decorrelation_m: float, seed: int, mode: str = "travelled") -> None:
        std = float(std_db)
        dcorr = float(decorrelation_m)
        if not math.isfinite(std) or std < 0:
            raise ValueError(f"std_db must be finite and >= 0, got {std_db!r}")
        if not dcorr > 0:
            raise ValueError(f"decorrelation_m must be > 0, got {decorrelation_m!r}")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
        self.std_db = std
        self.decorrelation_m = dcorr
        self.seed = int(seed)
        self.mode = mode
        # Kept as np.uint64: a plain int above 2^63 would not pass into the uint64 kernels.
        self._seed_key = np.uint64(_splitmix64(np.uint64(self.seed & _MASK64)))
        self.reset()

    def __repr__(self) -> str:
        return (f"ShadowingField(std_db={self.std_db:g}, decorrelation_m={self.decorrelation_m:g}, "
                f"seed={self.seed}, mode={self.mode!r})")

    def reset(self) -> None:
        """Forget every link: the next update starts each link afresh from its stationary draw."""
        self._cap = 0
        self._alloc(0)

    def _alloc(self, cap: int) -> None:
        state = _cache_aligned((cap, cap, _RECORD))  # [i, j], i < j: link {i, j}
        if self._cap:
            state[:self._cap, :self._cap] = self._state
        self._state = state
        self._cap = cap

    def _check_positions(self, positions) -> np.ndarray:
        try:
            pos = np.asarray(positions, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("positions must be an (N, 3) array of metres") from None
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ValueError(f"positions must have shape (N, 3) (or (N, 2)), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("positions must be finite")
        if pos.shape[1] == 2:
            pos = np.concatenate([pos, np.zeros((pos.shape[0], 1))], axis=1)
        return pos

    def _check_pairs(self, pairs, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
        if pairs is None:
            p = _all_pairs(n_nodes)
            return p[:, 0], p[:, 1]
        p = np.asarray(pairs)
        if p.size == 0:
            p = p.reshape(0, 2)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"pairs must have shape (L, 2), got {p.shape}")
        if p.dtype == bool or not np.issubdtype(p.dtype, np.integer):
            raise ValueError(f"pairs must hold integer node indices, got dtype {p.dtype}")
        p = p.astype(np.int64)
        if p.size and (p.min() < 0 or p.max() >= n_nodes):
            raise ValueError(f"pairs must index rows of positions, 0 .. {n_nodes - 1}")
        if np.any(p[:, 0] == p[:, 1]):
            raise ValueError("pairs must link two different nodes (a node has no link to itself)")
        return np.minimum(p[:, 0], p[:, 1]), np.maximum(p[:, 0], p[:, 1])

    def update(self, positions, pairs=None) -> np.ndarray:
        """Advance links by the distance travelled since their last update; shadowing in dB, shape (L,)."""
        pos = self._check_positions(positions)
        n = pos.shape[0]
        i, j = self._check_pairs(pairs, n)
        if n > self._cap:
            self._alloc(n)
        out = np.empty(i.size)
        _update_links(pos, i, j, self._seed_key, self._state, self.mode == "link_distance", 1.0 / self.decorrelation_m,
                      out)
        return self.std_db * out

    def update_between(self, positions: np.ndarray, tx: np.ndarray, rx: np.ndarray) -> np.ndarray:
        """`update` of every link (tx[t], rx[r]), as a (T, R) array in dB: for a caller that has checked
        its positions ((N, 3) finite floats) and node indices (int64, distinct within each link)."""
        out = np.zeros((tx.size, rx.size))
        self.add_between(positions, tx, rx, out)
        return out

    def add_between(self, positions: np.ndarray, tx: np.ndarray, rx: np.ndarray, loss_db: np.ndarray) -> None:
        """`update_between`, its (T, R) shadowing added into loss_db (float64, C order) in place."""
        if positions.shape[0] > self._cap:
            self._alloc(positions.shape[0])
        _add_grid(positions, tx, rx, self._seed_key, self._state, self.mode == "link_distance",
                  1.0 / self.decorrelation_m, self.std_db, loss_db)

    def matrix_db(self, positions) -> np.ndarray:
        """Update all links of the N nodes in `positions`; symmetric (N, N) shadowing in dB, zero diagonal."""
        pos = self._check_positions(positions)
        n = pos.shape[0]
        values = self.update(pos)
        out = np.zeros((n, n))
        p = _all_pairs(n)
        i, j = p[:, 0], p[:, 1]
        out[i, j] = values
        out[j, i] = values
        return out

    def value_db(self, a: int, b: int) -> float:
        """Current shadowing (dB) of link {a, b}, as of its last update (no advance)."""
        for v, what in ((a, "a"), (b, "b")):
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 0:
                raise ValueError(f"{what} must be a node index >= 0, got {v!r}")
        if a == b:
            raise ValueError("a and b must be different nodes")
        i, j = min(int(a), int(b)), max(int(a), int(b))
        if j >= self._cap or not self._state[i, j, _COUNT]:
            raise ValueError(f"link ({a}, {b}) has not been updated yet")
        return float(self.std_db * self._state[i, j, _Z])
