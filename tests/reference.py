"""Slow, deliberately simple reference implementation used only by the tests.

This module re-implements the method of Larsson, Maity and Tsiotras, "Information-Theoretic
Abstractions for Planning in Agents with Computational Constraints", with plain Python loops,
numpy and scipy. It does not import ``planner_core``: it is an independent oracle that the fast
vectorised implementation is checked against. Clarity beats speed; grids are at most 32 x 32.

The geometry, the information tables and Q-tree search are written for any dimension d (the
paper's Def. ``def:nodeHyperCube``: hypercubes with 2^d children), and taken with d = 2
(quadtrees) and d = 3 (octrees, issue 23); below them, costs and paths are 2-D. In d
dimensions a node is ``(k, i_1, ..., i_d)``, a block ``(corner_1, ..., corner_d, size)`` and a
cell a d-tuple; the 2-D conventions below are the case d = 2.

Conventions
-----------
* ``occ`` is an ``(H, W)`` array of occupancy probabilities ``p(y=1 | cell)``. It is covered
  (conceptually) by ``TR x TC`` square tiles of side ``2**l``, the largest power of two with
  ``2**l <= min(H, W)``, ``TR = ceil(H / 2**l)``, ``TC = ceil(W / 2**l)``; each tile is one
  quadtree, planned as the paper says, and the tile roots are always expanded from the whole
  map. Padding cells (rows ``>= H`` or cols ``>= W``) are outside the world: zero prior mass,
  never a vertex, and they never contribute to block costs.
* A quadtree node is ``(k, i, j)``: depth ``k`` in ``0..l``, block side ``s = 2**(l - k)``,
  covering padded rows ``[i*s, (i+1)*s)`` and cols ``[j*s, (j+1)*s)``; the tile roots are the
  nodes ``(0, i, j)``.
* A leaf / block is ``(row, col, size)``: top-left padded cell and side length.
* Logarithms are base 2 (bits).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

Node = tuple[int, ...]
Block = tuple[int, ...]
Cell = tuple[int, ...]

GAMMA = 2.0
"""The constant ``gamma`` in ``M = 2**(d*l) * (lambda1 + epsilon*lambda2) + gamma``."""


# ----------------------------------------------------------------------------------------------
# Grid and quadtree geometry
# ----------------------------------------------------------------------------------------------


def reference_layout(*shape: int) -> tuple[int, ...]:
    """Return the tiles covering a grid: ``(l, tile_rows, tile_cols)`` (in d dimensions, ``l``
    and the tiles along each axis).

    The tile side ``2**l`` is the largest power of two that fits the shortest side; as many
    tiles as needed, side by side, cover the grid.

    Parameters
    ----------
    *shape : int
        Grid shape (``height, width`` in 2-D), each at least 1.

    Returns
    -------
    tuple of int
        ``l`` and the number of tiles along each axis.
    """
    if min(shape) < 1:
        raise ValueError(f"grid shape must be at least 1 a side, got {' x '.join(map(str, shape))}")
    level = 0
    while 2 ** (level + 1) <= min(shape):
        level += 1
    side = 2**level
    return (level, *(math.ceil(n / side) for n in shape))


def tile_roots(*shape: int) -> list[Node]:
    """Return the roots ``(0, i, j)`` of the tiles covering a grid (``(0, *index)`` in d
    dimensions), in row-major order.

    Parameters
    ----------
    *shape : int
        Grid shape.

    Returns
    -------
    list of tuple of int
        One root per tile, row by row.
    """
    _, *tiles = reference_layout(*shape)
    return [(0, *index) for index in np.ndindex(*tiles)]


def node_block(node: Node, levels: int) -> Block:
    """Return the block ``(row, col, size)`` covered by node ``(k, i, j)`` (``(*corner,
    size)`` for a node ``(k, *index)`` in d dimensions).

    Parameters
    ----------
    node : tuple of int
        The node ``(k, i, j)``.
    levels : int
        The padded level ``l``.

    Returns
    -------
    tuple of int
        ``(row, col, size)`` with ``size = 2**(levels - k)``.
    """
    k, *index = node
    if not 0 <= k <= levels:
        raise ValueError(f"depth {k} outside 0..{levels}")
    size = 2 ** (levels - k)
    return (*(i * size for i in index), size)


def node_children(node: Node) -> list[Node]:
    """Return the 2^d children ``(k+1, 2i+di, 2j+dj)`` of a node.

    Parameters
    ----------
    node : tuple of int
        The node ``(k, i, j)`` (``(k, *index)`` in d dimensions).

    Returns
    -------
    list of tuple of int
        The children in row-major order of their offsets: ``(di, dj) = (0,0), (0,1), (1,0),
        (1,1)`` in 2-D.
    """
    k, *index = node
    return [
        (k + 1, *(2 * i + d for i, d in zip(index, offset, strict=True)))
        for offset in itertools.product((0, 1), repeat=len(index))
    ]


def block_real_cells(block: Block, *shape: int) -> list[Cell]:
    """Return the real cells of a block, i.e. the block intersected with the grid.

    Parameters
    ----------
    block : tuple of int
        ``(row, col, size)`` in padded coordinates (``(*corner, size)`` in d dimensions).
    *shape : int
        Shape of the real grid (``height, width``).

    Returns
    -------
    list of tuple of int
        The cells ``(r, c)`` with ``r < height`` and ``c < width``, in row-major order.
    """
    *corner, size = block
    ranges = [range(start, min(start + size, n)) for start, n in zip(corner, shape, strict=True)]
    return list(itertools.product(*ranges))


def block_is_real(block: Block, *shape: int) -> bool:
    """Return whether a block holds at least one real cell.

    Parameters
    ----------
    block : tuple of int
        ``(row, col, size)`` in padded coordinates.
    *shape : int
        Shape of the real grid.

    Returns
    -------
    bool
        True when the block intersects the grid.
    """
    return len(block_real_cells(block, *shape)) > 0


# ----------------------------------------------------------------------------------------------
# Probabilities and information tables
# ----------------------------------------------------------------------------------------------


def _as_occ(occ: np.ndarray) -> np.ndarray:
    """Validate an occupancy grid and return it as a float64 array.

    Parameters
    ----------
    occ : numpy.ndarray
        Candidate ``(H, W)`` occupancy grid (or an ``(X, Y, Z)`` voxel volume).

    Returns
    -------
    numpy.ndarray
        The grid as float64.
    """
    arr = np.asarray(occ, dtype=np.float64)
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise ValueError(f"occupancy grid must be a non-empty 2-D or 3-D array, got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or np.any(arr > 1.0):
        raise ValueError("occupancy probabilities must lie in [0, 1]")
    return arr


def reference_prior(occ: np.ndarray, prior: np.ndarray | None = None) -> np.ndarray:
    """Return the cell prior ``p(x)`` on the real grid.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid (only its shape is used).
    prior : numpy.ndarray, optional
        Non-negative ``(H, W)`` weights; normalised to sum 1. Uniform when omitted.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float64 masses summing to 1.
    """
    grid = _as_occ(occ)
    if prior is None:
        return np.full(grid.shape, 1.0 / grid.size)
    weights = np.asarray(prior, dtype=np.float64)
    if weights.shape != grid.shape:
        raise ValueError(f"prior shape {weights.shape} differs from grid shape {grid.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0.0):
        raise ValueError("prior must be finite and non-negative")
    total = 0.0
    for cell in np.ndindex(*grid.shape):
        total += float(weights[cell])
    if total <= 0.0:
        raise ValueError("prior must have positive total mass")
    return weights / total


def node_mass_and_occupancy(
    occ: np.ndarray, mass: np.ndarray, node: Node, levels: int
) -> tuple[float, float]:
    """Return ``p(n)`` and ``p(y=1 | n)`` for a quadtree node.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid.
    mass : numpy.ndarray
        ``(H, W)`` normalised prior.
    node : tuple of int
        The node ``(k, i, j)``.
    levels : int
        The padded level ``l``.

    Returns
    -------
    tuple of float
        ``(p(n), p(y=1|n))``; the occupancy is ``nan`` when ``p(n) = 0``.
    """
    total = 0.0
    weighted = 0.0
    for cell in block_real_cells(node_block(node, levels), *occ.shape):
        total += float(mass[cell])
        weighted += float(mass[cell]) * float(occ[cell])
    if total <= 0.0:
        return 0.0, math.nan
    return total, weighted / total


def entropy(probs: Iterable[float]) -> float:
    """Return the Shannon entropy in bits of a probability vector (``0 log 0 = 0``).

    Parameters
    ----------
    probs : iterable of float
        Probabilities summing to (about) 1.

    Returns
    -------
    float
        ``-sum p log2 p`` over the positive entries.
    """
    h = 0.0
    for p in probs:
        if p > 0.0:
            h -= p * math.log2(p)
    return h


def bernoulli_entropy(q: float) -> float:
    """Return the entropy in bits of a Bernoulli(q) distribution.

    Parameters
    ----------
    q : float
        Success probability; clipped into ``[0, 1]`` against rounding.

    Returns
    -------
    float
        ``H(q, 1 - q)``.
    """
    q = min(max(q, 0.0), 1.0)
    return entropy([q, 1.0 - q])


def reference_tables(
    occ: np.ndarray, prior: np.ndarray | None = None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Return the node-wise information gains ``DeltaI_Y`` and ``DeltaI_X``.

    For an interior node ``n`` with positive-mass children ``c_i`` and weights
    ``pi_i = p(c_i) / p(n)``: ``DeltaI_Y(n) = p(n) * JS_pi(Bern(q_1), ..., Bern(q_m))`` and
    ``DeltaI_X(n) = p(n) * H(pi)``; zero-mass nodes get 0 for both.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid.
    prior : numpy.ndarray, optional
        Non-negative ``(H, W)`` prior weights; uniform when omitted.

    Returns
    -------
    tuple of list of numpy.ndarray
        ``(Y, X)``, each a list over depths ``k = 0..l-1`` of ``(TR 2**k, TC 2**k)`` arrays
        (bits).
    """
    grid = _as_occ(occ)
    mass = reference_prior(grid, prior)
    levels, *tiles = reference_layout(*grid.shape)
    y_tables: list[np.ndarray] = []
    x_tables: list[np.ndarray] = []
    for k in range(levels):
        y_k = np.zeros([n * 2**k for n in tiles])
        x_k = np.zeros([n * 2**k for n in tiles])
        for index in np.ndindex(*y_k.shape):
            node_mass, _ = node_mass_and_occupancy(grid, mass, (k, *index), levels)
            if node_mass <= 0.0:
                continue
            weights = []
            params = []
            for child in node_children((k, *index)):
                child_mass, child_occ = node_mass_and_occupancy(grid, mass, child, levels)
                if child_mass > 0.0:
                    weights.append(child_mass / node_mass)
                    params.append(child_occ)
            mixture = sum(w * q for w, q in zip(weights, params, strict=True))
            js = bernoulli_entropy(mixture) - sum(
                w * bernoulli_entropy(q) for w, q in zip(weights, params, strict=True)
            )
            # JS >= 0 mathematically; clip tiny negative rounding noise.
            y_k[index] = node_mass * max(js, 0.0)
            x_k[index] = node_mass * entropy(weights)
        y_tables.append(y_k)
        x_tables.append(x_k)
    return y_tables, x_tables


