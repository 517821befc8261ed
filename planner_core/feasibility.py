"""Where epsilon-feasible paths can go: epsilon-pure blocks and the free components.

Paper, Prop. 2 (``prop:epsFeasibleAbsPath``), Cor. 1 (``cor:epsFeasibleFRP``)
and Prop. 3 (``prop:vEpsAndObs``): a path costs less than M exactly when none
of its cells has p > epsilon, and a block is an epsilon-obstacle exactly when
it holds such a cell. So an epsilon-feasible path between two cells exists
exactly when both are epsilon-feasible and one 4-connected component of
feasible cells holds them both; otherwise the optimum of eq. 1
(``eq:FRPpathProblem``) costs at least M, on every tree (Theorem 1 bounds it
from above, Prop. 2 from below).

For one epsilon (one cost table) this module paints two rasters:

- the **epsilon-pure blocks**: each cell's largest block whose real cells are
  all feasible or all epsilon-obstacles. They are the leaves of the tree
  T_eps, the smallest tree on which every leaf is either free or an
  epsilon-obstacle (on a 0/1 map, the classic free-space quadtree, whose
  leaves follow the obstacles' boundary). A path of free T_eps leaves is an
  epsilon-feasible abstract path, and every feasible grid path crosses such
  leaves, so searching T_eps's free leaves finds a feasible path exactly
  when one exists (:mod:`planner_core.corridor`).
- the **free components**: a label per feasible cell, 0 for epsilon-obstacles,
  found by a search over the free T_eps leaves, so whether a problem has a
  feasible path is two lookups.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from planner_core.arrays import patch_target, stored_array
from planner_core.graph import (
    maximal_blocks,
    meeting_flags,
    neighbour_buffers,
    neighbours,
    patched_maximal_blocks,
)
from planner_core.grid import Grid, VolumeGrid, real_volumes
from planner_core.numbering import (
    aligned,
    level_offsets,
    meeting_nodes,
    meeting_ranges,
    real_end,
)

__all__ = ["Feasibility", "epsilon_feasibility", "mixed_blocks", "patched_feasibility"]


@dataclass(frozen=True, eq=False)
class Feasibility:
    """The epsilon-pure blocks and free components of a map, for one epsilon.

    Attributes
    ----------
    pure : ndarray of bool, shape (n_interior,)
        Per interior node, whether its real cells are all feasible or all
        epsilon-obstacles.
    pure_sides : ndarray of uint8, shape (height, width)
        log2 side of each cell's largest epsilon-pure block (the leaves of T_eps).
    components : ndarray of int32, shape (height, width)
        Each feasible cell's component, from 1; 0 for epsilon-obstacle cells.
    component_cells : ndarray of int64, shape (n_components + 1,)
        Cells per component (index 0: the epsilon-obstacle cells).
    """

    pure: np.ndarray
    pure_sides: np.ndarray
    components: np.ndarray
    component_cells: np.ndarray

    @property
    def nbytes(self) -> int:
        return sum(table.nbytes for table in self.to_arrays().values())

    def component(self, cell: tuple[int, int]) -> int:
        """The free component holding a cell; 0 when the cell is an epsilon-obstacle."""
        return int(self.components[cell])

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "pure": self.pure,
            "pure_sides": self.pure_sides,
            "components": self.components,
            "component_cells": self.component_cells,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], shape: tuple[int, int]) -> Feasibility:
        return cls(
            pure=stored_array(arrays, "pure", np.bool_, None),
            pure_sides=stored_array(arrays, "pure_sides", np.uint8, shape),
            components=stored_array(arrays, "components", np.int32, shape),
            component_cells=stored_array(arrays, "component_cells", np.int64, None),
        )


def _pure_nodes(grid: Grid, infeasible: np.ndarray) -> np.ndarray:
    """Per interior node: its real cells are all feasible, or all epsilon-obstacles."""
    layout = grid.layout
    offsets = level_offsets(layout)
    pure = np.empty(offsets[layout.levels], dtype=bool)
    for depth in range(layout.levels):
        area = _real_areas(
            grid, depth, (0, layout.tile_rows << depth), (0, layout.tile_cols << depth)
        )
        pure[offsets[depth] : offsets[depth + 1]] = _is_pure(
            infeasible[offsets[depth] : offsets[depth + 1]], area
        )
    return pure


def _patch_pure(grid: Grid, infeasible: np.ndarray, region, pure: np.ndarray) -> None:
    """The pure flags of the nodes meeting ``region`` again, in place."""
    for depth in range(grid.levels):
        rows, cols = meeting_ranges(region, depth, grid.levels)
        nodes = meeting_nodes(region, depth, grid.layout)
        pure[nodes] = _is_pure(infeasible[nodes], _real_areas(grid, depth, rows, cols))


def _real_areas(grid: Grid, depth: int, rows, cols) -> np.ndarray:
    """Real cells of the nodes of a depth in node rows ``[rows[0], rows[1])`` and columns
    ``[cols[0], cols[1])``, in their ids' order (row by row)."""
    size = 1 << (grid.levels - depth)
    starts_r = np.arange(rows[0], rows[1], dtype=np.int64) * size
    starts_c = np.arange(cols[0], cols[1], dtype=np.int64) * size
    heights = np.clip(np.minimum(starts_r + size, grid.height) - starts_r, 0, None)
    widths = np.clip(np.minimum(starts_c + size, grid.width) - starts_c, 0, None)
    return np.outer(heights, widths).ravel()


