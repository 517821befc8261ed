// The map canvas: the grid picture, a tree's leaves, a path and its ends, with pan and zoom.
//
// The grid is decoded once into an ImageBitmap (one pixel per cell) and every
// frame draws it with a transform, so a frame costs the canvas's pixels, not
// the map's cells. Coordinates inside a frame are cells: x = col, y = row.
//
// On a voxel map the picture is one slice (its height z with it), the leaves drawn are
// those crossing that slice (a layer of another slice waits for its picture), and the
// path is its projection across all heights (voxels.js). Each frame writes what it drew on
// the canvas: data-z (the slice; "" on a grid), data-leaves (leaves outlined),
// data-path-cells (x-y cells of the path's projection) and data-slice-blocks (path blocks
// crossing the slice), the last two on voxel maps only.
//
// A drag pans and a click picks a cell (tool "pan"), or, with the tool "paint", a drag is
// a stroke: onStroke("down" | "move" | "up", cell) with the cell under the pointer (null
// outside the map), and the brush's square follows the pointer.

import { brushSquare } from "./paint.js";
import { niceStep } from "./ticks.js";
import { drawVoxelPath, isVoxelMap, projectedCells } from "./voxels.js";

const MARGIN = { left: 64, right: 12, top: 10, bottom: 34 };
const MAX_PX_PER_CELL = 48;
const MIN_ZOOM_OF_FIT = 0.5;
const CLICK_SLOP_PX = 4;
const MARKER_RADIUS_PX = 6;
const PATH_WIDTH_PX = 3;
const TICK_SPACING_PX = 90;
const OFF_SLICE_ALPHA = 0.45;

// Whether points on the map can be given in metres: a resolution and an origin (of yaw 0 on
// a grid; a voxel map's origin is x, y, z).
export function hasFrame(info) {
  if (info.resolution === null || info.origin === null) return false;
  return isVoxelMap(info) || info.origin[2] === 0;
}

// The axes' ticks and names: a grid's x with col and y upward in metres (else col and row),
// a voxel map's y with col and x with row (in metres or voxels).
function axesOf(info) {
  const frame = hasFrame(info);
  const res = info.resolution;
  // Cells to metres and back along axis k of the origin, or cells as they are.
  const along = (k) =>
    frame
      ? { to: (cell) => info.origin[k] + cell * res, from: (v) => (v - info.origin[k]) / res }
      : { to: (cell) => cell, from: (v) => v };
  if (isVoxelMap(info)) {
    const unit = frame ? " [m]" : "";
    return {
      horizontal: { ...along(1), name: `y${unit}` },
      vertical: { ...along(0), name: `x${unit}` },
    };
  }
  if (!frame) {
    return { horizontal: { ...along(0), name: "col" }, vertical: { ...along(0), name: "row" } };
  }
  const upward = {
    to: (row) => info.origin[1] + (info.height - row) * res,
    from: (y) => info.height - (y - info.origin[1]) / res,
  };
  return { horizontal: { ...along(0), name: "x [m]" }, vertical: { ...upward, name: "y [m]" } };
}

export function colours() {
  const style = getComputedStyle(document.documentElement);
  const read = (name) => style.getPropertyValue(name).trim();
  return {
    path: read("--path"),
    outline: read("--outline"),
    obstacle: read("--obstacle"),
    start: read("--start"),
    goal: read("--goal"),
    brush: read("--brush"),
  };
}

function formatTick(value, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step)));
  return value.toFixed(digits);
}

export class MapView {
  constructor(canvas, { onPick, onHover, onFrame, onStroke }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onPick = onPick;
    this.onHover = onHover;
    this.onFrame = onFrame;
    this.onStroke = onStroke;
    this.colours = colours();
    this.info = null;
    this.bitmap = null;
    this.tree = null;
    this.path = null;
    this.pathCells = 0;
    this.z = null;
    this.ends = { start: null, goal: null };
    this.label = null;
    this.scale = 1;
    this.offsetX = 0;
    this.offsetY = 0;
    this.frameRequested = false;
    this.drag = null;
    this.tool = "pan";
    this.brush = 1;
    this.painted = [];
    this.stroking = false;
    this.hovered = null;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.listen();
  }

  // ------------------------------------------------------------------ state

  // A new map: nothing is drawn until its picture is here (setPicture).
  setMap(info) {
    this.info = info;
    this.bitmap = null;
    this.fit();
  }

