"""Tests of the slow reference implementation against hand-computed cases and identities."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from reference import (  # tests/reference.py; pytest puts tests/ on sys.path
    Block,
    Node,
    bernoulli_entropy,
    block_real_cells,
    mutual_information,
    node_block,
    node_children,
    reference_abstract_cost,
    reference_block_cost,
    reference_cell_costs,
    reference_finest_cost,
    reference_is_eps_feasible,
    reference_layout,
    reference_leaf_edges,
    reference_leaves,
    reference_prior,
    reference_q_value,
    reference_qtree,
    reference_tables,
)

BETAS = [0.05, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1e3, 1e4, 1e6]
RANDOM_SHAPES = [(1, 1), (1, 6), (3, 5), (5, 3), (7, 12), (8, 8), (16, 16), (13, 9)]


def _random_grid(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Return a random occupancy grid with a mix of free, uncertain and occupied cells."""
    rng = np.random.default_rng(seed)
    occ = rng.uniform(0.0, 1.0, size=shape)
    occ[rng.uniform(size=shape) < 0.3] = 0.0
    occ[rng.uniform(size=shape) < 0.1] = 1.0
    return occ


def _random_prior(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Return random non-negative, unnormalised prior weights with some zero cells."""
    rng = np.random.default_rng(seed + 1000)
    weights = rng.uniform(0.0, 3.0, size=shape)
    weights[rng.uniform(size=shape) < 0.2] = 0.0
    weights.flat[0] = 1.0  # keep the total mass positive
    return weights


def _all_interior(*shape: int) -> set[Node]:
    """Return every node with depth ``k < l`` of every tile (the fully expanded forest)."""
    levels, *tiles = reference_layout(*shape)
    return {(k, *index) for k in range(levels) for index in np.ndindex(*(n * 2**k for n in tiles))}


def _h(*probs: float) -> float:
    """Return the entropy in bits, computed independently of the module under test."""
    return -sum(p * math.log2(p) for p in probs if p > 0)


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "expected"),
    [
        ((1, 1), (0, 1, 1)),
        ((1, 2), (0, 1, 2)),
        ((2, 2), (1, 1, 1)),
        ((3, 5), (1, 2, 3)),
        ((5, 3), (1, 3, 2)),
        ((8, 8), (3, 1, 1)),
        ((9, 1), (0, 9, 1)),
        ((3, 17), (1, 2, 9)),
        ((1, 8192), (0, 1, 8192)),
        ((64, 16384), (6, 1, 256)),
    ],
)
def test_reference_layout(shape: tuple[int, int], expected: tuple[int, int, int]) -> None:
    assert reference_layout(*shape) == expected
    levels, rows, cols = expected
    # Tiles cover the grid, and no tile row or column is padding alone.
    assert (rows - 1) * 2**levels < shape[0] <= rows * 2**levels
    assert (cols - 1) * 2**levels < shape[1] <= cols * 2**levels


def test_node_block() -> None:
    assert node_block((0, 0, 0), 3) == (0, 0, 8)
    assert node_block((1, 1, 0), 3) == (4, 0, 4)
    assert node_block((3, 5, 2), 3) == (5, 2, 1)


def test_prior_normalisation() -> None:
    occ = np.zeros((2, 3))
    np.testing.assert_allclose(reference_prior(occ), np.full((2, 3), 1 / 6))
    weights = np.array([[1.0, 0.0, 3.0], [0.0, 0.0, 4.0]])
    np.testing.assert_allclose(reference_prior(occ, weights), weights / 8.0)
    with pytest.raises(ValueError):
        reference_prior(occ, np.zeros((2, 3)))
    with pytest.raises(ValueError):
        reference_prior(occ, -np.ones((2, 3)))


# ----------------------------------------------------------------------------------------------
# Information tables: hand-computed cases and identities
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [0.0, 0.3, 1.0])
@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (8, 8), (5, 3), (3, 7)])
def test_uniform_grid_has_no_information_and_never_expands(
    value: float, shape: tuple[int, int]
) -> None:
    occ = np.full(shape, value)
    y_tables, x_tables = reference_tables(occ)
    assert len(y_tables) == reference_layout(*shape)[0]
    for y_k in y_tables:
        np.testing.assert_allclose(y_k, 0.0, atol=1e-12)
    for beta in BETAS:
        assert reference_qtree(y_tables, x_tables, beta) == set()


def test_one_by_one_grid() -> None:
    y_tables, x_tables = reference_tables(np.array([[0.4]]))
    assert y_tables == [] and x_tables == []
    assert reference_qtree(y_tables, x_tables, 1e6) == set()
    assert reference_leaves(set(), 0, 1, 1) == [(0, 0, 1)]
    c, big_m = reference_cell_costs(np.array([[0.4]]), 0.5, 1.0, 1.0)
    assert big_m == pytest.approx(1.0 * 1.5 + 2.0)
    assert reference_finest_cost(c, (0, 0), (0, 0)) == pytest.approx(1.4)
    assert reference_abstract_cost([(0, 0, 1)], c, (0, 0), (0, 0)) == pytest.approx(1.4)


def test_two_by_two_one_occupied_cell() -> None:
    occ = np.array([[1.0, 0.0], [0.0, 0.0]])
    y_tables, x_tables = reference_tables(occ)
    assert [t.shape for t in y_tables] == [(1, 1)]
    # Children are deterministic, so JS = H(mixture) = H_b(1/4) = 2 - (3/4) log2 3.
    expected_y = 2.0 - 0.75 * math.log2(3.0)
    assert y_tables[0][0, 0] == pytest.approx(expected_y, abs=1e-12)
    assert expected_y == pytest.approx(0.8112781244591328)
    # Uniform prior over four cells: H(pi) = 2 bits.
    assert x_tables[0][0, 0] == pytest.approx(2.0, abs=1e-12)
    # Root expands iff DeltaL = Y - 2/beta > 0, i.e. beta > 2/Y ~ 2.465.
    threshold = 2.0 / expected_y
    assert reference_qtree(y_tables, x_tables, threshold * 0.99) == set()
    assert reference_qtree(y_tables, x_tables, threshold * 1.01) == {(0, 0, 0)}
    assert reference_leaves({(0, 0, 0)}, 1, 2, 2) == [(0, 0, 1), (0, 1, 1), (1, 0, 1), (1, 1, 1)]


def test_two_by_two_partial_occupancy() -> None:
    occ = np.array([[0.5, 0.0], [0.0, 0.0]])
    y_tables, x_tables = reference_tables(occ)
    # Mixture 1/8; children entropies H_b(1/2) = 1 (weight 1/4) and 0.
    expected_y = _h(0.125, 0.875) - 0.25 * 1.0
    assert y_tables[0][0, 0] == pytest.approx(expected_y, abs=1e-12)
    assert x_tables[0][0, 0] == pytest.approx(2.0, abs=1e-12)


def test_two_by_two_non_uniform_prior() -> None:
    occ = np.array([[1.0, 0.0], [0.7, 0.2]])
    # Bottom row has zero mass and is left out; the top cells weigh 3/4 and 1/4.
    prior = np.array([[3.0, 1.0], [0.0, 0.0]])
    y_tables, x_tables = reference_tables(occ, prior)
    assert y_tables[0][0, 0] == pytest.approx(_h(0.75, 0.25), abs=1e-12)
    assert x_tables[0][0, 0] == pytest.approx(_h(0.75, 0.25), abs=1e-12)
    # Equal halves: one bit each.
    y_tables, x_tables = reference_tables(occ, np.array([[1.0, 1.0], [0.0, 0.0]]))
    assert y_tables[0][0, 0] == pytest.approx(1.0, abs=1e-12)
    assert x_tables[0][0, 0] == pytest.approx(1.0, abs=1e-12)


def test_four_by_four_left_half_occupied() -> None:
    occ = np.zeros((4, 4))
    occ[:, :2] = 1.0
    y_tables, x_tables = reference_tables(occ)
    # Root: quadrants are all-1, all-0, all-1, all-0 -> Y = H_b(1/2) = 1, X = 2.
    assert y_tables[0][0, 0] == pytest.approx(1.0, abs=1e-12)
    assert x_tables[0][0, 0] == pytest.approx(2.0, abs=1e-12)
    # Depth 1: uniform quadrants -> Y = 0, X = (1/4) * 2.
    np.testing.assert_allclose(y_tables[1], 0.0, atol=1e-12)
    np.testing.assert_allclose(x_tables[1], 0.5, atol=1e-12)
    assert reference_qtree(y_tables, x_tables, 1.9) == set()
    assert reference_qtree(y_tables, x_tables, 2.0) == set()  # DeltaL = 0 exactly: no expansion
    for beta in (2.1, 10.0, 1e9):
        assert reference_qtree(y_tables, x_tables, beta) == {(0, 0, 0)}
    assert reference_leaves({(0, 0, 0)}, 2, 4, 4) == [
        (0, 0, 2),
        (0, 2, 2),
        (2, 0, 2),
        (2, 2, 2),
    ]


def test_q_lookahead_expands_root_with_negative_delta_l() -> None:
    # Every 2x2 quadrant holds exactly one occupied cell: the root gains no relevant
    # information (Y = 0) but its children do, so Q-tree search must look ahead.
    occ = np.zeros((4, 4))
    occ[0, 0] = occ[1, 3] = occ[2, 1] = occ[3, 3] = 1.0
    y_tables, x_tables = reference_tables(occ)
    assert y_tables[0][0, 0] == pytest.approx(0.0, abs=1e-12)
    assert x_tables[0][0, 0] == pytest.approx(2.0, abs=1e-12)
    child_y = 0.25 * _h(0.25, 0.75)
    np.testing.assert_allclose(y_tables[1], child_y, atol=1e-12)
    np.testing.assert_allclose(x_tables[1], 0.5, atol=1e-12)
    # Children have Q > 0 iff beta > 0.5 / child_y ~ 2.465; the root iff
    # 4 * child_y - 4 / beta > 0, i.e. beta > 1 / child_y ~ 4.93.
    child_threshold = 0.5 / child_y
    root_threshold = 1.0 / child_y
    beta_mid = 0.5 * (child_threshold + root_threshold)
    assert reference_q_value(y_tables, x_tables, beta_mid, (1, 0, 0)) > 0.0
    assert reference_q_value(y_tables, x_tables, beta_mid, (0, 0, 0)) == 0.0
    assert reference_qtree(y_tables, x_tables, beta_mid) == set()
    full = _all_interior(4, 4)
    assert reference_qtree(y_tables, x_tables, root_threshold * 1.01) == full
    assert reference_leaves(full, 2, 4, 4) == [(r, c, 1) for r in range(4) for c in range(4)]


@pytest.mark.parametrize("use_prior", [False, True])
@pytest.mark.parametrize("shape", RANDOM_SHAPES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tables_sum_to_mutual_information_and_entropy(
    seed: int, shape: tuple[int, int], use_prior: bool
) -> None:
    # Telescoping from the tile roots (Z = the tile T) to the finest tree (Z = X):
    # sum of DeltaI_Y = I(X;Y) - I(T;Y) and sum of DeltaI_X = H(X) - H(T).
    occ = _random_grid(seed, shape)
    prior = _random_prior(seed, shape) if use_prior else None
    y_tables, x_tables = reference_tables(occ, prior)
    total_y = sum(float(y_k.sum()) for y_k in y_tables)
    total_x = sum(float(x_k.sum()) for x_k in x_tables)
    mass = reference_prior(occ, prior)
    levels, _, _ = reference_layout(*shape)
    side = 2**levels
    tile_mass, tile_occupied = [], []
    for row in range(0, shape[0], side):
        for col in range(0, shape[1], side):
            m = mass[row : row + side, col : col + side]
            tile_mass.append(float(m.sum()))
            tile_occupied.append(float((m * occ[row : row + side, col : col + side]).sum()))
    tile_info = bernoulli_entropy(sum(tile_occupied)) - sum(
        m * bernoulli_entropy(o / m) for m, o in zip(tile_mass, tile_occupied, strict=True) if m
    )
    assert total_y == pytest.approx(mutual_information(occ, prior) - tile_info, abs=1e-10)
    assert total_x == pytest.approx(_h(*mass.ravel()) - _h(*tile_mass), abs=1e-10)
    if not use_prior and shape[0] % side == 0 and shape[1] % side == 0:
        assert total_x == pytest.approx(math.log2(side * side), abs=1e-10)  # whole tiles


@pytest.mark.parametrize("use_prior", [False, True])
@pytest.mark.parametrize("shape", RANDOM_SHAPES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_js_bounded_by_weight_entropy(seed: int, shape: tuple[int, int], use_prior: bool) -> None:
    occ = _random_grid(seed, shape)
    prior = _random_prior(seed, shape) if use_prior else None
    y_tables, x_tables = reference_tables(occ, prior)
    for y_k, x_k in zip(y_tables, x_tables, strict=True):
        assert np.all(y_k >= 0.0)
        assert np.all(x_k >= 0.0)
        assert np.all(y_k <= x_k + 1e-12)
    # DeltaL <= 0 everywhere when beta <= 1, so the tree is the root alone.
    for beta in (0.05, 0.5, 0.99):
        assert reference_qtree(y_tables, x_tables, beta) == set()


@pytest.mark.parametrize("use_prior", [False, True])
@pytest.mark.parametrize("shape", RANDOM_SHAPES)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_qtrees_are_nested_and_valid(seed: int, shape: tuple[int, int], use_prior: bool) -> None:
    occ = _random_grid(seed, shape)
    prior = _random_prior(seed, shape) if use_prior else None
    mass = reference_prior(occ, prior)
    y_tables, x_tables = reference_tables(occ, prior)
    levels, rows, cols = reference_layout(*shape)
    previous: set[Node] = set()
    previous_leaf_count = rows * cols
    for beta in BETAS:
        expanded = reference_qtree(y_tables, x_tables, beta)
        assert previous <= expanded
        for k, i, j in expanded:
            assert 0 <= k < levels
            if k > 0:
                assert (k - 1, i // 2, j // 2) in expanded
            row, col, size = node_block((k, i, j), levels)
            assert float(mass[row : row + size, col : col + size].sum()) > 0.0
        leaves = reference_leaves(expanded, levels, *shape)
        assert len(leaves) >= previous_leaf_count
        previous, previous_leaf_count = expanded, len(leaves)


@pytest.mark.parametrize(
    "shape", [(2, 2), (4, 4), (8, 8), (16, 16), (2, 2, 2), (4, 4, 4), (8, 8, 8)]
)
@pytest.mark.parametrize("seed", [0, 1])
def test_large_beta_recovers_finest_tree(seed: int, shape: tuple[int, ...]) -> None:
    # Proposition (convQtreeSearch): with DeltaI_Y > 0 on every depth-(l-1) node, Q-tree search
    # returns the finest tree as beta -> infinity, on quadtrees and octrees. Generic random
    # occupancies satisfy this.
    occ = np.random.default_rng(seed).uniform(0.05, 0.95, size=shape)
    y_tables, x_tables = reference_tables(occ)
    levels = reference_layout(*shape)[0]
    assert np.all(y_tables[-1] > 0.0)
    expanded = reference_qtree(y_tables, x_tables, 1e9)
    assert expanded == _all_interior(*shape)
    leaves = reference_leaves(expanded, levels, *shape)
    assert leaves == [(*cell, 1) for cell in np.ndindex(*shape)]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_non_power_of_two_grid_pads_and_padding_never_appears(seed: int) -> None:
    height, width = 5, 9
    occ = _random_grid(seed, (height, width))
    levels = reference_layout(height, width)[0]
    assert reference_layout(height, width) == (2, 2, 3)  # six 4 x 4 tiles, 8 x 12 in all
    y_tables, x_tables = reference_tables(occ)
    assert [t.shape for t in y_tables] == [(2, 3), (4, 6)]
    assert [t.shape for t in x_tables] == [(2, 3), (4, 6)]
    # Depth 1 (side 2): row i = 3 (rows 6-7) and column j = 5 (cols 10-11) are all padding.
    # Zero-mass nodes carry no information.
    for tables in (y_tables, x_tables):
        assert np.all(tables[1][3, :] == 0.0)
        assert np.all(tables[1][:, 5] == 0.0)
    for beta in [*BETAS, 1e9]:
        expanded = reference_qtree(y_tables, x_tables, beta)
        for node in expanded:
            row, col, _ = node_block(node, levels)
            assert row < height and col < width
        leaves = reference_leaves(expanded, levels, height, width)
        covered = np.zeros((height, width), dtype=int)
        for row, col, size in leaves:
            assert row < height and col < width
            covered[row : row + size, col : col + size] += 1
        assert np.all(covered == 1)
    # The fully expanded tree has exactly one leaf per real cell.
    assert reference_leaves(_all_interior(height, width), levels, height, width) == [
        (r, c, 1) for r in range(height) for c in range(width)
    ]


def test_reference_leaves_rejects_invalid_trees() -> None:
    with pytest.raises(ValueError):
        reference_leaves({(1, 0, 0)}, 2, 4, 4)  # parent not expanded
    with pytest.raises(ValueError):
        reference_leaves({(0, 0, 0)}, 0, 1, 1)  # depth-l node expanded


# ----------------------------------------------------------------------------------------------
# Leaf graph
# ----------------------------------------------------------------------------------------------


def _edge(a: Block, b: Block) -> frozenset[Block]:
    return frozenset((a, b))


def test_leaf_edges_hand_drawn_tree() -> None:
    # 4x4 grid, root and its top-left quadrant expanded:
    #   +--+--+-----+
    #   |a |b |     |
    #   +--+--+  e  |
    #   |c |d |     |
    #   +--+--+--+--+
    #   |     |     |
    #   |  f  |  g  |
    #   +-----+-----+
    leaves = reference_leaves({(0, 0, 0), (1, 0, 0)}, 2, 4, 4)
    a, b, c, d = (0, 0, 1), (0, 1, 1), (1, 0, 1), (1, 1, 1)
    e, f, g = (0, 2, 2), (2, 0, 2), (2, 2, 2)
    assert leaves == sorted([a, b, c, d, e, f, g])
    expected = {
        _edge(a, b),
        _edge(a, c),
        _edge(b, d),
        _edge(c, d),
        _edge(b, e),
        _edge(d, e),
        _edge(c, f),
        _edge(d, f),
        _edge(e, g),
        _edge(f, g),
    }
    # Not neighbours: a-d, b-c (corners), d-g and e-f (corners), a-e, a-f, ...
    assert reference_leaf_edges(leaves, 4, 4) == expected


def test_leaf_edges_with_padding() -> None:
    # 3x3 grid: four 2x2 tiles (4x4 in all) whose real parts are 2x2, 2x1, 1x2 and 1x1;
    # they form a 4-cycle (the diagonals only touch at corners).
    leaves = reference_leaves(set(), 1, 3, 3)
    assert leaves == [(0, 0, 2), (0, 2, 2), (2, 0, 2), (2, 2, 2)]
    assert reference_leaf_edges(leaves, 3, 3) == {
        _edge((0, 0, 2), (0, 2, 2)),
        _edge((0, 0, 2), (2, 0, 2)),
        _edge((0, 2, 2), (2, 2, 2)),
        _edge((2, 0, 2), (2, 2, 2)),
    }
    # 5x9 grid: six 4x4 tiles; expanding the bottom-right one leaves only its real top-left
    # child (the others are pure padding and disappear).
    leaves = reference_leaves({(0, 1, 2)}, 2, 5, 9)
    assert leaves == [(0, 0, 4), (0, 4, 4), (0, 8, 4), (4, 0, 4), (4, 4, 4), (4, 8, 2)]
    assert reference_leaf_edges(leaves, 5, 9) == {
        _edge((0, 0, 4), (0, 4, 4)),
        _edge((0, 4, 4), (0, 8, 4)),
        _edge((4, 0, 4), (4, 4, 4)),
        _edge((4, 4, 4), (4, 8, 2)),
        _edge((0, 0, 4), (4, 0, 4)),
        _edge((0, 4, 4), (4, 4, 4)),
        _edge((0, 8, 4), (4, 8, 2)),
    }


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (3, 5), (4, 4), (6, 2)])
def test_finest_leaf_graph_is_four_connected_grid(shape: tuple[int, int]) -> None:
    height, width = shape
    levels = reference_layout(height, width)[0]
    leaves = reference_leaves(_all_interior(height, width), levels, height, width)
    edges = reference_leaf_edges(leaves, height, width)
    assert len(edges) == height * (width - 1) + width * (height - 1)
    for edge in edges:
        (r1, c1, _), (r2, c2, _) = sorted(edge)
        assert abs(r1 - r2) + abs(c1 - c2) == 1


# ----------------------------------------------------------------------------------------------
# Costs and paths
# ----------------------------------------------------------------------------------------------


def test_cell_costs_and_block_costs() -> None:
    occ = np.array([[0.0, 0.9, 0.0], [0.0, 0.2, 0.5]])
    c, big_m = reference_cell_costs(occ, 0.5, 1.0, 1.0)
    # A 2x3 grid is two 2x2 tiles, 8 cells with the padding, so M = 8 * (1 + 0.5) + 2 = 14.
    assert big_m == pytest.approx(14.0)
    np.testing.assert_allclose(c, [[1.0, 14.0, 1.0], [1.0, 1.2, 1.5]])  # p = eps is feasible
    assert c.dtype == np.float64
    assert reference_block_cost(c, 0, 0, 2) == pytest.approx(17.2)
    assert reference_block_cost(c, 0, 2, 2) == pytest.approx(2.5)  # padding costs nothing
    assert reference_block_cost(c, 2, 0, 2) == 0.0
    c, big_m = reference_cell_costs(occ, 0.0, 0.5, 0.25)
    assert big_m == pytest.approx(8 * 0.5 + 2.0)
    np.testing.assert_allclose(c, [[0.5, 6.0, 0.5], [0.5, 6.0, 6.0]])


def test_finest_cost_by_hand() -> None:
    occ = np.array([[0.0, 0.9, 0.0], [0.0, 0.2, 0.0]])
    c, big_m = reference_cell_costs(occ, 0.5, 1.0, 1.0)
    # Costs [[1, 14, 1], [1, 1.2, 1]]: go around the obstacle, 1 + 1 + 1.2 + 1 + 1 = 5.2
    # (straight through would be 1 + 14 + 1 = 16).
    assert reference_finest_cost(c, (0, 0), (0, 2)) == pytest.approx(5.2)
    assert reference_finest_cost(c, (0, 0), (0, 2)) < big_m
    assert reference_finest_cost(c, (0, 0), (0, 1)) == pytest.approx(15.0)
    assert reference_finest_cost(c, (1, 1), (1, 1)) == pytest.approx(1.2)
    assert reference_finest_cost(c, (0, 0), (1, 0)) == pytest.approx(2.0)


def test_abstract_cost_by_hand() -> None:
    occ = np.array([[0.0, 0.9, 0.0], [0.0, 0.2, 0.0]])
    c, _ = reference_cell_costs(occ, 0.5, 1.0, 1.0)
    levels = reference_layout(2, 3)[0]
    start, goal = (0, 0), (0, 2)
    # The tile roots alone: (0,0,2) costs 1 + 14 + 1 + 1.2 = 17.2 and (0,2,2) costs 2.
    root_leaves = reference_leaves(set(), levels, 2, 3)
    assert root_leaves == [(0, 0, 2), (0, 2, 2)]
    assert reference_abstract_cost(root_leaves, c, start, goal) == pytest.approx(19.2)
    assert reference_abstract_cost(root_leaves, c, (1, 2), goal) == pytest.approx(2.0)
    # Expanding the first tile lets the path skirt the obstacle: 1 + 1 + 1.2 + 2.
    leaves = reference_leaves({(0, 0, 0)}, levels, 2, 3)
    assert leaves == [(0, 0, 1), (0, 1, 1), (0, 2, 2), (1, 0, 1), (1, 1, 1)]
    assert reference_abstract_cost(leaves, c, start, goal) == pytest.approx(5.2)
    assert reference_finest_cost(c, start, goal) == pytest.approx(5.2)


def _feasible_path_exists(
    occ: np.ndarray, epsilon: float, leaves: list[Block], start: Block, goal: Block
) -> bool:
    """Breadth-first search over epsilon-feasible leaves only."""
    feasible = {leaf for leaf in leaves if reference_is_eps_feasible(occ, epsilon, [leaf])}
    if start not in feasible or goal not in feasible:
        return False
    neighbours: dict[Block, list[Block]] = {leaf: [] for leaf in leaves}
    for edge in reference_leaf_edges(leaves, *occ.shape):
        a, b = sorted(edge)
        neighbours[a].append(b)
        neighbours[b].append(a)
    seen, queue = {start}, deque([start])
    while queue:
        leaf = queue.popleft()
        for other in neighbours[leaf]:
            if other in feasible and other not in seen:
                seen.add(other)
                queue.append(other)
    return goal in seen


def _holding_leaf(leaves: list[Block], cell: tuple[int, ...]) -> Block:
    return next(
        b
        for b in leaves
        if all(start <= i < start + b[-1] for i, start in zip(cell, b, strict=False))
    )


@pytest.mark.parametrize(
    "shape", [(4, 4), (3, 5), (8, 8), (7, 12), (16, 16), (4, 4, 4), (3, 5, 2), (5, 3, 7)]
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_abstract_cost_monotone_converges_and_flags_feasibility(
    seed: int, shape: tuple[int, ...]
) -> None:
    """Theorem 1 and Prop. 2 on quadtrees and octrees (face-adjacent leaves): on the trees
    T_beta of growing beta the abstract cost never rises, is below M exactly when an
    epsilon-feasible leaf path exists, and ends at the 4- or 6-connected cells' optimum."""
    occ = _random_grid(seed, shape)
    epsilon, lambda1, lambda2 = 0.4, 0.7, 0.9
    c, big_m = reference_cell_costs(occ, epsilon, lambda1, lambda2)
    rng = np.random.default_rng(seed + 7)
    start, goal = (tuple(int(rng.integers(n)) for n in shape) for _ in range(2))
    levels = reference_layout(*shape)[0]
    y_tables, x_tables = reference_tables(occ)
    previous = math.inf
    for beta in [*BETAS, 1e9]:
        leaves = reference_leaves(reference_qtree(y_tables, x_tables, beta), levels, *shape)
        cost = reference_abstract_cost(leaves, c, start, goal)
        # Theorem (monotonicCost): refining the tree never increases the optimal cost.
        assert cost <= previous + 1e-9
        previous = cost
        # Proposition (epsFeasibleAbsPath): J < M iff the path is epsilon-feasible.
        feasible = _feasible_path_exists(
            occ, epsilon, leaves, _holding_leaf(leaves, start), _holding_leaf(leaves, goal)
        )
        assert (cost < big_m) == feasible
    finest = reference_finest_cost(c, start, goal)
    assert previous >= finest - 1e-9
    full_leaves = reference_leaves(_all_interior(*shape), levels, *shape)
    assert reference_abstract_cost(full_leaves, c, start, goal) == pytest.approx(finest)
    assert (finest < big_m) == _feasible_path_exists(
        occ, epsilon, full_leaves, (*start, 1), (*goal, 1)
    )


def test_is_eps_feasible() -> None:
    occ = np.array([[0.0, 0.9, 0.0], [0.0, 0.2, 0.3]])
    assert reference_is_eps_feasible(occ, 0.3, [(0, 0, 1), (1, 0, 2)])
    assert reference_is_eps_feasible(occ, 0.3, [(0, 2, 2)])  # padding is ignored
    assert not reference_is_eps_feasible(occ, 0.3, [(0, 0, 2)])
    assert not reference_is_eps_feasible(occ, 0.29, [(1, 2, 1)])
    assert reference_is_eps_feasible(occ, 0.9, [(0, 0, 4)])
    assert reference_is_eps_feasible(occ, 0.0, [])


def test_bernoulli_entropy_values() -> None:
    assert bernoulli_entropy(0.0) == 0.0
    assert bernoulli_entropy(1.0) == 0.0
    assert bernoulli_entropy(0.5) == pytest.approx(1.0)
    assert bernoulli_entropy(0.25) == pytest.approx(0.8112781244591328)


# ----------------------------------------------------------------------------------------------
# Octrees (d = 3, issue 23): the same definitions, with 2^3 children
# ----------------------------------------------------------------------------------------------

VOLUME_SHAPES = [(1, 1, 1), (2, 2, 2), (3, 5, 2), (4, 4, 4), (5, 3, 7), (8, 8, 8)]


def test_octree_geometry() -> None:
    assert reference_layout(5, 3, 7) == (1, 3, 2, 4)
    assert reference_layout(896, 390, 255) == (7, 7, 4, 2)
    assert node_block((1, 1, 0, 2), 3) == (4, 0, 8, 4)
    children = node_children((0, 0, 0, 0))
    assert children == [(1, a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    assert block_real_cells((2, 0, 0, 2), 3, 1, 2) == [(2, 0, 0), (2, 0, 1)]


def test_two_by_two_by_two_one_occupied_voxel() -> None:
    occ = np.zeros((2, 2, 2))
    occ[1, 0, 1] = 1.0
    y_tables, x_tables = reference_tables(occ)
    assert [t.shape for t in y_tables] == [(1, 1, 1)]
    # Deterministic children: JS = H_b(1/8); the uniform split of 8 is log2 8 = 3 bits.
    assert y_tables[0][0, 0, 0] == pytest.approx(_h(1 / 8, 7 / 8), abs=1e-12)
    assert x_tables[0][0, 0, 0] == pytest.approx(3.0, abs=1e-12)
    threshold = 3.0 / _h(1 / 8, 7 / 8)
    assert reference_qtree(y_tables, x_tables, threshold * 0.99) == set()
    assert reference_qtree(y_tables, x_tables, threshold * 1.01) == {(0, 0, 0, 0)}


@pytest.mark.parametrize("use_prior", [False, True])
@pytest.mark.parametrize("shape", VOLUME_SHAPES)
@pytest.mark.parametrize("seed", [0, 1])
def test_octree_tables_sum_to_mutual_information_and_entropy(
    seed: int, shape: tuple[int, int, int], use_prior: bool
) -> None:
    # As in 2-D: telescoping from the tile roots to the voxels.
    occ = _random_grid(seed, shape)
    prior = _random_prior(seed, shape) if use_prior else None
    y_tables, x_tables = reference_tables(occ, prior)
    mass = reference_prior(occ, prior)
    side = 2 ** reference_layout(*shape)[0]
    tiles = [
        (float(m.sum()), float((m * o).sum()))
        for m, o in (
            (
                mass[a : a + side, b : b + side, c : c + side],
                occ[a : a + side, b : b + side, c : c + side],
            )
            for a in range(0, shape[0], side)
            for b in range(0, shape[1], side)
            for c in range(0, shape[2], side)
        )
    ]
    tile_info = bernoulli_entropy(sum(o for _, o in tiles)) - sum(
        m * bernoulli_entropy(o / m) for m, o in tiles if m
    )
    total_y = sum(float(y_k.sum()) for y_k in y_tables)
    total_x = sum(float(x_k.sum()) for x_k in x_tables)
    assert total_y == pytest.approx(mutual_information(occ, prior) - tile_info, abs=1e-10)
    assert total_x == pytest.approx(_h(*mass.ravel()) - _h(*(m for m, _ in tiles)), abs=1e-10)


@pytest.mark.parametrize("shape", VOLUME_SHAPES)
@pytest.mark.parametrize("seed", [0, 1])
def test_octrees_are_bounded_nested_and_grow_to_the_voxels(
    seed: int, shape: tuple[int, int, int]
) -> None:
    occ = _random_grid(seed, shape)
    y_tables, x_tables = reference_tables(occ)
    for y_k, x_k in zip(y_tables, x_tables, strict=True):
        assert np.all(y_k >= 0.0) and np.all(y_k <= x_k + 1e-12)  # JS_pi <= H(pi)
    assert reference_qtree(y_tables, x_tables, 0.99) == set()  # DeltaL <= 0 for beta <= 1
    levels = len(y_tables)
    previous: set[Node] = set()
    for beta in BETAS:
        expanded = reference_qtree(y_tables, x_tables, beta)
        assert previous <= expanded  # Theorem 1's premise: trees grow with beta
        for k, *index in expanded:
            assert 0 <= k < levels
            if k > 0:
                assert (k - 1, *(i // 2 for i in index)) in expanded
        previous = expanded


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_voxel_optimum_of_an_extruded_map_is_its_slices(seed: int) -> None:
    """eq. 1 in 3-D, on the 6-connected voxel graph: a map repeated along the first axis has
    the optimum of one slice between two cells of a slice (a path's projection onto the
    slice enters cells of the same costs, and fewer of them). M follows the tiles' voxels."""
    occ = _random_grid(seed, (6, 7))
    volume = np.stack([occ] * 3)
    c2, m2 = reference_cell_costs(occ, 0.5, 0.001, 1.0)
    c3, m3 = reference_cell_costs(volume, 0.5, 0.001, 1.0)
    levels, *tiles = reference_layout(*volume.shape)
    assert m3 == pytest.approx(math.prod(tiles) * 8**levels * 0.501 + 2.0)
    np.testing.assert_array_equal(np.where(c3 == m3, np.inf, c3)[1], np.where(c2 == m2, np.inf, c2))
    free = [cell for cell in np.ndindex(6, 7) if c2[cell] < m2]
    checked = 0
    for start, goal in zip(free, free[::-1], strict=True):
        expected = reference_finest_cost(c2, start, goal)
        if expected >= m2:
            continue  # no feasible path in the slice: M differs between the two
        assert reference_finest_cost(c3, (1, *start), (1, *goal)) == pytest.approx(expected)
        checked += 1
    assert checked >= 4
    # Across the slices: straight along the first axis, three free voxels.
    free = np.zeros((3, 2, 2))
    c_free, _ = reference_cell_costs(free, 0.5, 0.001, 1.0)
    assert reference_finest_cost(c_free, (0, 0, 0), (2, 0, 0)) == pytest.approx(0.003)


def test_octree_leaf_edges_are_faces() -> None:
    """A 2x2x2 volume of voxels: each voxel has three face neighbours (12 edges); the 8
    leaves of a 4x4x4 octant meet the octant beside it across a face only."""
    voxels = [(*cell, 1) for cell in np.ndindex(2, 2, 2)]
    edges = reference_leaf_edges(voxels, 2, 2, 2)
    assert len(edges) == 12
    assert all(sum(a != b for a, b in zip(*sorted(edge), strict=True)) == 1 for edge in edges)
    big, small = (0, 0, 0, 2), [(2, *cell, 1) for cell in np.ndindex(2, 2)]
    edges = reference_leaf_edges([big, *small, (2, 0, 2, 2)], 4, 2, 4)
    assert {frozenset((big, leaf)) for leaf in small} <= edges
    assert frozenset((big, (2, 0, 2, 2))) not in edges  # they meet along an edge only