def _is_pure(count: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Nodes with ``count`` epsilon-obstacles among ``area`` real cells are pure."""
    return (count == 0) | (count == area)


@numba.njit(cache=True, nogil=True)
def _label_components(sides, free):
    """Label the free cells by component: a breadth-first search over the free pure blocks.

    Each block is visited once, from its top-left cell, and painted with its
    label, so the work is the cells painted plus the blocks' neighbours.
    """
    height, width = sides.shape
    labels = np.zeros((height, width), dtype=np.int32)
    counts = [0]
    queue = np.empty(height * width, dtype=np.int64)
    rows, cols = neighbour_buffers(height, width)
    label = 0
    for cell in range(height * width):
        row = cell // width
        col = cell - row * width
        if labels[row, col] or not free[row, col]:
            continue
        label += 1
        count = 0
        top, left = aligned(row, col, sides[row, col])
        queue[0] = top * width + left
        head, tail = 0, 1
        labels[top, left] = label
        while head < tail:
            block = queue[head]
            head += 1
            top = block // width
            left = block - top * width
            size = 1 << sides[top, left]
            bottom = real_end(top, size, height)
            right = real_end(left, size, width)
            for r in range(top, bottom):
                for c in range(left, right):
                    labels[r, c] = label
            count += (bottom - top) * (right - left)
            found = neighbours(top, left, sides, rows, cols)
            for k in range(found):
                other_row, other_col = rows[k], cols[k]
                if free[other_row, other_col] and not labels[other_row, other_col]:
                    labels[other_row, other_col] = label  # queued: not again
                    queue[tail] = other_row * width + other_col
                    tail += 1
        counts.append(count)
    cells = np.empty(len(counts), dtype=np.int64)
    for k in range(len(counts)):
        cells[k] = counts[k]
    cells[0] = height * width - cells[1:].sum()
    return labels, cells


@numba.njit(cache=True, nogil=True)
def _find(parent, k):
    while parent[k] != k:
        parent[k] = parent[parent[k]]
        k = parent[k]
    return k


@numba.njit(cache=True, nogil=True)
def _join(parent, a, b):
    """Join the sets of ``a`` and ``b`` under the smaller root: ``(root, other)``, the root
    kept and the one joined to it (equal when they were one set already)."""
    a, b = _find(parent, a), _find(parent, b)
    root, other = min(a, b), max(a, b)
    parent[other] = root
    return root, other


@numba.njit(cache=True, nogil=True)
def _open_roots_unique(pair_class, pair_label, explore, parent, exhausted, first_open):
    """Whether each label to explore is held by at most one class root not yet exhausted."""
    first_open[:] = -1
    for p in range(pair_class.size):
        j = pair_label[p]
        if not explore[j]:
            continue
        root = _find(parent, pair_class[p])
        if exhausted[root]:
            continue
        if first_open[j] == -1:
            first_open[j] = root
        elif first_open[j] != root:
            return False
    return True


@numba.njit(cache=True, inline="always")
def _search_unit(row, col, sides, box_top, box_left, box_bottom, box_right):
    """The cells a patch's search takes at once from ``(row, col)``: its pure block (one
    component, unchanged by the patch), or the cell alone where that block meets the box
    (the patch and its ring), whose cells are searched one by one. ``(top, left, bottom,
    right)``, half-open."""
    height, width = sides.shape
    size = 1 << sides[row, col]
    top, left = aligned(row, col, sides[row, col])
    bottom, right = real_end(top, size, height), real_end(left, size, width)
    if top < box_bottom and bottom > box_top and left < box_right and right > box_left:
        return row, col, row + 1, col + 1
    return top, left, bottom, right


@numba.njit(cache=True, nogil=True)
def _relabel_patch(labels, old_counts, cells, sides, top, left, bottom, right, budget):
    """The free components after a patch of rows top..bottom, columns left..right.

    Outside the patch nothing changed, so a component can change only through
    the patch: the free cells of the patch and of its one-cell ring are the
    seeds, joined where adjacent into classes. Two classes can be joined
    outside the patch only if they hold ring cells of one old component, and
    every piece an old component may have split into holds a ring cell (a
    path from the piece into the patch crosses the ring). So only old
    components held by two classes or more are searched, breadth-first from
    all their classes at once, until each is held by at most one class whose
    search has not run out: a class that ran out is a whole component, found
    cell by cell (the smaller pieces of a split); the one left keeps the old
    label. A class holding ring cells of several old components (the patch
    joined them) keeps the largest one's label, and the others' cells are
    relabelled in one pass over the map. Outside the box (the patch and its
    ring) the search takes a pure block at a time (``sides``: the maximal pure
    blocks after the patch, log2 sides per cell), marking its cells and looking
    at the cells around it, so open space costs a write per cell, not a visit.

    ``labels`` holds the old components and is written in place; ``cells`` are the
    epsilon-obstacles per cell (free where 0). Returns ``(done, counts)``; not ``done``
    when the search took more than ``budget`` units (a wall across a large component):
    label afresh then. Labels are not those a fresh labelling gives, nor
    consecutive (a component's cells may be 0); the components are the same.
    """
    height, width = labels.shape
    box_top, box_left = max(top - 1, 0), max(left - 1, 0)
    box_bottom, box_right = min(bottom + 1, height), min(right + 1, width)
    box_width = box_right - box_left
    box_cells = (box_bottom - box_top) * box_width
    box_old = labels[box_top:box_bottom, box_left:box_right].copy()  # the old labels read below
    counts = np.zeros(old_counts.size + box_cells + 1, dtype=np.int64)
    for k in range(old_counts.size):  # a loop: an array-to-array slice costs seconds to compile
        counts[k] = old_counts[k]
    for r in range(top, bottom):
        for c in range(left, right):
            if labels[r, c] > 0:
                counts[labels[r, c]] -= 1
            labels[r, c] = 0
    # Seeds, joined where adjacent.
    parent = np.arange(box_cells)
    seed = np.zeros(box_cells, dtype=np.bool_)
    for r in range(box_top, box_bottom):
        for c in range(box_left, box_right):
            seed[(r - box_top) * box_width + c - box_left] = cells[r, c] == 0
    for r in range(box_top, box_bottom):
        for c in range(box_left, box_right):
            k = (r - box_top) * box_width + c - box_left
            if not seed[k]:
                continue
            if c + 1 < box_right and seed[k + 1]:
                _join(parent, k, k + 1)
            if r + 1 < box_bottom and seed[k + box_width]:
                _join(parent, k, k + box_width)
    # Classes (compact ids) and the old components their ring cells hold.
    class_of = np.full(box_cells, -1, dtype=np.int64)
    classes = 0
    for k in range(box_cells):
        if seed[k] and parent[k] == k:
            class_of[k] = classes
            classes += 1
    label_index = {np.int32(0): 0}
    old_of = np.zeros(box_cells + 1, dtype=np.int32)  # label index -> old label
    pair_class = np.empty(box_cells, dtype=np.int64)
    pair_label = np.empty(box_cells, dtype=np.int64)
    pairs = 0
    for r in range(box_top, box_bottom):
        for c in range(box_left, box_right):
            k = (r - box_top) * box_width + c - box_left
            if not seed[k]:
                continue
            klass = class_of[_find(parent, k)]
            labels[r, c] = -(klass + 1)
            if top <= r < bottom and left <= c < right:
                continue
            old = box_old[r - box_top, c - box_left]
            if old not in label_index:
                label_index[old] = len(label_index)
                old_of[label_index[old]] = old
            pair_class[pairs] = klass
            pair_label[pairs] = label_index[old]
            pairs += 1
    # Drop repeated (class, label) pairs; count the classes holding each label.
    seen = set()
    kept = 0
    for p in range(pairs):
        key = pair_class[p] * (box_cells + 1) + pair_label[p]
        if key not in seen:
            seen.add(key)
            pair_class[kept], pair_label[kept] = pair_class[p], pair_label[p]
            kept += 1
    pair_class, pair_label = pair_class[:kept], pair_label[:kept]
    n_labels = len(label_index)
    holders = np.zeros(n_labels, dtype=np.int64)
    for p in range(kept):
        holders[pair_label[p]] += 1
    explore = holders >= 2
    # The search: from every ring seed of a class holding a label to explore.
    cparent = np.arange(classes)
    exhausted = np.zeros(classes, dtype=np.bool_)
    pending = np.zeros(classes, dtype=np.int64)
    searched = np.zeros(classes, dtype=np.bool_)
    for p in range(kept):
        if explore[pair_label[p]]:
            searched[pair_class[p]] = True
    first_open = np.empty(n_labels, dtype=np.int64)
    capacity = budget + box_cells
    queue_cell = np.empty(capacity, dtype=np.int64)
    queue_class = np.empty(capacity, dtype=np.int64)
    touched = np.empty(budget, dtype=np.int64)  # units outside the box, in visit order
    touched_old = np.empty(budget, dtype=np.int32)  # and their old labels
    n_touched = 0
    head = tail = 0
    if explore.any():
        for r in range(box_top, box_bottom):
            for c in range(box_left, box_right):
                k = (r - box_top) * box_width + c - box_left
                inside = top <= r < bottom and left <= c < right
                if not seed[k] or inside:
                    continue
                klass = class_of[_find(parent, k)]
                if searched[klass]:
                    queue_cell[tail], queue_class[tail] = r * width + c, klass
                    tail += 1
                    pending[klass] += 1
        done = False
        while not done:
            cell, klass = queue_cell[head], queue_class[head]
            head += 1
            unit_top, unit_left, unit_bottom, unit_right = _search_unit(
                cell // width, cell % width, sides, box_top, box_left, box_bottom, box_right
            )
            event = False
            for side in range(4):  # the cells around the unit
                if side == 0:
                    fixed, first, end = unit_top - 1, unit_left, unit_right
                elif side == 1:
                    fixed, first, end = unit_bottom, unit_left, unit_right
                elif side == 2:
                    fixed, first, end = unit_left - 1, unit_top, unit_bottom
                else:
                    fixed, first, end = unit_right, unit_top, unit_bottom
                if fixed < 0 or fixed >= (height if side < 2 else width):
                    continue
                for along in range(first, end):
                    r, c = (fixed, along) if side < 2 else (along, fixed)
                    if cells[r, c] != 0:
                        continue
                    mark = labels[r, c]
                    if mark > 0:
                        t, lft, b, rgt = _search_unit(
                            r, c, sides, box_top, box_left, box_bottom, box_right
                        )
                        if n_touched == budget:
                            return False, counts
                        labels[t:b, lft:rgt] = -(klass + 1)
                        touched[n_touched] = t * width + lft
                        touched_old[n_touched] = mark
                        n_touched += 1
                        queue_cell[tail], queue_class[tail] = t * width + lft, klass
                        tail += 1
                        pending[_find(cparent, klass)] += 1
                    else:
                        root, other = _join(cparent, klass, -mark - 1)
                        if root != other:
                            pending[root] += pending[other]
                            event = True
            root = _find(cparent, klass)
            pending[root] -= 1
            if pending[root] == 0:
                exhausted[root] = True
                event = True
            if event:
                done = _open_roots_unique(
                    pair_class, pair_label, explore, cparent, exhausted, first_open
                )
            if head == tail:
                done = True
    # Labels: each open class root keeps an old label (its largest), exhausted roots take
    # one not taken, or a new one; the other old labels of a root join its label.
    final = np.full(classes, -1, dtype=np.int64)
    taken = np.zeros(n_labels, dtype=np.bool_)
    remap = np.arange(counts.size)
    merged = False
    next_label = old_counts.size
    for phase in range(2):  # open roots first: they hold the cells not searched
        for klass in range(classes):
            root = _find(cparent, klass)
            if root != klass or exhausted[root] != (phase == 1):
                continue
            best = -1
            for p in range(kept):
                j = pair_label[p]
                mine = _find(cparent, pair_class[p]) == root and not taken[j]
                if mine and (best == -1 or old_counts[old_of[j]] > old_counts[old_of[best]]):
                    best = j
            if best == -1:
                final[root] = next_label
                next_label += 1
                continue
            final[root] = old_of[best]
            taken[best] = True
            if phase == 1:
                continue
            for p in range(kept):
                j = pair_label[p]
                if _find(cparent, pair_class[p]) == root and not taken[j]:
                    taken[j] = True
                    remap[old_of[j]] = old_of[best]
                    merged = True
    # Paint the seeds and the cells searched, and count them.
    for r in range(box_top, box_bottom):
        for c in range(box_left, box_right):
            if seed[(r - box_top) * box_width + c - box_left]:
                if not (top <= r < bottom and left <= c < right):
                    counts[box_old[r - box_top, c - box_left]] -= 1
                label = final[_find(cparent, -labels[r, c] - 1)]
                labels[r, c] = label
                counts[label] += 1
    for t in range(n_touched):
        unit_top, unit_left, unit_bottom, unit_right = _search_unit(
            touched[t] // width, touched[t] % width, sides, box_top, box_left, box_bottom, box_right
        )
        label = final[_find(cparent, -labels[unit_top, unit_left] - 1)]
        cells_in_unit = (unit_bottom - unit_top) * (unit_right - unit_left)
        counts[touched_old[t]] -= cells_in_unit
        counts[label] += cells_in_unit
        labels[unit_top:unit_bottom, unit_left:unit_right] = label
    if merged:
        for r in range(height):
            for c in range(width):
                label = remap[labels[r, c]]
                if label != labels[r, c]:  # a page written is one the process copies
                    labels[r, c] = label
        for label in range(old_counts.size):
            if remap[label] != label:
                counts[remap[label]] += counts[label]
                counts[label] = 0
    counts = counts[:next_label].copy()
    counts[0] = height * width - counts[1:].sum()
    return True, counts


def _cell_counts(grid: Grid, infeasible: np.ndarray) -> np.ndarray:
    """The cell level of ``infeasible`` as a (padded) grid: a view."""
    first = level_offsets(grid.layout)[grid.levels]
    return infeasible[first : first + grid.forest_cells].reshape(
        grid.padded_height, grid.padded_width
    )


def _free_cells(grid: Grid, infeasible: np.ndarray) -> np.ndarray:
    """The map's feasible cells (no epsilon-obstacle)."""
    return _cell_counts(grid, infeasible)[: grid.height, : grid.width] == 0


def patched_feasibility(
    before: Feasibility,
    grid: Grid,
    infeasible: np.ndarray,
    region: tuple[int, int, int, int],
    in_place: bool = False,
) -> Feasibility:
    """:func:`epsilon_feasibility` of a map that differs from ``before``'s only in ``region``
    (top, left, bottom, right): the pure flags of the nodes meeting it and the blocks
    whose flags flipped painted again (:func:`planner_core.graph.patched_maximal_blocks`),
    the components searched only where the region can have changed them
    (:func:`_relabel_patch`), or, past a budget of blocks and cells searched (an eighth
    of the map's cells), labelled afresh. ``in_place`` writes ``before``'s arrays
    (:func:`planner_core.arrays.patch_target`)."""
    flags_before = meeting_flags(before.pure, region, grid.layout)
    pure = patch_target(before.pure, in_place)
    _patch_pure(grid, infeasible, region, pure)
    pure_sides, _ = patched_maximal_blocks(
        grid, before.pure_sides, 0, pure, flags_before, region, in_place
    )
    components = patch_target(before.components, in_place)
    cells = _cell_counts(grid, infeasible)
    budget = max(grid.real_cells // 8, 1)
    done, counts = _relabel_patch(
        components, before.component_cells, cells, pure_sides, *region, budget
    )
    if not done:
        components, counts = _label_components(pure_sides, _free_cells(grid, infeasible))
    for table in (pure, components, counts):
        table.setflags(write=False)
    return Feasibility(
        pure=pure, pure_sides=pure_sides, components=components, component_cells=counts
    )


def epsilon_feasibility(grid: Grid, infeasible: np.ndarray) -> Feasibility:
    """The epsilon-pure blocks and free components of a map.

    Parameters
    ----------
    grid : Grid
    infeasible : ndarray of int32, shape (n_nodes,)
        Epsilon-obstacle cells per node (:attr:`planner_core.costs.BlockCosts.infeasible`).

    Returns
    -------
    Feasibility
    """
    pure = _pure_nodes(grid, infeasible)
    pure_sides, _ = maximal_blocks(grid, pure)
    components, counts = _label_components(pure_sides, _free_cells(grid, infeasible))
    for table in (pure, components, counts):
        table.setflags(write=False)
    return Feasibility(
        pure=pure, pure_sides=pure_sides, components=components, component_cells=counts
    )


def mixed_blocks(nodes: np.ndarray, infeasible: np.ndarray, grid: VolumeGrid) -> np.ndarray:
    """Which nodes hold both epsilon-obstacle cells and feasible ones, in d dimensions: the
    blocks that are not epsilon-pure (``0 < infeasible < real cells``).

    Parameters
    ----------
    nodes : ndarray of int64
        Node ids.
    infeasible : ndarray of int
        Their epsilon-obstacle cells (``costs.of(nodes)[0]``).
    grid : VolumeGrid or SparseForest
        Anything with the map's ``forest`` and ``shape``.
    """
    return (infeasible > 0) & (infeasible < real_volumes(nodes, grid.forest, grid.shape))