  // The map's picture: on a voxel map the slice at height z.
  setPicture(bitmap, z = null) {
    this.bitmap = bitmap;
    this.z = z;
    this.requestRender();
  }

  // The tree layer, the path's blocks and the label onFrame reports once both are drawn.
  show(tree, path, label) {
    this.tree = tree;
    if (path !== this.path && path && isVoxelMap(this.info)) {
      this.pathCells = projectedCells(path, this.info);
    }
    this.path = path;
    this.label = label;
    this.requestRender();
  }

  setEnds(start, goal) {
    this.ends = { start, goal };
    this.requestRender();
  }

  // What a drag does ("pan" or "paint") and the brush's side in cells.
  setTool(tool, brush) {
    this.tool = tool;
    this.brush = brush;
    this.canvas.dataset.tool = tool;
    this.requestRender();
  }

  // Painted squares the picture does not show yet: [{top, left, height, width, value}].
  setPainted(squares) {
    this.painted = squares;
    this.requestRender();
  }

  region() {
    const width = this.canvas.clientWidth;
    const height = this.canvas.clientHeight;
    return {
      left: MARGIN.left,
      top: MARGIN.top,
      right: width - MARGIN.right,
      bottom: height - MARGIN.bottom,
    };
  }

  fit() {
    if (!this.info) return;
    const box = this.region();
    const width = Math.max(box.right - box.left, 1);
    const height = Math.max(box.bottom - box.top, 1);
    this.fitScale = Math.min(width / this.info.width, height / this.info.height);
    this.scale = this.fitScale;
    this.offsetX = box.left + (width - this.info.width * this.scale) / 2;
    this.offsetY = box.top + (height - this.info.height * this.scale) / 2;
    this.requestRender();
  }

  resize() {
    const ratio = window.devicePixelRatio || 1;
    this.canvas.width = Math.round(this.canvas.clientWidth * ratio);
    this.canvas.height = Math.round(this.canvas.clientHeight * ratio);
    this.fit();
    this.requestRender();
  }

  // The cell under a point of the canvas (CSS pixels), or null outside the map.
  cellAt(x, y) {
    if (!this.info) return null;
    const col = Math.floor((x - this.offsetX) / this.scale);
    const row = Math.floor((y - this.offsetY) / this.scale);
    if (row < 0 || col < 0 || row >= this.info.height || col >= this.info.width) return null;
    return [row, col];
  }

  // ----------------------------------------------------------------- input

  listen() {
    const canvas = this.canvas;
    const local = (event) => {
      const rect = canvas.getBoundingClientRect();
      return [event.clientX - rect.left, event.clientY - rect.top];
    };
    canvas.addEventListener("pointerdown", (event) => {
      const [x, y] = local(event);
      canvas.setPointerCapture(event.pointerId);
      if (this.tool === "paint") {
        this.stroking = true;
        this.onStroke("down", this.cellAt(x, y));
        return;
      }
      this.drag = { x, y, offsetX: this.offsetX, offsetY: this.offsetY, moved: false };
    });
    canvas.addEventListener("pointermove", (event) => {
      const [x, y] = local(event);
      const cell = this.cellAt(x, y);
      if (this.tool === "paint") {
        this.hovered = cell;
        this.requestRender();
      }
      if (this.stroking) this.onStroke("move", cell);
      if (this.drag) {
        const dx = x - this.drag.x;
        const dy = y - this.drag.y;
        if (Math.hypot(dx, dy) > CLICK_SLOP_PX) this.drag.moved = true;
        if (this.drag.moved) {
          this.offsetX = this.drag.offsetX + dx;
          this.offsetY = this.drag.offsetY + dy;
          this.requestRender();
        }
      }
      this.onHover(cell);
    });
    const strokeEnds = (event) => {
      if (!this.stroking) return false;
      this.stroking = false;
      this.onStroke("up", event.type === "pointerup" ? this.cellAt(...local(event)) : null);
      return true;
    };
    canvas.addEventListener("pointercancel", strokeEnds);
    canvas.addEventListener("pointerup", (event) => {
      if (strokeEnds(event)) return;
      const drag = this.drag;
      this.drag = null;
      if (drag && !drag.moved) {
        const cell = this.cellAt(...local(event));
        if (cell) this.onPick(cell);
      }
    });
    canvas.addEventListener("pointerleave", () => {
      this.hovered = null;
      this.requestRender();
      this.onHover(null);
    });
    canvas.addEventListener(
      "wheel",
      (event) => {
        if (!this.info) return;
        event.preventDefault();
        const [x, y] = local(event);
        const wanted = this.scale * Math.exp(-event.deltaY * 0.0015);
        const scale = Math.min(
          Math.max(wanted, this.fitScale * MIN_ZOOM_OF_FIT),
          Math.max(MAX_PX_PER_CELL, this.fitScale),
        );
        this.offsetX = x - ((x - this.offsetX) * scale) / this.scale;
        this.offsetY = y - ((y - this.offsetY) * scale) / this.scale;
        this.scale = scale;
        this.requestRender();
      },
      { passive: false },
    );
  }