def mutual_information(occ: np.ndarray, prior: np.ndarray | None = None) -> float:
    """Return ``I(X; Y)`` in bits between the cell ``X`` and the occupancy ``Y``.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid.
    prior : numpy.ndarray, optional
        Non-negative ``(H, W)`` prior weights; uniform when omitted.

    Returns
    -------
    float
        ``H(Y) - H(Y | X)``.
    """
    grid = _as_occ(occ)
    mass = reference_prior(grid, prior)
    marginal = 0.0
    conditional = 0.0
    for cell in np.ndindex(*grid.shape):
        marginal += float(mass[cell]) * float(grid[cell])
        conditional += float(mass[cell]) * bernoulli_entropy(float(grid[cell]))
    return bernoulli_entropy(marginal) - conditional


# ----------------------------------------------------------------------------------------------
# Q-tree search and leaves
# ----------------------------------------------------------------------------------------------


def _check_tables(y_tables: list[np.ndarray], x_tables: list[np.ndarray]) -> int:
    """Check table shapes and return the padded level ``l``.

    Parameters
    ----------
    y_tables, x_tables : list of numpy.ndarray
        Tables as returned by :func:`reference_tables`.

    Returns
    -------
    int
        The number of interior depths ``l``.
    """
    if len(y_tables) != len(x_tables):
        raise ValueError("Y and X tables have different numbers of levels")
    if not y_tables:
        return 0
    tiles = np.shape(y_tables[0])
    for k, (y_k, x_k) in enumerate(zip(y_tables, x_tables, strict=True)):
        shape = tuple(n * 2**k for n in tiles)
        if np.shape(y_k) != shape or np.shape(x_k) != shape:
            raise ValueError(f"tables at depth {k} must have shape {shape}")
    return len(y_tables)


