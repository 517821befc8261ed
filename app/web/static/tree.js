// Trees' leaves, ready to draw in many frames: prepared by the tree worker, drawn here.
//
// Outlines of leaves smaller than MIN_OUTLINE_PX on screen are noise, so the
// worker groups leaves by size (skipped at that zoom) and, within a size, by
// tile, so a zoomed-in frame strokes only the tiles it sees; a group's Path2D
// is built the first time it is drawn. Epsilon-obstacle leaves come painted in
// a mask (one pixel per cell, at most 4096 a side) that each frame draws like the map.

const MIN_OUTLINE_PX = 4;

export class TreeLayer {
  constructor(tree, height, width) {
    this.height = height;
    this.width = width;
    this.tree = tree;
    // The height of the slice these leaves cross on a voxel map; null on a grid.
    this.z = tree.z;
    this.bySize = new Map();
    for (const g of tree.groups) {
      let bySize = this.bySize.get(g.size);
      if (!bySize) {
        bySize = { tile: g.tile, tiles: new Map() };
        this.bySize.set(g.size, bySize);
      }
      bySize.tiles.set(this.tileKey(g.tileRow, g.tileCol), { ...g, path: null });
    }
  }

  tileKey(tileRow, tileCol) {
    return tileRow * 65536 + tileCol;
  }

  // Frees the mask at once rather than whenever the garbage collector runs.
  close() {
    this.tree.mask?.close();
  }

  drawObstacles(ctx) {
    if (this.tree.mask) ctx.drawImage(this.tree.mask, 0, 0, this.width, this.height);
  }

  // visible: the cells in view ({top, bottom, left, right}) and the zoom (pxPerCell).
  drawOutlines(ctx, visible, colour) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1 / visible.pxPerCell;
    for (const [s, bySize] of this.bySize) {
      if (s * visible.pxPerCell < MIN_OUTLINE_PX) continue;
      const t = bySize.tile;
      const r0 = Math.max(0, Math.floor(visible.top / t));
      const r1 = Math.floor(Math.min(visible.bottom, this.height - 1) / t);
      const c0 = Math.max(0, Math.floor(visible.left / t));
      const c1 = Math.floor(Math.min(visible.right, this.width - 1) / t);
      for (let tr = r0; tr <= r1; tr += 1) {
        for (let tc = c0; tc <= c1; tc += 1) {
          const group = bySize.tiles.get(this.tileKey(tr, tc));
          if (group) ctx.stroke(this.outlines(group));
        }
      }
    }
  }

  outlines(group) {
    if (!group.path) {
      const { row, col, size, order } = this.tree;
      const path = new Path2D();
      for (let k = group.start; k < group.end; k += 1) {
        const i = order[k];
        const w = Math.min(col[i] + size[i], this.width) - col[i];
        const h = Math.min(row[i] + size[i], this.height) - row[i];
        path.rect(col[i], row[i], w, h);
      }
      group.path = path;
    }
    return group.path;
  }
}

// One tree worker per stream: closing it drops its kept columns.
export class TreeLoader {
  constructor(info, obstacleColour) {
    this.info = info;
    this.obstacleColour = obstacleColour;
    this.worker = new Worker("/static/tree-worker.js", { type: "module" });
    this.pending = new Map();
    this.asked = 0;
    this.worker.onmessage = ({ data }) => {
      const { resolve, reject } = this.pending.get(data.id);
      this.pending.delete(data.id);
      if (data.error !== undefined) reject(new Error(data.error));
      else resolve(data.tree);
    };
  }

  // source: {key, columns} (see leaves.js); resolves to a TreeLayer.
  async load(source) {
    this.asked += 1;
    const id = this.asked;
    const tree = await new Promise((resolve, reject) => {
      this.pending.set(id, { resolve, reject });
      const { key, ...where } = source;
      this.worker.postMessage({
        id,
        key,
        source: where,
        height: this.info.height,
        width: this.info.width,
        obstacleColour: this.obstacleColour,
      });
    });
    const now = performance.now();
    performance.measure(`tree read ${tree.vertices} leaves`, { end: now, duration: tree.readMs });
    performance.measure(`tree prepare ${tree.vertices} leaves`, {
      end: now,
      duration: tree.prepareMs,
    });
    return new TreeLayer(tree, this.info.height, this.info.width);
  }

  close() {
    this.worker.terminate();
  }
}
