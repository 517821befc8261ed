// Where a refinement's leaves come from: the stream itself.
//
// The page asks the stream for tree_changes: each refinement says which leaves are new in
// its tree and which are gone since the last one sent (trees only split, so the new ones
// cover the gone ones exactly). Applied in order they give every refinement's tree, the
// refined ones too, with nothing fetched. On T_W every cell is a leaf: no outlines. A change
// too large to send is left out (`omitted`): that tree gets no outlines either, and the next
// change sent is complete.
//
// On a voxel map the leaves are octree cubes (x, y, z, size); a slice at height z draws
// those crossing it as the squares of a 2-D tree: rows x, cols y (sliceOf).

// A leaf's key and its columns, on grids and on voxel maps.
const LEAF_KEYS = {
  cells: {
    names: ["row", "col", "size"],
    key: (table, i) => `${table.row[i]},${table.col[i]},${table.size[i]}`,
  },
  voxels: {
    names: ["x", "y", "z", "size"],
    key: (table, i) => `${table.x[i]},${table.y[i]},${table.z[i]},${table.size[i]}`,
  },
};

// The leaves of the stream so far on map `info`, as their key -> epsilon-obstacle flag.
export class StreamTree {
  constructor(info) {
    this.leafKeys = info.depth == null ? LEAF_KEYS.cells : LEAF_KEYS.voxels;
    this.leaves = new Map();
  }

  // The columns {row, col, size, obstacle} ({x, y, z, size, obstacle} on a voxel map) of a
  // refinement's tree, or null on T_W and for a tree whose changes were left out.
  apply(refinement) {
    const changes = refinement.tree_changes;
    if (!changes) return null;
    if (changes.omitted) {
      this.leaves.clear();
      return null;
    }
    if (changes.complete) this.leaves.clear();
    const { names, key } = this.leafKeys;
    const gone = changes.removed;
    for (let i = 0; i < gone.size.length; i += 1) this.leaves.delete(key(gone, i));
    const added = changes.new;
    for (let i = 0; i < added.size.length; i += 1) {
      this.leaves.set(key(added, i), added.obstacle[i]);
    }
    const n = this.leaves.size;
    const columns = { obstacle: new Uint8Array(n) };
    for (const name of names) columns[name] = new Int32Array(n);
    let i = 0;
    for (const [leaf, obstacle] of this.leaves) {
      const values = leaf.split(",");
      for (let k = 0; k < names.length; k += 1) columns[names[k]][i] = Number(values[k]);
      columns.obstacle[i] = obstacle ? 1 : 0;
      i += 1;
    }
    return columns;
  }
}

// The leaves of an octree's columns that cross height z (z <= height < z + size), as the
// columns {row, col, size, obstacle} of the slice's squares: row x, col y.
export function sliceOf(columns, height) {
  const { x, y, z, size, obstacle } = columns;
  const crossing = [];
  for (let i = 0; i < size.length; i += 1) {
    if (z[i] <= height && height < z[i] + size[i]) crossing.push(i);
  }
  const pick = (column, Type) => Type.from(crossing, (i) => column[i]);
  return {
    row: pick(x, Int32Array),
    col: pick(y, Int32Array),
    size: pick(size, Int32Array),
    obstacle: pick(obstacle, Uint8Array),
  };
}

// The leaves' source of a refinement for the tree worker, {key, columns} (and on a voxel
// map the slice's height, z), or null (no outlines to draw: T_W). The columns are those
// StreamTree.apply made when it came.
export function leavesOf(refinement, z) {
  if (!refinement.columns) return null;
  const key = `${refinement.map_version}-${refinement.seq}`;
  if (z === null) return { key, columns: refinement.columns };
  return { key: `${key}@${z}`, columns: refinement.columns, z };
}