def reference_q_value(
    y_tables: list[np.ndarray], x_tables: list[np.ndarray], beta: float, node: Node
) -> float:
    """Return ``Q(n; beta)`` by direct recursion (paper eqs. nodeWiseQfunction1/2).

    Parameters
    ----------
    y_tables, x_tables : list of numpy.ndarray
        Tables as returned by :func:`reference_tables`.
    beta : float
        Trade-off parameter, ``beta > 0``.
    node : tuple of int
        The node ``(k, i, j)``.

    Returns
    -------
    float
        ``max(DeltaL(n) + sum_c Q(c), 0)`` for interior nodes, 0 at depth ``l``.
    """
    levels = len(y_tables)
    k, *index = node
    if k >= levels:
        return 0.0
    delta_l = float(y_tables[k][tuple(index)]) - float(x_tables[k][tuple(index)]) / beta
    total = delta_l
    for child in node_children(node):
        total += reference_q_value(y_tables, x_tables, beta, child)
    return max(total, 0.0)


def reference_qtree(
    y_tables: list[np.ndarray], x_tables: list[np.ndarray], beta: float
) -> set[Node]:
    """Run Q-tree search and return the set of expanded (interior) nodes of ``T_beta``.

    Starting from every tile root, every current leaf ``n`` with ``Q(n) > 0`` (strictly) is
    expanded, until no leaf has positive ``Q``.

    Parameters
    ----------
    y_tables, x_tables : list of numpy.ndarray
        Tables as returned by :func:`reference_tables`.
    beta : float
        Trade-off parameter, ``beta > 0``.

    Returns
    -------
    set of tuple of int
        Expanded nodes ``(k, i, j)``; the empty set means the tree is the tile roots only.
    """
    if not beta > 0.0:
        raise ValueError(f"beta must be positive, got {beta}")
    if not _check_tables(y_tables, x_tables):
        return set()
    expanded: set[Node] = set()
    frontier: list[Node] = [(0, *index) for index in np.ndindex(*np.shape(y_tables[0]))]
    while frontier:
        node = frontier.pop()
        if reference_q_value(y_tables, x_tables, beta, node) > 0.0:
            expanded.add(node)
            frontier.extend(node_children(node))
    return expanded


