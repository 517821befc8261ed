// Painting the map: a drag paints cells occupied (p = 1) or erases them (p = 0) with a
// square brush, and the cells go to the service as PATCH /maps/{id} requests.
//
// The cells a drag paints are gathered, and every FLUSH_MS while it goes on (and at its
// end) they go out as one patch: their bounding rectangle, the cells not painted sent as
// null (kept as they are), so any stroke is one version per flush. One PATCH is in
// flight at a time, in the order painted, so a later stroke over a cell wins. Until the map's picture of a patch's version is here,
// the view draws the painted squares itself (`overlay`).

export const FLUSH_MS = 100;

// The square a brush of `size` cells paints around `cell` (the cell at its centre, or just
// above-left of it for an even size), clipped to the map; null when nothing of it is inside.
export function brushSquare([row, col], size, height, width) {
  const top = Math.max(row - Math.floor((size - 1) / 2), 0);
  const left = Math.max(col - Math.floor((size - 1) / 2), 0);
  const bottom = Math.min(row - Math.floor((size - 1) / 2) + size, height);
  const right = Math.min(col - Math.floor((size - 1) / 2) + size, width);
  if (bottom <= top || right <= left) return null;
  return { top, left, height: bottom - top, width: right - left };
}

// The cells of a straight line from one cell to another, both ends included.
function line([r0, c0], [r1, c1]) {
  const steps = Math.max(Math.abs(r1 - r0), Math.abs(c1 - c0));
  const cells = [];
  for (let i = 0; i <= steps; i += 1) {
    const t = steps === 0 ? 0 : i / steps;
    cells.push([Math.round(r0 + (r1 - r0) * t), Math.round(c0 + (c1 - c0) * t)]);
  }
  return cells;
}

// The patch of a batch of cells (keys row * width + col): their bounding rectangle
// {top, left, height, width} and its rows of flags, true for a cell of the batch (sent
// with the brush's value) and false for one the patch keeps (sent as null).
export function patchOf(cells, width) {
  let top = Infinity;
  let left = Infinity;
  let bottom = -Infinity;
  let right = -Infinity;
  for (const key of cells) {
    const row = Math.floor(key / width);
    const col = key - row * width;
    top = Math.min(top, row);
    bottom = Math.max(bottom, row);
    left = Math.min(left, col);
    right = Math.max(right, col);
  }
  const height = bottom - top + 1;
  const cols = right - left + 1;
  const rows = Array.from({ length: height }, () => new Array(cols).fill(false));
  for (const key of cells) {
    const row = Math.floor(key / width);
    rows[row - top][key - row * width - left] = true;
  }
  return { top, left, height, width: cols, rows };
}

// A drag's strokes, their batches of cells and the PATCH requests that store them.
//
// patch(patch, value) stores one patch (patchOf) and resolves to the map's new version (or
// rejects with a message); onChange() is called whenever `overlay` or `pending` change;
// onStored(version) when a batch is stored; onError(message) when a patch was refused.
export class Painter {
  constructor({ patch, onChange, onStored, onError }) {
    this.patch = patch;
    this.onChange = onChange;
    this.onStored = onStored;
    this.onError = onError;
    this.info = null;
    this.generation = 0;
    this.stroke = null;
    this.batch = null;
    this.timer = null;
    this.queue = [];
    this.open = new Set(); // batches sent (or queued) and not yet stored
    this.sending = false;
    // Squares painted and not yet in the picture: {top, left, height, width, value, batch}.
    this.overlay = [];
  }

  // Cells painted and not yet stored (0 once every patch is answered).
  get pending() {
    let cells = this.batch ? this.batch.cells.size : 0;
    for (const batch of this.open) cells += batch.count;
    return cells;
  }

  // A new map: whatever was painted on the last one and not sent yet is dropped.
  setMap(info) {
    this.info = info;
    this.generation += 1;
    this.stroke = null;
    this.batch = null;
    clearTimeout(this.timer);
    this.timer = null;
    this.queue = [];
    this.open = new Set();
    this.overlay = [];
    this.onChange();
  }

  // A drag begins on `cell` (or outside the map: null): value 1 paints, 0 erases.
  begin(cell, value, size) {
    if (!this.info) return;
    this.stroke = { value, size, last: null };
    this.extend(cell);
  }

  // The drag is on `cell` now: paint the line from where it was.
  extend(cell) {
    const stroke = this.stroke;
    if (!stroke || !cell) return;
    if (this.batch && this.batch.value !== stroke.value) this.flush();
    if (!this.batch) {
      this.batch = { value: stroke.value, cells: new Set(), count: 0, version: null };
    }
    const { height, width } = this.info;
    for (const at of line(stroke.last ?? cell, cell)) {
      const square = brushSquare(at, stroke.size, height, width);
      if (!square) continue;
      this.overlay.push({ ...square, value: stroke.value, batch: this.batch });
      for (let r = square.top; r < square.top + square.height; r += 1) {
        for (let c = square.left; c < square.left + square.width; c += 1) {
          this.batch.cells.add(r * width + c);
        }
      }
    }
    stroke.last = cell;
    if (this.timer === null) this.timer = setTimeout(() => this.flush(), FLUSH_MS);
    this.onChange();
  }

  end(cell) {
    if (!this.stroke) return;
    this.extend(cell);
    this.stroke = null;
    this.flush();
  }

  // The batch so far goes out as one patch; the next cells start a new one.
  flush() {
    clearTimeout(this.timer);
    this.timer = null;
    const batch = this.batch;
    this.batch = null;
    if (!batch || batch.cells.size === 0) return;
    batch.count = batch.cells.size;
    this.open.add(batch);
    const patch = patchOf(batch.cells, this.info.width);
    this.queue.push({ patch, batch, generation: this.generation });
    this.pump();
  }

  async pump() {
    if (this.sending) return;
    this.sending = true;
    try {
      while (this.queue.length) {
        const job = this.queue.shift();
        const { batch } = job;
        let version = null;
        let refused = null;
        try {
          version = await this.patch(job.patch, batch.value);
        } catch (error) {
          refused = error.message;
        }
        if (job.generation !== this.generation) continue;
        if (refused !== null) {
          // The batch is dropped: its squares are not drawn any more.
          this.open.delete(batch);
          this.overlay = this.overlay.filter((square) => square.batch !== batch);
          this.onError(refused);
          this.onChange();
          continue;
        }
        batch.version = version;
        this.open.delete(batch);
        this.onStored(batch.version);
        this.onChange();
      }
    } finally {
      this.sending = false;
    }
  }

  // The map's picture at `version` (or later) is drawn: squares stored by then are in it.
  pictureAt(version) {
    const before = this.overlay.length;
    this.overlay = this.overlay.filter(
      ({ batch }) => batch.version === null || batch.version > version,
    );
    if (this.overlay.length !== before) this.onChange();
  }
}
