// A tree's leaves, prepared for drawing many frames: outlines by size and tile, obstacles as a mask.
//
// Outlines of leaves smaller than MIN_OUTLINE_PX on screen are noise, so they
// are grouped by leaf size and skipped at that zoom; within a size they are
// grouped in tiles of TILE cells, so a zoomed-in frame strokes only the
// tiles it sees. A group's Path2D is built the first time it is drawn.
// Epsilon-obstacle leaves are painted once into a mask (one pixel per cell, at
// most MASK_MAX_SIDE pixels a side) that every frame draws like the map.

const TILE = 256;
const MIN_OUTLINE_PX = 4;
const MASK_MAX_SIDE = 4096;

export class TreeLayer {
  // columns: {row, col, size, cost, obstacle}, one entry per leaf (GET .../abstraction?format=columns);
  // obstacleColour: the shade of epsilon-obstacle leaves (leaves are disjoint: painted once each).
  constructor(columns, height, width, obstacleColour) {
    this.height = height;
    this.width = width;
    this.columns = columns;
    this.groups = new Map();
    const { row, col, size } = columns;
    for (let i = 0; i < size.length; i += 1) {
      const s = size[i];
      let bySize = this.groups.get(s);
      if (!bySize) {
        bySize = { tile: Math.max(TILE, s), tiles: new Map() };
        this.groups.set(s, bySize);
      }
      const key = this.tileKey(Math.floor(row[i] / bySize.tile), Math.floor(col[i] / bySize.tile));
      let group = bySize.tiles.get(key);
      if (!group) {
        group = { leaves: [], path: null };
        bySize.tiles.set(key, group);
      }
      group.leaves.push(i);
    }
    this.mask = this.paintObstacles(obstacleColour);
  }

  tileKey(tileRow, tileCol) {
    return tileRow * 65536 + tileCol;
  }

  paintObstacles(colour) {
    const { row, col, size, obstacle } = this.columns;
    if (!obstacle.some(Boolean)) return null;
    const k = Math.min(1, MASK_MAX_SIDE / Math.max(this.height, this.width));
    const mask = new OffscreenCanvas(
      Math.ceil(this.width * k),
      Math.ceil(this.height * k),
    );
    const ctx = mask.getContext("2d");
    ctx.scale(k, k);
    ctx.fillStyle = colour;
    for (let i = 0; i < obstacle.length; i += 1) {
      if (!obstacle[i]) continue;
      const w = Math.min(col[i] + size[i], this.width) - col[i];
      const h = Math.min(row[i] + size[i], this.height) - row[i];
      ctx.fillRect(col[i], row[i], w, h);
    }
    return mask;
  }

  drawObstacles(ctx) {
    if (this.mask) ctx.drawImage(this.mask, 0, 0, this.width, this.height);
  }

  // visible: the cells in view ({top, bottom, left, right}) and the zoom (pxPerCell).
  drawOutlines(ctx, visible, colour) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1 / visible.pxPerCell;
    for (const [s, bySize] of this.groups) {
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
      const { row, col, size } = this.columns;
      const path = new Path2D();
      for (const i of group.leaves) {
        const w = Math.min(col[i] + size[i], this.width) - col[i];
        const h = Math.min(row[i] + size[i], this.height) - row[i];
        path.rect(col[i], row[i], w, h);
      }
      group.path = path;
    }
    return group.path;
  }
}