def reference_leaves(expanded: Iterable[Node], levels: int, *shape: int) -> list[Block]:
    """Return the real leaves of the tree with the given expanded set.

    Parameters
    ----------
    expanded : iterable of tuple of int
        Expanded nodes ``(k, i, j)``; must form trees rooted at the tile roots with ``k < l``.
    levels : int
        The tile depth ``l``.
    *shape : int
        Shape of the real grid (``height, width``).

    Returns
    -------
    list of tuple of int
        Sorted leaves ``(row, col, size)`` holding at least one real cell.
    """
    expanded_set = set(expanded)
    visited: set[Node] = set()
    leaves: list[Block] = []

    def visit(node: Node) -> None:
        if node in expanded_set:
            if node[0] >= levels:
                raise ValueError(f"node {node} at depth {node[0]} cannot be expanded")
            visited.add(node)
            for child in node_children(node):
                visit(child)
        else:
            block = node_block(node, levels)
            if block_is_real(block, *shape):
                leaves.append(block)

    if levels != reference_layout(*shape)[0]:
        raise ValueError(f"a {shape} grid has tiles of depth other than {levels}")
    for root in tile_roots(*shape):
        visit(root)
    if visited != expanded_set:
        raise ValueError(f"expanded nodes not reachable from the root: {expanded_set - visited}")
    return sorted(leaves)


