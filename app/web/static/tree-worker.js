// The tree worker: prepares a tree's leaf columns for drawing, off the main thread. A tree
// of a 4096² map holds up to millions of leaves: grouped and painted on the page's thread
// they would freeze it for seconds.
//
// Asked {id, key, source: {columns, z?}, height, width, obstacleColour}, it answers {id,
// tree} or {id, error}. A tree is {vertices; row, col, size: Int32Array; order: the leaf
// indices, grouped; groups: [{size, tile, tileRow, tileCol, start, end}]; mask: an
// ImageBitmap of the epsilon-obstacle leaves, or null; z: the slice's height, or null on a
// grid; readMs; prepareMs}. A source with a z is an octree's: its slice at that height is
// drawn (sliceOf). Columns are kept by key, so a tree shown again is not converted again.

import { sliceOf } from "./leaves.js";

const TILE = 256;
const MASK_MAX_SIDE = 4096;
const columnsByKey = new Map();

function read(table) {
  return {
    vertices: table.size.length,
    row: Int32Array.from(table.row),
    col: Int32Array.from(table.col),
    size: Int32Array.from(table.size),
    obstacle: Uint8Array.from(table.obstacle, Number),
  };
}

// Leaves grouped by size, then by tile of max(TILE, size) cells (a counting sort).
function group(columns) {
  const { row, col, size, vertices } = columns;
  const keys = new Map();
  const leafGroup = new Int32Array(vertices);
  const groups = [];
  for (let i = 0; i < vertices; i += 1) {
    const s = size[i];
    const tile = Math.max(TILE, s);
    const tileRow = Math.floor(row[i] / tile);
    const tileCol = Math.floor(col[i] / tile);
    const key = `${s}:${tileRow}:${tileCol}`;
    let g = keys.get(key);
    if (g === undefined) {
      g = groups.length;
      keys.set(key, g);
      groups.push({ size: s, tile, tileRow, tileCol, start: 0, end: 0 });
    }
    leafGroup[i] = g;
    groups[g].end += 1;
  }
  let start = 0;
  for (const g of groups) {
    const count = g.end;
    g.start = start;
    g.end = start;
    start += count;
  }
  const order = new Int32Array(vertices);
  for (let i = 0; i < vertices; i += 1) {
    const g = groups[leafGroup[i]];
    order[g.end] = i;
    g.end += 1;
  }
  return { order, groups };
}

// Leaves are disjoint: each obstacle leaf is painted once, in the shade itself.
function paintObstacles(columns, height, width, colour) {
  const { row, col, size, obstacle, vertices } = columns;
  if (!obstacle.includes(1)) return null;
  const k = Math.min(1, MASK_MAX_SIDE / Math.max(height, width));
  const canvas = new OffscreenCanvas(Math.ceil(width * k), Math.ceil(height * k));
  const ctx = canvas.getContext("2d");
  ctx.scale(k, k);
  ctx.fillStyle = colour;
  for (let i = 0; i < vertices; i += 1) {
    if (!obstacle[i]) continue;
    const w = Math.min(col[i] + size[i], width) - col[i];
    const h = Math.min(row[i] + size[i], height) - row[i];
    ctx.fillRect(col[i], row[i], w, h);
  }
  return canvas.transferToImageBitmap();
}

self.onmessage = ({ data }) => {
  const { id, key, source, height, width, obstacleColour } = data;
  try {
    const began = performance.now();
    let table = columnsByKey.get(key);
    if (!table) {
      table = read(source.z === undefined ? source.columns : sliceOf(source.columns, source.z));
      columnsByKey.set(key, table);
    }
    const readAt = performance.now();
    const { order, groups } = group(table);
    const mask = paintObstacles(table, height, width, obstacleColour);
    // Copies go to the page; the kept columns stay here for the next time.
    const tree = {
      vertices: table.vertices,
      row: table.row.slice(),
      col: table.col.slice(),
      size: table.size.slice(),
      order,
      groups,
      mask,
      z: source.z ?? null,
      readMs: readAt - began,
      prepareMs: performance.now() - readAt,
    };
    const transfer = [tree.row.buffer, tree.col.buffer, tree.size.buffer, order.buffer];
    postMessage({ id, tree }, mask ? [...transfer, mask] : transfer);
  } catch (error) {
    postMessage({ id, error: error.message });
  }
};
