// The live plot: each refinement's cost (log scale, left) and compression (log scale, right,
// with the vertices it means) against the milliseconds since the stream began.
//
// Each map version the stream plans on is a series of its own (costs fall within a
// version and may rise across one: a new wall): earlier versions are drawn faded, and a
// dashed line with the version's number marks where a new one begins.

import { niceStep } from "./ticks.js";

const MARGIN = { left: 72, right: 104, top: 22, bottom: 30 };
const COST = "rgb(230, 0, 126)";
const COMPRESSION = "rgb(20, 90, 255)";

function decades(lo, hi) {
  const a = Math.floor(Math.log10(lo));
  const b = Math.max(Math.ceil(Math.log10(hi)), a + 1);
  return [a, b];
}

function compact(value) {
  if (value >= 1e6) return `${(value / 1e6).toPrecision(3)}M`;
  if (value >= 1e3) return `${(value / 1e3).toPrecision(3)}k`;
  return String(Math.round(value));
}

export class CostPlot {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.points = [];
    this.starts = [];
    this.selected = -1;
    this.cells = 1;
    new ResizeObserver(() => this.resize()).observe(canvas);
  }

  reset(cells) {
    this.points = [];
    this.starts = [];
    this.selected = -1;
    this.cells = cells;
    this.draw();
  }

  // The refinements added from now on are on map version `version`.
  newVersion(version) {
    this.starts.push({ index: this.points.length, version });
    this.selected = -1;
    this.draw();
  }

  add(refinement) {
    this.points.push({
      t: refinement.elapsed_ms,
      cost: refinement.cost,
      compression: refinement.compression,
    });
    this.draw();
  }

  // index: of a refinement of the current version.
  select(index) {
    this.selected = (this.starts.at(-1)?.index ?? 0) + index;
    this.draw();
  }

  resize() {
    const ratio = window.devicePixelRatio || 1;
    this.canvas.width = Math.round(this.canvas.clientWidth * ratio);
    this.canvas.height = Math.round(this.canvas.clientHeight * ratio);
    this.draw();
  }

  draw() {
    const ctx = this.ctx;
    const ratio = this.canvas.width / Math.max(this.canvas.clientWidth, 1);
    const width = this.canvas.clientWidth;
    const height = this.canvas.clientHeight;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, width, height);
    const box = {
      left: MARGIN.left,
      right: width - MARGIN.right,
      top: MARGIN.top,
      bottom: height - MARGIN.bottom,
    };
    if (box.right <= box.left || box.bottom <= box.top) return;
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#1b1b1b";
    ctx.strokeStyle = "#1b1b1b";
    ctx.lineWidth = 1;
    const [plotWidth, plotHeight] = [box.right - box.left, box.bottom - box.top];
    ctx.strokeRect(box.left - 0.5, box.top - 0.5, plotWidth + 1, plotHeight + 1);
    ctx.textBaseline = "top";
    ctx.textAlign = "left";
    ctx.fillStyle = COST;
    ctx.fillText("cost J (log)", box.left, 4);
    ctx.fillStyle = COMPRESSION;
    ctx.textAlign = "right";
    ctx.fillText("compression (vertices), log", box.right, 4);
    ctx.fillStyle = "#1b1b1b";
    ctx.textAlign = "center";
    ctx.fillText("elapsed_ms", (box.left + box.right) / 2, box.bottom + 16);
    const points = this.points;
    if (!points.length) return;

    const tMax = Math.max(1, ...points.map((p) => p.t)) * 1.05;
    const x = (t) => box.left + (t / tMax) * (box.right - box.left);
    const [c0, c1] = decades(
      Math.min(...points.map((p) => p.cost)),
      Math.max(...points.map((p) => p.cost)),
    );
    const yCost = (v) =>
      box.bottom - ((Math.log10(v) - c0) / (c1 - c0)) * (box.bottom - box.top);
    // Compression is at most 1 (T_W): the right axis ends at 10^0.
    const k0 = Math.min(Math.floor(Math.log10(Math.min(...points.map((p) => p.compression)))), -1);
    const k1 = 0;
    const yComp = (v) =>
      box.bottom - ((Math.log10(v) - k0) / (k1 - k0)) * (box.bottom - box.top);

    ctx.textBaseline = "middle";
    ctx.textAlign = "right";
    const every = Math.ceil((c1 - c0) / 6);
    for (let d = c0; d <= c1; d += every) {
      const y = yCost(10 ** d);
      ctx.fillText(`1e${d}`, box.left - 6, y);
      ctx.fillRect(box.left - 4, y, 4, 1);
    }
    ctx.textAlign = "left";
    for (let d = k0; d <= k1; d += 1) {
      const y = yComp(10 ** d);
      ctx.fillText(`${10 ** (d + 2)}% (${compact(10 ** d * this.cells)})`, box.right + 6, y);
      ctx.fillRect(box.right, y, 4, 1);
    }
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    const tStep = niceStep(tMax, 6);
    for (let t = 0; t <= tMax; t += tStep) {
      ctx.fillText(String(Math.round(t)), x(t), box.bottom + 3);
    }

    // The versions' series: [first, end) ranges of points, the last one the current.
    const bounds = [0, ...this.starts.map((s) => s.index), points.length];
    for (let k = 0; k + 1 < bounds.length; k += 1) {
      const part = points.slice(bounds[k], bounds[k + 1]);
      if (!part.length) continue;
      ctx.globalAlpha = k + 2 < bounds.length ? 0.35 : 1;
      this.series(part, x, (p) => yComp(p.compression), COMPRESSION, [4, 3]);
      this.series(part, x, (p) => yCost(p.cost), COST, []);
    }
    ctx.globalAlpha = 1;
    ctx.strokeStyle = "#777";
    ctx.fillStyle = "#555";
    ctx.lineWidth = 1;
    ctx.setLineDash([2, 3]);
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    // A drag makes many versions: from the newest back, a label only where there is room.
    let labelledFrom = Infinity;
    for (const { index, version } of [...this.starts].reverse()) {
      if (index >= points.length || index === 0) continue;
      const at = Math.round(x(points[index].t)) - 0.5;
      ctx.beginPath();
      ctx.moveTo(at, box.top);
      ctx.lineTo(at, box.bottom);
      ctx.stroke();
      const label = `map v${version}`;
      if (at + 3 + ctx.measureText(label).width + 6 <= labelledFrom) {
        ctx.fillText(label, at + 3, box.top + 2);
        labelledFrom = at;
      }
    }
    ctx.setLineDash([]);
    if (this.selected >= 0 && this.selected < points.length) {
      const p = points[this.selected];
      ctx.strokeStyle = "#1b1b1b";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(x(p.t), yCost(p.cost), 6, 0, 2 * Math.PI);
      ctx.stroke();
    }
  }

  // A value holds from its refinement until the next: drawn as steps, with a dot per refinement.
  series(points, x, y, colour, dash) {
    const ctx = this.ctx;
    ctx.strokeStyle = colour;
    ctx.fillStyle = colour;
    ctx.lineWidth = 1.5;
    ctx.setLineDash(dash);
    ctx.beginPath();
    points.forEach((p, i) => {
      if (i === 0) ctx.moveTo(x(p.t), y(p));
      else {
        ctx.lineTo(x(p.t), y(points[i - 1]));
        ctx.lineTo(x(p.t), y(p));
      }
    });
    ctx.stroke();
    ctx.setLineDash([]);
    for (const p of points) {
      ctx.beginPath();
      ctx.arc(x(p.t), y(p), 3, 0, 2 * Math.PI);
      ctx.fill();
    }
  }
}