def _real_box(block: Block, *shape: int) -> list[tuple[int, int]]:
    """Return the real part of a block as half-open bounds per axis, ``[(r0, r1), (c0, c1)]``.

    Parameters
    ----------
    block : tuple of int
        ``(row, col, size)``.
    *shape : int
        Shape of the real grid.

    Returns
    -------
    list of tuple of int
        ``[start, end)`` per axis; empty along an axis when ``start >= end``.
    """
    *corner, size = block
    return [(start, min(start + size, n)) for start, n in zip(corner, shape, strict=True)]


def reference_leaf_edges(leaves: list[Block], *shape: int) -> set[frozenset[Block]]:
    """Return the edges of the leaf graph by brute force over all pairs.

    Two leaves are neighbours iff their real parts share a side of positive length (a face of
    positive area in 3-D: they touch along one axis and overlap along every other; corner
    and edge contact do not count).

    Parameters
    ----------
    leaves : list of tuple of int
        Leaves ``(row, col, size)``.
    *shape : int
        Shape of the real grid (``height, width``).

    Returns
    -------
    set of frozenset
        Each edge as ``frozenset({leaf_a, leaf_b})``.
    """
    boxes = np.array([_real_box(leaf, *shape) for leaf in leaves], dtype=np.int64).reshape(
        len(leaves), len(shape), 2
    )
    lo, hi = boxes[..., 0], boxes[..., 1]
    real = np.flatnonzero((lo < hi).all(axis=1))
    edges: set[frozenset[Block]] = set()
    for n, a in enumerate(real):  # leaf a against every later leaf b, all axes at once
        b = real[n + 1 :]
        overlaps = np.minimum(hi[a], hi[b]) - np.maximum(lo[a], lo[b])
        touch = (hi[a] == lo[b]) | (hi[b] == lo[a])
        positive = overlaps > 0
        others_overlap = positive.sum(axis=1, keepdims=True) - positive == len(shape) - 1
        for other in b[(touch & others_overlap).any(axis=1)]:
            edges.add(frozenset((leaves[a], leaves[other])))
    return edges


# ----------------------------------------------------------------------------------------------
# Costs and paths
# ----------------------------------------------------------------------------------------------