  // ---------------------------------------------------------------- frames

  requestRender() {
    if (this.frameRequested) return;
    this.frameRequested = true;
    requestAnimationFrame(() => {
      this.frameRequested = false;
      this.render();
    });
  }

  render() {
    const began = performance.now();
    const ctx = this.ctx;
    const ratio = this.canvas.width / Math.max(this.canvas.clientWidth, 1);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    this.canvas.dataset.scale = String(this.scale);
    this.canvas.dataset.offsetX = String(this.offsetX);
    this.canvas.dataset.offsetY = String(this.offsetY);
    const drawn = { z: "", leaves: "0", pathCells: "", sliceBlocks: "" };
    if (!this.info || !this.bitmap) {
      Object.assign(this.canvas.dataset, drawn);
      return;
    }
    const box = this.region();
    ctx.save();
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.beginPath();
    ctx.rect(box.left, box.top, box.right - box.left, box.bottom - box.top);
    ctx.clip();
    ctx.fillStyle = "#e4e4e4";
    ctx.fillRect(box.left, box.top, box.right - box.left, box.bottom - box.top);
    // From here on, units are cells.
    const s = this.scale;
    ctx.setTransform(ratio * s, 0, 0, ratio * s, ratio * this.offsetX, ratio * this.offsetY);
    // Shrunk, a picture needs smoothing; enlarged, cells must stay sharp squares.
    ctx.imageSmoothingEnabled = s < 1;
    ctx.drawImage(this.bitmap, 0, 0);
    this.drawPainted(ctx);
    const visible = {
      top: (box.top - this.offsetY) / s,
      bottom: (box.bottom - this.offsetY) / s,
      left: (box.left - this.offsetX) / s,
      right: (box.right - this.offsetX) / s,
      pxPerCell: s,
    };
    // A voxel map's leaves are drawn on the picture of their slice only.
    const tree = this.tree?.z === this.z ? this.tree : null;
    if (tree) {
      tree.drawObstacles(ctx);
      tree.drawOutlines(ctx, visible, this.colours.outline);
      drawn.leaves = String(tree.tree.vertices);
    }
    if (this.z !== null) {
      drawn.z = String(this.z);
      if (this.path) {
        const crossing = drawVoxelPath(ctx, this.path, this.info, this.z, s, PATH_WIDTH_PX);
        drawn.pathCells = String(this.pathCells);
        drawn.sliceBlocks = String(crossing);
      }
    } else if (this.path) {
      this.drawPath(ctx, s);
    }
    if (this.tool === "paint" && this.hovered) this.drawBrush(ctx, s);
    ctx.restore();
    ctx.save();
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    this.drawEnds(ctx);
    this.drawAxes(ctx, box);
    ctx.restore();
    Object.assign(this.canvas.dataset, drawn);
    this.onFrame(tree === this.tree ? this.label : null, performance.now() - began);
  }

  // A block's part inside the map: blocks over the padding are clipped to it.
  clipped(block) {
    const bottom = Math.min(block.row + block.size, this.info.height);
    const right = Math.min(block.col + block.size, this.info.width);
    return { top: block.row, left: block.col, bottom, right };
  }

  // As the picture will show them: p = 1 black, p = 0 white.
  drawPainted(ctx) {
    for (const square of this.painted) {
      ctx.fillStyle = square.value === 1 ? "black" : "white";
      ctx.fillRect(square.left, square.top, square.width, square.height);
    }
  }

