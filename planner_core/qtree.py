"""Q-tree search: the tree T_beta, as a threshold cut.

Paper, eqs. 12 and 13 (``eq:nodeWiseQfunction1``, ``eq:nodeWiseQfunction2``): for an
interior node, ``Q(n; beta) = max(Delta L(n; beta) + sum_c Q(c; beta), 0)`` with
``Delta L(n; beta) = Delta I_Y(n) - Delta I_X(n) / beta`` (eq. 11,
``eq:node-wiseDeltaL``), and Q = 0 at the finest level. Q-tree search expands,
from the root, every leaf whose Q is strictly positive.

Unrolling the recursion, ``Q(n; beta)`` is the best total of ``Delta L`` over
the rooted subtrees S of n (or 0), so ``Q(n; beta) > 0`` exactly when
``beta > beta_n = min_S sum_S Delta I_X / sum_S Delta I_Y``. That minimum ratio
is computed for all nodes at once, bottom-up, by merging each node with the
densest subtrees hanging below it (Horn's merging rule, kept in pairing heaps;
the nodes of one depth merge disjoint subtrees, so they run in parallel).
A node is expanded in T_beta exactly when beta exceeds ``beta*_n``, the largest
``beta_n`` along its path from the root; ``beta*`` never decreases going down,
so trees are nested in beta and the tree for any beta is a threshold cut that
visits only the tree's own nodes.

On a map of several tiles (:mod:`planner_core.numbering`) the search runs from
every tile root: the forest is the paper's tree with the levels above the
tile roots always expanded, each tile's Q values are its own, and the
propositions about Q-tree search (``thm:convQtreeSearch``) hold per tile.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from planner_core.arrays import patch_target, read_only
from planner_core.grid import Grid, VolumeGrid, leaves_below, real_child_nodes, tile_roots

if TYPE_CHECKING:
    from planner_core.sparse import SparseForest
from planner_core.information import InformationTables
from planner_core.numbering import (
    Forest,
    Layout,
    as_forest,
    block_of,
    corner_offsets,
    first_child,
    first_id,
    forest_first,
    forest_offsets,
    level_offsets,
    listed_parents,
    meeting_nodes,
    node_id,
    parent_index,
    parent_of,
    real_children,
)
from planner_core.parallel import KERNEL_LOCK

__all__ = [
    "NEVER",
    "ExpansionThresholds",
    "ancestors",
    "expansion_thresholds",
    "listed_thresholds",
    "patched_thresholds",
    "split_leaves",
    "split_marked",
]


@numba.njit(cache=True)
def _meld(a: int, b: int, key: np.ndarray, child: np.ndarray, sibling: np.ndarray) -> int:
    if a < 0:
        return b
    if b < 0:
        return a
    if key[b] > key[a]:
        a, b = b, a
    sibling[b] = child[a]
    child[a] = b
    return a


@numba.njit(cache=True)
def _pop(root: int, key, child, sibling) -> int:
    """Remove the root of a pairing heap; return the new root (two-pass pairing).

    The passes keep their lists in the sibling links, so the heaps of
    different nodes share no scratch space and can be merged in parallel.
    """
    # Left to right: meld pairs, stacking each result (last on top).
    stack = -1
    node = child[root]
    while node >= 0:
        other = sibling[node]
        if other < 0:
            sibling[node] = stack
            stack = node
            break
        following = sibling[other]
        sibling[node] = -1
        sibling[other] = -1
        paired = _meld(node, other, key, child, sibling)
        sibling[paired] = stack
        stack = paired
        node = following
    if stack < 0:
        return -1
    # Right to left: meld each into the result.
    merged = stack
    stack = sibling[merged]
    sibling[merged] = -1
    while stack >= 0:
        following = sibling[stack]
        sibling[stack] = -1
        merged = _meld(stack, merged, key, child, sibling)
        stack = following
    return merged


@numba.njit(cache=True, nogil=True, parallel=True)
def _node_betas(delta_y, delta_x, levels, tiles, corners_by_depth) -> np.ndarray:
    """beta_n = min over rooted subtrees S of n of sum_S dI_X / sum_S dI_Y, in d dimensions.

    Bottom-up over nodes. Each processed node becomes the root of a pairing
    heap of "blobs" keyed by density t = dI_Y / dI_X; the blob rooted at n is
    n's densest rooted subtree, and its heap children are the blobs hanging
    below it, none denser than n's. A node absorbs hanging blobs densest first
    while they are denser than what it has gathered. ``corners_by_depth[k]`` holds
    :func:`~planner_core.numbering.corner_offsets` of depth k.
    """
    key, gathered_y, gathered_x, child, sibling, beta = _blobs(delta_y.shape[0])

    for depth in range(levels - 1, -1, -1):
        first = forest_first(depth, tiles)
        below = forest_first(depth + 1, tiles)
        corners = corners_by_depth[depth]
        has_interior_children = depth + 1 < levels
        # Nodes of one depth merge disjoint subtrees' heaps: independent.
        for local in numba.prange(below - first):
            node = first + local
            y = delta_y[node]
            x = delta_x[node]
            heap = -1
            if has_interior_children:
                base = below + first_child(node - first, depth, tiles)
                for k in range(corners.shape[0]):
                    c = base + corners[k]
                    if key[c] > -np.inf:
                        heap = _meld(heap, c, key, child, sibling)
            _gather(node, heap, y, x, key, gathered_y, gathered_x, child, sibling, beta)
    return beta


@numba.njit(cache=True)
def _blobs(n):
    """Horn's merge's arrays for ``n`` nodes: each blob's density (key), its gathered
    ``dI_Y`` and ``dI_X``, the pairing heaps' links, and ``beta_n`` (inf until found)."""
    key = np.full(n, -np.inf)
    gathered_y = np.zeros(n)
    gathered_x = np.zeros(n)
    child = np.full(n, -1, dtype=np.int64)
    sibling = np.full(n, -1, dtype=np.int64)
    beta = np.full(n, np.inf)
    return key, gathered_y, gathered_x, child, sibling, beta