def reference_cell_costs(
    occ: np.ndarray, epsilon: float, lambda1: float, lambda2: float
) -> tuple[np.ndarray, float]:
    """Return the finest-resolution cell costs (paper eq. FRPcost) and the penalty ``M``.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid.
    epsilon : float
        Feasibility threshold in ``[0, 1]``.
    lambda1 : float
        Per-cell cost in ``(0, 1]``.
    lambda2 : float
        Occupancy weight in ``[0, 1]``.

    Returns
    -------
    tuple
        ``(c, M)``: ``c`` is ``(H, W)`` float64 with ``c = lambda1 + lambda2 * p`` where
        ``p <= epsilon`` and ``M`` elsewhere; ``M = n * (lambda1 + epsilon*lambda2) + 2`` with
        ``n = TR TC 4**l`` the cells of the tiles, padding included (the paper's ``2**(d l)``
        for one tile; in 3-D, the tiles' voxels), so that M exceeds the cost of any feasible
        path.
    """
    grid = _as_occ(occ)
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
    if not 0.0 < lambda1 <= 1.0:
        raise ValueError(f"lambda1 must lie in (0, 1], got {lambda1}")
    if not 0.0 <= lambda2 <= 1.0:
        raise ValueError(f"lambda2 must lie in [0, 1], got {lambda2}")
    levels, *tiles = reference_layout(*grid.shape)
    forest_cells = math.prod(tiles) * (2.0**grid.ndim) ** levels  # 2^(d l) per tile
    big_m = forest_cells * (lambda1 + epsilon * lambda2) + GAMMA
    costs = np.zeros(grid.shape, dtype=np.float64)
    for cell in np.ndindex(*grid.shape):
        p = float(grid[cell])
        costs[cell] = lambda1 + lambda2 * p if p <= epsilon else big_m
    return costs, big_m


def reference_block_cost(c: np.ndarray, *block: int) -> float:
    """Return the sum of cell costs over the real cells of a block.

    Parameters
    ----------
    c : numpy.ndarray
        ``(H, W)`` cell costs.
    *block : int
        The block in padded coordinates: ``row, col, size`` (``*corner, size``).

    Returns
    -------
    float
        ``sum`` of ``c`` over the block intersected with the grid.
    """
    total = 0.0
    for cell in block_real_cells(block, *np.shape(c)):
        total += float(c[cell])
    return total


def _check_partition(leaves: list[Block], *shape: int) -> None:
    """Raise ``ValueError`` unless the leaves cover every real cell exactly once.

    Parameters
    ----------
    leaves : list of tuple of int
        Leaves ``(row, col, size)``.
    *shape : int
        Shape of the real grid.
    """
    count = np.zeros(shape, dtype=np.int64)
    for leaf in leaves:
        for cell in block_real_cells(leaf, *shape):
            count[cell] += 1
    if np.any(count != 1):
        raise ValueError("leaves do not partition the real cells")


def _leaf_index(leaves: list[Block], cell: Cell) -> int:
    """Return the index of the leaf holding a cell.

    Parameters
    ----------
    leaves : list of tuple of int
        Leaves ``(row, col, size)``.
    cell : tuple of int
        A real cell ``(r, c)``.

    Returns
    -------
    int
        Index into ``leaves``.
    """
    for index, (*corner, size) in enumerate(leaves):
        if all(start <= i < start + size for i, start in zip(cell, corner, strict=True)):
            return index
    raise ValueError(f"no leaf holds cell {cell}")


def _check_cell(cell: Cell, *shape: int) -> None:
    """Raise ``ValueError`` unless ``cell`` is a real cell.

    Parameters
    ----------
    cell : tuple of int
        Candidate cell ``(r, c)``.
    *shape : int
        Shape of the real grid (``height, width``).
    """
    if len(cell) != len(shape) or not all(0 <= i < n for i, n in zip(cell, shape, strict=True)):
        raise ValueError(f"cell {cell} outside the {' x '.join(map(str, shape))} grid")


def reference_abstract_cost(leaves: list[Block], c: np.ndarray, start: Cell, goal: Cell) -> float:
    """Return the optimal abstract path cost ``J`` on the leaf graph.

    ``J`` is the sum of block costs of every vertex on the path, start and goal included; the
    path is found by Dijkstra on the directed graph whose edge ``u -> v`` weighs the block cost
    of ``v``, and the start block's cost is added.

    Parameters
    ----------
    leaves : list of tuple of int
        Leaves ``(row, col, size)`` partitioning the real cells.
    c : numpy.ndarray
        ``(H, W)`` cell costs.
    start, goal : tuple of int
        Real cells ``(r, c)``.

    Returns
    -------
    float
        The optimal cost (``inf`` if the goal leaf is unreachable).
    """
    shape = np.shape(c)
    _check_cell(start, *shape)
    _check_cell(goal, *shape)
    _check_partition(leaves, *shape)
    costs = [reference_block_cost(c, *leaf) for leaf in leaves]
    index = {leaf: n for n, leaf in enumerate(leaves)}
    rows: list[int] = []
    cols: list[int] = []
    data: list[float] = []
    for edge in reference_leaf_edges(leaves, *shape):
        a, b = sorted(edge)
        rows += [index[a], index[b]]
        cols += [index[b], index[a]]
        data += [costs[index[b]], costs[index[a]]]
    graph = csr_matrix((data, (rows, cols)), shape=(len(leaves), len(leaves)))
    source = _leaf_index(leaves, start)
    target = _leaf_index(leaves, goal)
    dist = dijkstra(graph, directed=True, indices=source)
    return float(costs[source] + dist[target])


