// Voxel maps (a MapInfo with a depth): X x Y x Z voxels, drawn one slice at a time.
//
// The slice at height z is the picture image.png?z=K, whose row r, col c is voxel (r, c, K):
// in a frame, x is the row and y the column. A path's blocks are octree cubes {voxel: [x, y,
// z], size}; their projection onto the x-y plane is drawn across all heights, coloured by
// height, and the blocks that cross the slice are emphasised.

// Viridis, from z = 0 (dark) to the top slice (light).
const HEIGHT_STOPS = [
  [68, 1, 84],
  [59, 82, 139],
  [33, 145, 140],
  [94, 201, 98],
  [253, 231, 37],
];
const SLICE_OUTLINE = "#1b1b1b";
const MIN_OUTLINE_PX = 4;

export function isVoxelMap(info) {
  return info.depth != null;
}

function rgb([r, g, b]) {
  return `rgb(${r}, ${g}, ${b})`;
}

// The colour of height z (a voxel's, or a block's middle) on a map `depth` voxels high.
export function heightColour(z, depth) {
  const t = depth > 1 ? Math.min(Math.max(z / (depth - 1), 0), 1) : 0;
  const at = t * (HEIGHT_STOPS.length - 1);
  const k = Math.min(Math.floor(at), HEIGHT_STOPS.length - 2);
  const [low, high] = [HEIGHT_STOPS[k], HEIGHT_STOPS[k + 1]];
  return rgb(low.map((v, i) => Math.round(v + (high[i] - v) * (at - k))));
}

// The colour scale as a CSS gradient, for the legend.
export function heightGradient() {
  const last = HEIGHT_STOPS.length - 1;
  const stops = HEIGHT_STOPS.map((stop, k) => `${rgb(stop)} ${(100 * k) / last}%`);
  return `linear-gradient(to right, ${stops.join(", ")})`;
}

// A voxel's centre in metres: origin + (voxel + 0.5) x resolution on each axis.
export function voxelCentre(info, voxel) {
  return voxel.map((v, k) => info.origin[k] + (v + 0.5) * info.resolution);
}

// The voxel holding a point in metres (a voxel owns its lower faces).
export function voxelOf(info, point) {
  return point.map((v, k) => Math.floor((v - info.origin[k]) / info.resolution));
}

// A path block's square in the slices' pictures, clipped to the map, and its heights.
function footprint({ voxel: [x, y, z], size }, info) {
  return {
    top: x,
    left: y,
    bottom: Math.min(x + size, info.height),
    right: Math.min(y + size, info.width),
    low: z,
    high: Math.min(z + size, info.depth) - 1,
  };
}

// How many x-y cells a path's blocks cover, at any height.
export function projectedCells(blocks, info) {
  const cells = new Set();
  for (const block of blocks) {
    const b = footprint(block, info);
    for (let row = b.top; row < b.bottom; row += 1) {
      for (let col = b.left; col < b.right; col += 1) cells.add(row * info.width + col);
    }
  }
  return cells.size;
}

// Draws a path's projection in cell units (pxPerCell on screen): its coarse blocks shaded,
// a line through the blocks' centres shading from each block's height to the next's, and
// the blocks crossing height `slice` filled and outlined. Returns how many cross it.
export function drawVoxelPath(ctx, blocks, info, slice, pxPerCell, lineWidthPx) {
  const feet = blocks.map((block) => footprint(block, info));
  const colour = (b) => heightColour((b.low + b.high) / 2, info.depth);
  const crosses = (b) => b.low <= slice && slice <= b.high;
  for (const b of feet) {
    // Single voxels off the slice are covered by the line itself.
    if (!crosses(b) && b.bottom - b.top === 1) continue;
    ctx.globalAlpha = crosses(b) ? 0.35 : 0.12;
    ctx.fillStyle = colour(b);
    ctx.fillRect(b.left, b.top, b.right - b.left, b.bottom - b.top);
  }
  ctx.globalAlpha = 1;
  const centres = feet.map((b) => [(b.left + b.right) / 2, (b.top + b.bottom) / 2]);
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  // A light casing keeps the line apart from the grey picture under it.
  ctx.strokeStyle = "white";
  ctx.lineWidth = (lineWidthPx + 2) / pxPerCell;
  ctx.beginPath();
  centres.forEach(([x, y], i) => (i === 0 ? ctx.moveTo(x, y) : ctx.lineTo(x, y)));
  ctx.stroke();
  ctx.lineWidth = lineWidthPx / pxPerCell;
  for (let i = 1; i < centres.length; i += 1) {
    const [[x0, y0], [x1, y1]] = [centres[i - 1], centres[i]];
    const shade = ctx.createLinearGradient(x0, y0, x1, y1);
    shade.addColorStop(0, colour(feet[i - 1]));
    shade.addColorStop(1, colour(feet[i]));
    ctx.strokeStyle = shade;
    ctx.beginPath();
    ctx.moveTo(x0, y0);
    ctx.lineTo(x1, y1);
    ctx.stroke();
  }
  const here = feet.filter(crosses);
  ctx.strokeStyle = SLICE_OUTLINE;
  ctx.lineWidth = 1 / pxPerCell;
  for (const b of here) {
    if ((b.right - b.left) * pxPerCell < MIN_OUTLINE_PX) continue;
    ctx.strokeRect(b.left, b.top, b.right - b.left, b.bottom - b.top);
  }
  return here.length;
}
