// Where a refinement's leaves come from: the stream itself.
//
// The page asks the stream for tree_changes: each refinement says which leaves are new in
// its tree and which are gone since the last one sent (trees only split, so the new ones
// cover the gone ones exactly). Applied in order they give every refinement's tree, the
// refined ones too, with nothing fetched. On T_W every cell is a leaf: no outlines. A change
// too large to send is left out (`omitted`): that tree gets no outlines either, and the next
// change sent is complete.

// The leaves of the stream so far, as "row,col,size" -> epsilon-obstacle flag.
export class StreamTree {
  constructor() {
    this.leaves = new Map();
  }

  // The columns {row, col, size, obstacle} of a refinement's tree, or null on T_W and for a
  // tree whose changes were left out.
  apply(refinement) {
    const changes = refinement.tree_changes;
    if (!changes) return null;
    if (changes.omitted) {
      this.leaves.clear();
      return null;
    }
    if (changes.complete) this.leaves.clear();
    const gone = changes.removed;
    for (let i = 0; i < gone.row.length; i += 1) {
      this.leaves.delete(`${gone.row[i]},${gone.col[i]},${gone.size[i]}`);
    }
    const added = changes.new;
    for (let i = 0; i < added.row.length; i += 1) {
      this.leaves.set(`${added.row[i]},${added.col[i]},${added.size[i]}`, added.obstacle[i]);
    }
    const n = this.leaves.size;
    const columns = {
      row: new Int32Array(n),
      col: new Int32Array(n),
      size: new Int32Array(n),
      obstacle: new Uint8Array(n),
    };
    let i = 0;
    for (const [key, obstacle] of this.leaves) {
      const [row, col, size] = key.split(",");
      columns.row[i] = Number(row);
      columns.col[i] = Number(col);
      columns.size[i] = Number(size);
      columns.obstacle[i] = obstacle ? 1 : 0;
      i += 1;
    }
    return columns;
  }
}

// A function of a refinement giving null (no outlines to draw: T_W) or its leaves' source
// for the tree worker, {key, columns}: the columns StreamTree.apply made when it came.
export function leavesOf(refinement) {
  if (!refinement.columns) return null;
  return { key: `${refinement.map_version}-${refinement.seq}`, columns: refinement.columns };
}