def reference_finest_cost(c: np.ndarray, start: Cell, goal: Cell) -> float:
    """Return the optimal finest-resolution path cost on the 4-connected grid (in 3-D, the
    6-connected voxel graph: face neighbours).

    Parameters
    ----------
    c : numpy.ndarray
        ``(H, W)`` cell costs (or ``(X, Y, Z)`` voxel costs).
    start, goal : tuple of int
        Real cells ``(r, c)``.

    Returns
    -------
    float
        Sum of cell costs along the optimal path, start and goal included.
    """
    shape = np.shape(c)
    _check_cell(start, *shape)
    _check_cell(goal, *shape)
    index = np.arange(math.prod(shape)).reshape(shape)
    rows_parts: list[np.ndarray] = []
    cols_parts: list[np.ndarray] = []
    for axis in range(len(shape)):  # each face pair, both ways
        low = tuple(slice(0, -1) if a == axis else slice(None) for a in range(len(shape)))
        high = tuple(slice(1, None) if a == axis else slice(None) for a in range(len(shape)))
        rows_parts += [index[low].ravel(), index[high].ravel()]
        cols_parts += [index[high].ravel(), index[low].ravel()]
    rows = np.concatenate(rows_parts)
    cols = np.concatenate(cols_parts)
    data = np.asarray(c, dtype=np.float64).ravel()[cols]
    n_cells = math.prod(shape)
    graph = csr_matrix((data, (rows, cols)), shape=(n_cells, n_cells))
    source = int(np.ravel_multi_index(start, shape))
    target = int(np.ravel_multi_index(goal, shape))
    dist = dijkstra(graph, directed=True, indices=source)
    return float(c[start] + dist[target])


def reference_is_eps_feasible(occ: np.ndarray, epsilon: float, blocks: Iterable[Block]) -> bool:
    """Return whether every real cell of every block has ``p(y=1|x) <= epsilon``.

    Parameters
    ----------
    occ : numpy.ndarray
        ``(H, W)`` occupancy grid.
    epsilon : float
        Feasibility threshold.
    blocks : iterable of tuple of int
        Blocks ``(row, col, size)``.

    Returns
    -------
    bool
        True when all real cells of all blocks are epsilon-feasible.
    """
    grid = _as_occ(occ)
    for block in blocks:
        for cell in block_real_cells(block, *grid.shape):
            if float(grid[cell]) > epsilon:
                return False
    return True


def assert_same_components(
    got_labels: np.ndarray, got_cells: np.ndarray, want_labels: np.ndarray, want_cells: np.ndarray
) -> None:
    """The same components, whatever their labels: label for label one to one, with the same
    cells per label (``*_cells[label]``; labels no cell holds must count none)."""
    np.testing.assert_array_equal(got_labels == 0, want_labels == 0)
    pairs = np.unique(np.stack([got_labels.ravel(), want_labels.ravel()]), axis=1)
    assert np.unique(pairs[0]).size == np.unique(pairs[1]).size == pairs.shape[1]
    np.testing.assert_array_equal(got_cells[pairs[0]], want_cells[pairs[1]])
    dead = np.setdiff1d(np.arange(got_cells.size), pairs[0])
    assert not got_cells[dead].any()