@numba.njit(cache=True, inline="always")
def _gather(node, heap, y, x, key, gathered_y, gathered_x, child, sibling, beta):
    """Horn's rule at one node whose children's blobs are melded in ``heap``: absorb them,
    densest first, while denser than what the node has gathered; keep its blob."""
    while heap >= 0 and (x <= 0.0 or key[heap] * x > y):
        y += gathered_y[heap]
        x += gathered_x[heap]
        heap = _pop(heap, key, child, sibling)
    if x > 0.0:
        key[node] = y / x
        if y > 0.0:
            beta[node] = x / y
    gathered_y[node] = y
    gathered_x[node] = x
    child[node] = heap


@numba.njit(cache=True, nogil=True)
def _listed_betas(delta_y, delta_x, child_start, children):
    """:func:`_node_betas` over listed nodes (ascending ids, so children after parents),
    the children of node ``i`` being ``children[child_start[i]:child_start[i + 1]]``."""
    key, gathered_y, gathered_x, child, sibling, beta = _blobs(delta_y.shape[0])
    for node in range(delta_y.shape[0] - 1, -1, -1):
        heap = -1
        for at in range(child_start[node], child_start[node + 1]):
            c = children[at]
            if key[c] > -np.inf:
                heap = _meld(heap, c, key, child, sibling)
        _gather(
            node,
            heap,
            delta_y[node],
            delta_x[node],
            key,
            gathered_y,
            gathered_x,
            child,
            sibling,
            beta,
        )
    return beta


NEVER = np.iinfo(np.int32).max
"""The rank of a node Q-tree search never expands."""


