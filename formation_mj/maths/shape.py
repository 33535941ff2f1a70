"""What the viewer, the video and the run figure draw of a run: the formation's shape in the
group's frame, the desired positions, and errors as log10 series. Plain numpy, no rerun, no
matplotlib.

Group frame. Agent i is drawn at q_i - q_L and its desired slot at q_i^d - q_L^d (the first
three generalised coordinates; fewer are padded with zeros), where q_L = qa[:, 0] and
q_L^d = qa_des[:, 0]. The desired configuration is the run's q^d = S_W^-1 q_a^d (the
position-level map with the controller's constant weights), so q^d_i - q^d_{i+1} = q_E^d_i
exactly and the desired slots have the shape the controller is asked for, whatever the group's
path. For point masses and planar bodies these coordinates are metres in the plane.

Neighbours. The decomposition's formation coordinates are q_E_j = q_j - q_{j+1}: agents j and
j+1 are neighbours, and the links drawn are that chain (n - 1 segments, O(n)).

Log errors. An error series is (name, array (N, n, m), rows): :func:`error_series` lists the
run's (``e`` in decomposed rows; a physical error ``e_q = q - q_des``, where a run has one, in
agent rows). :func:`log_error_lines` turns each into log10 of max |.| (over the L row and over
all E rows, or over all agents; up to ``per_row_limit`` agents also per row), floored at
:data:`LOG_FLOOR` (exact zeros would be -inf). The viewer and the run figure draw every entry.
"""

from __future__ import annotations

import numpy as np

LOG_FLOOR = -16.0  # log10 of the smallest |e| drawn (float64 round-off is ~1e-16 relative)
PER_ROW_LIMIT = 32  # up to this many agents, one log line per E row as well


# -- desired configuration ------------------------------------------------------------------------
def desired_q(scenario, plant, result, rows: np.ndarray) -> np.ndarray:
    """q^d at the given rows, (F, n, m): the run's position-level map S_W^-1 q_a^d
    (``Result.q_des``, see :func:`formation_mj.maths.decomposition.desired_configuration`)."""
    return np.ascontiguousarray(result.q_des[rows])


# -- the group's frame ----------------------------------------------------------------------------
def to_3d(x: np.ndarray) -> np.ndarray:
    """The first three coordinates of (..., m), zero-padded to (..., 3)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros(x.shape[:-1] + (3,))
    k = min(3, x.shape[-1])
    out[..., :k] = x[..., :k]
    return out


def group_frame(result, qd: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q_i - q_L, q_i^d - q_L^d) at ``rows``, each (F, n, 3) (see the module docstring)."""
    rel = result.q[rows] - result.qa[rows, :1]
    rel_des = qd - result.qa_des[rows, :1]
    return to_3d(rel), to_3d(rel_des)


def chain_links(n: int) -> np.ndarray:
    """(n - 1, 2) the neighbour pairs (j, j + 1) of the formation coordinates."""
    j = np.arange(max(n - 1, 0))
    return np.stack([j, j + 1], axis=1)


def frame_extent(points: np.ndarray, minimum: float = 1e-3) -> float:
    """Half the largest x-y-z spread of points (..., 3) about their centre, at least ``minimum``."""
    lo, hi = bounds(points)
    return max(float(np.max(hi - lo)) / 2, minimum)


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) over points (..., k) per coordinate, each (k,): the values of
    ``p.min(axis=0)``, ``p.max(axis=0)``, reduced along contiguous rows of the transpose
    (numpy reduces an (M, 3) array's axis 0 three values at a time: ~20x slower)."""
    p = np.ascontiguousarray(np.reshape(points, (-1, np.shape(points)[-1])).T)
    return p.min(axis=1), p.max(axis=1)


def row_max(x: np.ndarray) -> np.ndarray:
    """max over every axis but the first of x (N, ...) -> (N,): the values of
    ``x.max(axis=(1, ...))``, reduced over the contiguous columns of the transpose (numpy
    reduces a few trailing values at a time, one row after another: ~20x slower for (5001, 8))."""
    if x.ndim < 2 or len(x) == 0:
        return x.max(axis=tuple(range(1, x.ndim)))
    x = np.reshape(x, (x.shape[0], int(np.prod(x.shape[1:]))))
    return np.ascontiguousarray(x.T).max(axis=0)


# -- errors across their whole range --------------------------------------------------------------
def error_series(result) -> list[tuple[str, np.ndarray, str]]:
    """The run's error series: (name, (N, n, m), rows), rows ``"decomposed"`` (row 0 the average
    system, rows 1.. the formation system) or ``"agents"`` (one row per agent)."""
    out = [("e", result.e, "decomposed")]
    e_q = getattr(result, "e_q", None)  # the physical error q - q_des, where the run has one
    if e_q is not None:
        out.append(("e_q", e_q, "agents"))
    return out


def log10_abs(x: np.ndarray) -> np.ndarray:
    """log10 |x|, floored at LOG_FLOOR (NaN stays NaN)."""
    with np.errstate(divide="ignore"):
        return np.maximum(np.log10(np.abs(x)), LOG_FLOOR)


def log_error_lines(name: str, err: np.ndarray, *, rows: str = "decomposed", per_row_limit: int = PER_ROW_LIMIT):
    """One error series as log10 lines: (values (N, K), labels (K,)).

    Decomposed rows: ``log10 max|{name}_L|``, ``log10 max|{name}_E|`` (over every E row) and, for
    at most ``per_row_limit`` agents, ``log10 max|{name}_E[j]|`` per E row (1-based). Agent rows:
    ``log10 max|{name}|`` over every agent and, up to the limit, ``log10 max|{name}[i]|`` per agent
    (0-based, as the agents' prefixes)."""
    a = np.abs(np.asarray(err, dtype=np.float64))
    N, n = a.shape[:2]
    if rows == "agents":
        cols, labels = [row_max(a)], [f"log10 max|{name}|"]
        if 1 < n <= per_row_limit:
            cols.extend(row_max(a[:, i]) for i in range(n))
            labels.extend(f"log10 max|{name}[{i}]|" for i in range(n))
        return log10_abs(np.stack(cols, axis=1)), labels
    cols = [row_max(a[:, 0])]
    labels = [f"log10 max|{name}_L|"]
    if n > 1:
        cols.append(row_max(a[:, 1:]))
        labels.append(f"log10 max|{name}_E|")
        if n <= per_row_limit and n > 2:
            cols.extend(row_max(a[:, j]) for j in range(1, n))
            labels.extend(f"log10 max|{name}_E[{j}]|" for j in range(1, n))
    return log10_abs(np.stack(cols, axis=1)), labels


def log_range(values, *, marks=(), floor: float = 10.0 ** LOG_FLOOR) -> tuple[float, float]:
    """(lo, hi) of a log axis showing ``values`` (arrays, any shapes) and the levels ``marks``
    (a threshold): a decade below the smallest positive finite one (not below ``floor``, where
    :func:`log10_abs` floors) and a decade above the largest. (floor, 1) when there is none."""
    parts = [np.ravel(np.asarray(v, dtype=np.float64)) for v in values] + [np.asarray(marks, dtype=np.float64)]
    v = np.concatenate(parts)
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        return floor, 1.0
    return max(floor, float(v.min()) / 10), 10 * float(v.max())