  drawBrush(ctx, s) {
    const square = brushSquare(this.hovered, this.brush, this.info.height, this.info.width);
    if (!square) return;
    ctx.lineWidth = 2 / s;
    ctx.strokeStyle = this.colours.brush;
    ctx.strokeRect(square.left, square.top, square.width, square.height);
  }

  drawPath(ctx, s) {
    const blocks = this.path;
    ctx.fillStyle = this.colours.path;
    ctx.globalAlpha = 0.18;
    for (const block of blocks) {
      // Single cells are covered by the line itself; shade only coarse blocks.
      if (block.size === 1) continue;
      const b = this.clipped(block);
      ctx.fillRect(b.left, b.top, b.right - b.left, b.bottom - b.top);
    }
    ctx.globalAlpha = 1;
    ctx.strokeStyle = this.colours.path;
    ctx.lineWidth = PATH_WIDTH_PX / s;
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    ctx.beginPath();
    blocks.forEach((block, i) => {
      const b = this.clipped(block);
      const x = (b.left + b.right) / 2;
      const y = (b.top + b.bottom) / 2;
      if (i === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    });
    ctx.stroke();
  }

  drawEnds(ctx) {
    for (const [name, cell] of Object.entries(this.ends)) {
      if (!cell) continue;
      const x = this.offsetX + (cell[1] + 0.5) * this.scale;
      const y = this.offsetY + (cell[0] + 0.5) * this.scale;
      // On a voxel map an end off the slice is drawn faded.
      ctx.globalAlpha = this.z !== null && cell[2] !== this.z ? OFF_SLICE_ALPHA : 1;
      ctx.beginPath();
      ctx.arc(x, y, MARKER_RADIUS_PX, 0, 2 * Math.PI);
      ctx.fillStyle = this.colours[name];
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = "white";
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
  }

  // Ticks in metres on maps with a world frame, else in cells (axesOf), about
  // TICK_SPACING_PX apart along the map's part in view.
  drawAxes(ctx, box) {
    const info = this.info;
    const { horizontal, vertical } = axesOf(info);
    const [toX, fromX, toY, fromY] = [horizontal.to, horizontal.from, vertical.to, vertical.from];
    const col0 = Math.max(0, (box.left - this.offsetX) / this.scale);
    const col1 = Math.min(info.width, (box.right - this.offsetX) / this.scale);
    const row0 = Math.max(0, (box.top - this.offsetY) / this.scale);
    const row1 = Math.min(info.height, (box.bottom - this.offsetY) / this.scale);
    ctx.fillStyle = "#1b1b1b";
    ctx.strokeStyle = "#1b1b1b";
    ctx.lineWidth = 1;
    ctx.font = "11px system-ui, sans-serif";
    ctx.beginPath();
    ctx.moveTo(box.left, box.bottom + 0.5);
    ctx.lineTo(box.right, box.bottom + 0.5);
    ctx.moveTo(box.left - 0.5, box.top);
    ctx.lineTo(box.left - 0.5, box.bottom);
    ctx.stroke();
    if (col1 > col0) {
      const [lo, hi] = [toX(col0), toX(col1)];
      const step = niceStep(hi - lo, ((col1 - col0) * this.scale) / TICK_SPACING_PX);
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      ctx.beginPath();
      for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
        const px = this.offsetX + fromX(v) * this.scale;
        ctx.moveTo(px, box.bottom);
        ctx.lineTo(px, box.bottom + 5);
        ctx.fillText(formatTick(v, step), px, box.bottom + 7);
      }
      ctx.stroke();
    }
    if (row1 > row0) {
      const ends = [toY(row0), toY(row1)];
      const [lo, hi] = [Math.min(...ends), Math.max(...ends)];
      const step = niceStep(hi - lo, ((row1 - row0) * this.scale) / TICK_SPACING_PX);
      ctx.textAlign = "right";
      ctx.textBaseline = "middle";
      ctx.beginPath();
      for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
        const py = this.offsetY + fromY(v) * this.scale;
        ctx.moveTo(box.left - 5, py);
        ctx.lineTo(box.left, py);
        ctx.fillText(formatTick(v, step), box.left - 7, py);
      }
      ctx.stroke();
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "bottom";
    ctx.fillText(horizontal.name, box.right, this.canvas.clientHeight - 2);
    ctx.save();
    ctx.translate(12, box.top);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.fillText(vertical.name, 0, 0);
    ctx.restore();
  }
}