@dataclass(frozen=True, eq=False)
class ExpansionThresholds:
    """Per interior node, the beta above which Q-tree search expands it, and the order it does.

    Attributes
    ----------
    beta_star : ndarray of float64, shape (n_interior,)
        ``beta*_n``: node n is interior in T_beta exactly when
        ``beta > beta*_n`` (inf: never). Indexed by node id; read-only.
    node_beta : ndarray of float64, shape (n_interior,)
        ``beta_n``, the node's own threshold (``beta*_n`` is their largest along
        the path from the root), for :func:`patched_thresholds`; read-only.
    order : ndarray of int32
        The expansion order: the nodes with a finite ``beta*``, by ``beta*``
        and, among equal values, by id (so parents before children, as
        ``beta*`` never decreases going down). T_beta expands exactly the
        first ``expanded_count(beta)`` nodes, and every prefix of the order is
        a tree (its nodes' parents come before them).
    rank : ndarray of int32, shape (n_interior,)
        Each node's position in ``order`` (:data:`NEVER` if not in it).
    sorted_finite : ndarray of float64
        ``beta_star[order]``, ascending: the number of nodes expanded at beta
        is ``searchsorted(sorted_finite, beta)``.
    layout : Layout
        The forest's tiles.
    """

    beta_star: np.ndarray
    node_beta: np.ndarray
    order: np.ndarray
    rank: np.ndarray
    sorted_finite: np.ndarray
    layout: Layout | Forest

    @property
    def nbytes(self) -> int:
        """Memory held by the thresholds."""
        held = (self.beta_star, self.node_beta, self.order, self.rank, self.sorted_finite)
        return sum(a.nbytes for a in held)

    def expanded_count(self, beta: float) -> int:
        """Number of interior nodes of T_beta."""
        return int(np.searchsorted(self.sorted_finite, beta, side="left"))

    def grow(
        self, leaves: np.ndarray, count: int, grid: Grid | VolumeGrid | SparseForest
    ) -> tuple[np.ndarray, np.ndarray]:
        """Expand a tree by the first ``count`` nodes of the expansion order.

        Every leaf among those nodes opens, and below it every node among
        them; the other leaves stay. From T_beta' with ``count =
        expanded_count(beta)`` this gives T_beta (beta' <= beta); from any
        other tree, the smallest tree refining both. Costs O(size of the
        change). Only leaves holding a real cell are kept.

        Parameters
        ----------
        leaves : ndarray of int64
            Node ids of the current real leaves.
        count : int
            How many nodes of the expansion order to expand.
        grid : Grid, VolumeGrid or SparseForest
            The map, for which blocks are real (and, for a SparseForest, which nodes
            the thresholds list).

        Returns
        -------
        kept, created : ndarray of int64
            The leaves that stay, and the new leaves.
        """
        if isinstance(grid, Grid):
            return _descend(leaves, self.rank, count, _NONE_MARKED, False, grid)
        return _grow_volume(np.asarray(leaves, dtype=np.int64), self.rank, count, grid)

    def leaf_holding(self, cell: tuple[int, int], count: int) -> int:
        """The leaf holding a cell in the tree expanding the first ``count`` nodes of the order."""
        row, col = cell
        layout = self.layout
        node = node_id(0, row >> layout.levels, col >> layout.levels, layout)
        depth = 0
        while depth < layout.levels and self.rank[node] < count:
            depth += 1
            shift = layout.levels - depth
            node = node_id(depth, row >> shift, col >> shift, layout)
        return int(node)

    def leaves(self, beta: float, grid: Grid | VolumeGrid | SparseForest) -> np.ndarray:
        """Node ids of the real leaves of T_beta (the threshold cut)."""
        return np.concatenate(self.grow(tile_roots(grid), self.expanded_count(beta), grid))


_NONE_MARKED = np.zeros(0, dtype=np.bool_)


def _grow_volume(
    leaves: np.ndarray, rank: np.ndarray, count: int, grid: VolumeGrid | SparseForest
) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ExpansionThresholds.grow` in d dimensions, a depth of new leaves at a time;
    ``rank`` is over the grid's :meth:`~VolumeGrid.positions`."""

    def opening(nodes):
        at, listed = grid.positions(nodes)
        opens = np.zeros(nodes.shape, dtype=bool)
        opens[listed] = rank[at[listed]] < count
        return opens

    opens = opening(leaves)
    return leaves[~opens], leaves_below(real_child_nodes(leaves[opens], grid), opening, grid)


@numba.njit(cache=True, nogil=True)
def _descend_kernel(leaves, rank, count, marked, expand_all, layout, height, width):
    """Replace every leaf that opens by its real children, recursively.

    A node opens when it is interior and ``rank < count``, or ``marked``
    (when ``marked`` is not empty), or always, with ``expand_all``.
    Breadth-first: the kept leaves in their order, then the new leaves,
    level by level.
    """
    n_interior = first_id(layout.levels, layout)
    kept = np.empty(leaves.shape[0], dtype=np.int64)
    n_kept = 0
    created = np.empty(1024, dtype=np.int64)
    n_created = 0
    frontier = leaves
    first_pass = True
    while frontier.shape[0]:
        children = np.empty(4 * frontier.shape[0], dtype=np.int64)
        n_children = 0
        for node in frontier:
            opens = node < n_interior and (
                expand_all
                or (rank.shape[0] > 0 and rank[node] < count)
                or (marked.shape[0] > 0 and marked[node])
            )
            if opens:
                n_children += real_children(node, layout, height, width, children[n_children:])
            elif first_pass:
                kept[n_kept] = node
                n_kept += 1
            else:
                if n_created == created.shape[0]:
                    created = np.concatenate((created, np.empty(n_created, dtype=np.int64)))
                created[n_created] = node
                n_created += 1
        frontier = children[:n_children]
        first_pass = False
    return kept[:n_kept].copy(), created[:n_created].copy()


def _descend(
    leaves: np.ndarray,
    rank: np.ndarray,
    count: int,
    marked: np.ndarray,
    expand_all: bool,
    grid: Grid,
) -> tuple[np.ndarray, np.ndarray]:
    return _descend_kernel(
        read_only(np.asarray(leaves, dtype=np.int64)),
        read_only(rank),
        int(count),
        marked,
        expand_all,
        grid.layout,
        grid.height,
        grid.width,
    )


def split_leaves(
    leaves: np.ndarray, chosen: np.ndarray, grid: Grid
) -> tuple[np.ndarray, np.ndarray]:
    """Expand the chosen leaves all the way: each is replaced by its real cells.

    Parameters
    ----------
    leaves : ndarray of int64
        Node ids of the current real leaves.
    chosen : ndarray of bool, same shape
        Which leaves to expand.
    grid : Grid

    Returns
    -------
    kept, created : ndarray of int64
        The leaves that stay, and the cells that replace the chosen ones.
    """
    no_rank = np.empty(0, dtype=np.int32)
    cells_already, created = _descend(leaves[chosen], no_rank, 0, _NONE_MARKED, True, grid)
    return leaves[~chosen], np.concatenate([cells_already, created])


@numba.njit(cache=True, nogil=True)
def _mark_ancestors(nodes, layout, n_interior):
    marked = np.zeros(n_interior, dtype=np.bool_)
    found = np.empty(0, dtype=np.int64)
    count = 0
    first_below_roots = first_id(1, layout)
    for node in nodes:
        while node >= first_below_roots:
            node = parent_of(node, layout)
            if marked[node]:
                break
            marked[node] = True
            if count == found.shape[0]:
                found = np.concatenate((found, np.empty(max(64, count), dtype=np.int64)))
            found[count] = node
            count += 1
    return marked, found[:count].copy()


def ancestors(nodes: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """The ancestors of the given nodes: as a mask over the interior nodes (n_interior,), and
    as ids."""
    n_interior = int(level_offsets(grid.layout)[grid.levels])
    return _mark_ancestors(np.asarray(nodes, dtype=np.int64), grid.layout, n_interior)


def split_marked(
    leaves: np.ndarray, marked: np.ndarray, grid: Grid
) -> tuple[np.ndarray, np.ndarray]:
    """The smallest refinement of a tree in which every marked node is interior.

    With ``marked`` the mask of ``ancestors(nodes, grid)``, each of ``nodes`` becomes a
    leaf, unless the tree was finer there already (then its descendants
    are). Costs O(the change).

    Parameters
    ----------
    leaves : ndarray of int64
        Node ids of the current real leaves.
    marked : ndarray of bool, shape (n_interior,)
        The nodes to split; every ancestor of a marked node is marked.
    grid : Grid

    Returns
    -------
    kept, created : ndarray of int64
        The leaves that stay, and the new leaves.
    """
    no_rank = np.empty(0, dtype=np.int32)
    return _descend(leaves, no_rank, 0, marked, False, grid)


def expansion_thresholds(tables: InformationTables) -> ExpansionThresholds:
    """Compute ``beta*_n`` for every interior node.

    Parameters
    ----------
    tables : InformationTables
        Delta I_Y and Delta I_X of the map.

    Returns
    -------
    ExpansionThresholds

    Notes
    -----
    ``beta_n`` (the beta above which Q(n; beta) > 0) is infinite when no
    rooted subtree of n carries relevant information; since
    ``JS_pi <= H(pi)``, every finite ``beta_n`` is at least 1, so beta <= 1
    gives the root alone.
    """
    forest = as_forest(tables.layout)
    corners = np.stack([corner_offsets(k, forest) for k in range(max(forest.levels, 1))])
    with KERNEL_LOCK:
        node_beta = _node_betas(
            tables.delta_i_y, tables.delta_i_x, forest.levels, forest.tiles, corners
        )
    beta_star = np.empty_like(node_beta)
    _propagate_max(node_beta, forest.levels, forest.tiles, beta_star)
    # Stable: equal betas keep id order, so parents come before their children.
    finite_ids = np.flatnonzero(np.isfinite(beta_star))
    order = finite_ids[np.argsort(beta_star[finite_ids], kind="stable")].astype(np.int32)
    return _thresholds(
        beta_star, node_beta, order, np.full(beta_star.shape, NEVER, dtype=np.int32), tables.layout
    )


def listed_thresholds(
    nodes: np.ndarray, delta_y: np.ndarray, delta_x: np.ndarray, forest: Forest
) -> ExpansionThresholds:
    """:func:`expansion_thresholds` for a forest given by a list of its nodes, indexed by
    their positions in the list.

    Parameters
    ----------
    nodes : ndarray of int64
        Node ids, ascending, holding every non-uniform node; the parent of a listed node
        is listed (:class:`planner_core.sparse.SparseForest`). The others are uniform:
        never expanded, and their blobs add nothing a listed node would absorb.
    delta_y, delta_x : ndarray of float64
        The listed nodes' tables (eq. 11).
    forest : Forest

    Returns
    -------
    ExpansionThresholds
        Every array over positions in ``nodes``.
    """
    parent = listed_parents(nodes, forest)
    listed = np.flatnonzero(parent >= 0)
    by_parent = listed[np.argsort(parent[listed], kind="stable")]
    child_start = np.zeros(nodes.size + 1, dtype=np.int64)
    np.cumsum(np.bincount(parent[listed], minlength=nodes.size), out=child_start[1:])
    with KERNEL_LOCK:
        node_beta = _listed_betas(delta_y, delta_x, child_start, by_parent)
    beta_star = node_beta.copy()
    bounds = np.searchsorted(nodes, forest_offsets(forest))
    for depth in range(1, forest.levels + 1):  # parents before children
        at = np.arange(bounds[depth], bounds[depth + 1])
        beta_star[at] = np.maximum(beta_star[at], beta_star[parent[at]])
    finite = np.flatnonzero(np.isfinite(beta_star))
    order = finite[np.argsort(beta_star[finite], kind="stable")].astype(np.int32)
    rank = np.full(nodes.size, NEVER, dtype=np.int32)
    return _thresholds(beta_star, node_beta, order, rank, forest)


def _thresholds(beta_star, node_beta, order, rank, layout) -> ExpansionThresholds:
    rank[order] = np.arange(order.size, dtype=np.int32)
    finite = beta_star[order]
    for table in (beta_star, node_beta, order, rank, finite):
        table.setflags(write=False)
    return ExpansionThresholds(
        beta_star=beta_star,
        node_beta=node_beta,
        order=order,
        rank=rank,
        sorted_finite=finite,
        layout=layout,
    )


@numba.njit(cache=True, nogil=True)
def _propagate_max(node_beta, levels, tiles, beta_star):
    """``beta*_n``: the largest ``beta_n`` on the path from the tile root, top-down."""
    for depth in range(levels):
        first = forest_first(depth, tiles)
        above = forest_first(depth - 1, tiles) if depth else 0
        for local in range(forest_first(depth + 1, tiles) - first):
            own = node_beta[first + local]
            if depth:
                own = max(own, beta_star[above + parent_index(local, depth, tiles)])
            beta_star[first + local] = own


@numba.njit(cache=True, nogil=True)
def _propagate_patch(roots, node_beta, layout, height, width, region, beta_star):
    """``beta*_n`` again below ``roots`` (the tile roots meeting ``region``), in place, after
    ``beta_n`` changed only for nodes meeting it: those are visited, and below them only
    nodes whose parent's ``beta*`` moved (their own ``beta_n`` did not). Returns the nodes
    whose ``beta*`` moved; the work is the nodes meeting the region and those moved."""
    top, left, bottom, right = region
    lone_children_from = first_id(layout.levels - 1, layout)
    moved = np.empty(1024, dtype=np.int64)
    count = 0
    stack = np.empty(4 * layout.levels + 4, dtype=np.int64)
    for root in roots:
        stack[0] = root
        size = 1
        while size > 0:
            size -= 1
            node = stack[size]
            own = node_beta[node]
            if node != root:
                own = max(own, beta_star[parent_of(node, layout)])
            row, col, block = block_of(node, layout)
            meets = row < bottom and row + block > top and col < right and col + block > left
            if own != beta_star[node]:  # thresholds are finite or inf, never NaN
                beta_star[node] = own
                if count == moved.shape[0]:
                    moved = np.concatenate((moved, np.empty_like(moved)))
                moved[count] = node
                count += 1
            elif not meets:
                continue
            if node < lone_children_from:
                size += real_children(node, layout, height, width, stack[size:])
    return moved[:count].copy()


@numba.njit(cache=True, nogil=True)
def _best_subtree(node, t, delta_y, delta_x, node_beta, layout, height, width, scratch):
    """``(sum_S dI_Y, sum_S dI_X)`` of the rooted subtree S of ``node`` that maximises
    ``sum_S (dI_Y - t dI_X)`` (the smallest such).

    Only children denser than t can add to it (a subtree's best gain is positive exactly
    below its density), so the search enters no other: its work is the size of S and its
    rim. ``scratch`` holds the visited nodes, their parents' positions and their sums;
    the first value is False when it is too small.
    """
    ids, parents, gain, ys, xs = scratch
    n_interior = delta_y.shape[0]
    children = np.empty(4, dtype=np.int64)
    ids[0] = node
    parents[0] = -1
    count = 1
    at = 0
    while at < count:  # breadth-first: parents before children
        for k in range(real_children(ids[at], layout, height, width, children)):
            child = children[k]
            if child < n_interior and 1.0 / node_beta[child] > t:  # denser than t
                if count == ids.shape[0]:
                    return False, 0.0, 0.0
                ids[count] = child
                parents[count] = at
                count += 1
        at += 1
    for at in range(count):
        gain[at] = delta_y[ids[at]] - t * delta_x[ids[at]]
        ys[at] = delta_y[ids[at]]
        xs[at] = delta_x[ids[at]]
    for at in range(count - 1, 0, -1):  # children before parents
        if gain[at] > 0.0:
            up = parents[at]
            gain[up] += gain[at]
            ys[up] += ys[at]
            xs[up] += xs[at]
    return True, ys[0], xs[0]


@numba.njit(cache=True, nogil=True)
def _scratch(size):
    return (
        np.empty(size, dtype=np.int64),
        np.empty(size, dtype=np.int64),
        np.empty(size),
        np.empty(size),
        np.empty(size),
    )


@numba.njit(cache=True, nogil=True)
def _repair_betas(nodes, delta_y, delta_x, node_beta, layout, height, width):
    """``beta_n`` again for ``nodes`` (children before parents), in place.

    Dinkelbach's iteration for the densest rooted subtree: from a subtree's density t
    (the best one at the node's old density), ``t <- sum_S dI_Y / sum_S dI_X`` of the
    best subtree S at t, until no subtree is denser; ``beta_n = 1 / t``.
    """
    scratch = _scratch(1024)
    lone_from = first_id(layout.levels - 1, layout)  # from here on, children are cells
    for node in nodes:
        if node >= lone_from:  # the node is its only rooted subtree: the iteration's answer
            y, x = delta_y[node], delta_x[node]
            node_beta[node] = x / y if y > 0.0 and x > 0.0 else np.inf
            continue
        t = 1.0 / node_beta[node]  # the density; 0 where beta_n is inf
        y = x = 0.0
        for _ in range(100):
            done, y_at, x_at = _best_subtree(
                node, t, delta_y, delta_x, node_beta, layout, height, width, scratch
            )
            if not done:
                scratch = _scratch(4 * scratch[0].shape[0])
                continue
            if x_at <= 0.0 and t > 0.0 and x == 0.0:
                t = 0.0  # the node alone weighs nothing: start from all its informative subtrees
                continue
            if x_at <= 0.0 or (x > 0.0 and y_at / x_at <= t):
                break
            y, x = y_at, x_at
            t = y / x
        node_beta[node] = x / y if y > 0.0 and x > 0.0 else np.inf


@numba.njit(cache=True, nogil=True)
def _merge_order(order, old_finite, beta_star, fresh):
    """The expansion order with the nodes whose ``beta*`` moved (from ``old_finite``, the
    order's thresholds before) taken out and ``fresh`` (sorted by (beta*, id)) merged in,
    by (beta*, id)."""
    out = np.empty(order.shape[0] + fresh.shape[0], dtype=np.int32)
    n = 0
    k = 0
    for at, node in enumerate(order):
        if beta_star[node] != old_finite[at]:
            continue
        b = beta_star[node]
        while k < fresh.shape[0] and (
            beta_star[fresh[k]] < b or (beta_star[fresh[k]] == b and fresh[k] < node)
        ):
            out[n] = fresh[k]
            n += 1
            k += 1
        out[n] = node
        n += 1
    while k < fresh.shape[0]:
        out[n] = fresh[k]
        n += 1
        k += 1
    return out[:n].copy()


def patched_thresholds(
    thresholds: ExpansionThresholds,
    tables: InformationTables,
    region: tuple[int, int, int, int],
    grid: Grid,
    in_place: bool = False,
) -> ExpansionThresholds:
    """The thresholds after the grid changed inside ``region``, from the patched tables.

    ``beta_n`` depends only on n's subtree, so only the nodes whose blocks meet the region
    get it again (:func:`_repair_betas`, each from its best subtree); ``beta*`` is
    propagated down again from them (:func:`_propagate_patch`), and the nodes whose
    ``beta*`` moved are taken out of the expansion order and merged back in. The work is
    the nodes meeting the region, those moved and the order's length. ``in_place`` writes
    the thresholds' own arrays (:func:`planner_core.arrays.patch_target`).

    The repaired ``beta_n`` are the same minimum ratio as Horn's merging computes, summed
    in another order: equal up to rounding (a few units in the last place), not bit for bit.
    """
    layout = tables.layout
    levels = layout.levels
    ids = np.concatenate(
        [meeting_nodes(region, depth, layout) for depth in range(levels - 1, -1, -1)]
        + [np.empty(0, dtype=np.int64)]
    )
    node_beta, beta_star, rank = (
        patch_target(a, in_place)
        for a in (thresholds.node_beta, thresholds.beta_star, thresholds.rank)
    )
    roots = meeting_nodes(region, 0, layout) if levels else np.empty(0, dtype=np.int64)
    with KERNEL_LOCK:
        _repair_betas(
            ids, tables.delta_i_y, tables.delta_i_x, node_beta, layout, grid.height, grid.width
        )
        moved = _propagate_patch(
            roots, node_beta, layout, grid.height, grid.width, tuple(map(int, region)), beta_star
        )
    fresh = moved[np.isfinite(beta_star[moved])]
    fresh = fresh[np.lexsort((fresh, beta_star[fresh]))].astype(np.int32)
    with KERNEL_LOCK:
        order = _merge_order(thresholds.order, thresholds.sorted_finite, beta_star, fresh)
    rank[moved] = NEVER
    return _thresholds(beta_star, node_beta, order, rank, layout)
