// The live viewer: pick or upload a map, set start and goal, stream refinements and watch
// them; paint obstacles on the map while the stream runs and watch the path re-route.
//
// The stream follows the map (follow=true): after the optimum on a version it stays open,
// and each new version of the map (a patch, from this page's painting or anyone's) brings
// `event: map`, then the refinements on that version, from seq 1 and a complete tree.
// The page then shows the new version's picture and drops the refinements of the old
// one: the replay, the panel and data-refinements are of the current version, and the
// cost plot starts a new series.
//
// State readable from outside lives on #viewer:
// - data-state: idle (no stream), streaming (refinements coming), settled (the stream is
//   done with the map's current version: its optimum, or no feasible path, and waits for
//   the next version; a new one makes it streaming again), done (the stream ended: its
//   deadline, or the service stopping), error;
// - data-refinements: refinements received on the current version;
// - data-cost: the last refinement's cost, as its event sent it;
// - data-map: the map's id;
// - data-version: the map version the refinements shown are on (the map's version as
//   listed until a stream sends one);
// - data-drawn-seq: the seq, on data-version, of the refinement whose path and tree the
//   canvas shows (0: none yet);
// - data-paint-pending: cells painted or erased that the service has not yet stored (0
//   once every PATCH is answered).
// The canvas says what its last frame drew on a voxel map (view.js: data-z, data-leaves...).
//
// A voxel map (its MapInfo has a depth) is shown one slice at a time, at the height the
// slider chooses: that slice's picture (image.png?z=K) and the leaves of the shown tree
// crossing it. Points are voxels x,y,z (or metres x,y,z); a click sets x, y at the slider's
// z. Moving the slider draws the refinements already here again, at the new height.
// Voxel maps take no patches: the map is not edited there.

import { leavesOf, StreamTree } from "./leaves.js";
import { Painter } from "./paint.js";
import { CostPlot } from "./plot.js";
import { TreeLoader } from "./tree.js";
import { hasFrame, MapView } from "./view.js";
import { heightGradient, isVoxelMap, voxelCentre, voxelOf } from "./voxels.js";

const $ = (id) => document.getElementById(id);
const root = $("viewer");

const viewer = {
  info: null,
  maps: [],
  start: null,
  goal: null,
  source: null,
  refinements: [],
  rawCosts: [],
  shown: -1,
  following: true,
  streamTree: null,
  trees: null,
  loading: false,
  drawnSeqs: new Set(),
  firstDrawPending: false,
  version: null,
  // The last refinement's event data: a version that keeps its optimum shows it again.
  lastRefinement: null,
  // The map's picture: the newest version wanted, the one last fetched (the picture is of
  // that version or a later one), and whether a fetch is on its way.
  picture: { wanted: 0, asked: 0, loading: false },
  // On a voxel map: the slider's height, and the slice whose picture is drawn (null before
  // the first) with whether a fetch is on its way. z is null on a grid.
  z: null,
  slice: { drawn: null, loading: false },
};

const view = new MapView($("map-canvas"), {
  onPick: pick,
  onHover: hover,
  onFrame: framed,
  onStroke: stroke,
});
const plot = new CostPlot($("plot"));
const painter = new Painter({
  patch: patchCells,
  onChange: painted,
  onStored: loadPicture,
  onError: (message) => {
    $("paint-error").textContent = `the patch was refused: ${message}`;
  },
});

// ------------------------------------------------------------------- helpers

function setState(state, message) {
  root.dataset.state = state;
  $("message").textContent = message;
  const streaming = state === "streaming";
  $("stop").disabled = !streaming && state !== "settled";
  $("plan").disabled = streaming;
}

async function problemDetail(response) {
  try {
    const problem = await response.json();
    return problem.detail ?? `${response.status} ${response.statusText}`;
  } catch {
    return `${response.status} ${response.statusText}`;
  }
}

function cellCentre(info, [row, col]) {
  return [
    info.origin[0] + (col + 0.5) * info.resolution,
    info.origin[1] + (info.height - row - 0.5) * info.resolution,
  ];
}

// The cell holding a point in metres; a cell owns its left and bottom edges.
function cellOf(info, [x, y]) {
  const col = Math.floor((x - info.origin[0]) / info.resolution);
  const row = info.height - 1 - Math.floor((y - info.origin[1]) / info.resolution);
  return [row, col];
}

function formatMetres(value) {
  return String(Math.round(value * 1000) / 1000);
}

// A point's numbers (two on a grid, three on a voxel map), or null.
function parsePoint(text, count) {
  const parts = text.split(",").map((part) => part.trim());
  if (
    parts.length !== count ||
    parts.some((part) => part === "" || !Number.isFinite(Number(part)))
  ) {
    return null;
  }
  return parts.map(Number);
}

function units() {
  return $("units").value;
}

// How a point is typed on the map, by the units selector.
function pointForm() {
  if (viewer.info && isVoxelMap(viewer.info)) return units() === "xy" ? "x,y,z (m)" : "x,y,z";
  return units() === "xy" ? "x,y (m)" : "row,col";
}

function showPointForm() {
  const voxels = viewer.info && isVoxelMap(viewer.info);
  $("units").options[0].text = voxels ? "voxels: x,y,z" : "cells: row,col";
  $("units").options[1].text = voxels ? "metres: x,y,z" : "metres: x,y";
  $("start").placeholder = pointForm();
  $("goal").placeholder = pointForm();
}

// All the map's cells: the plot's compression axis counts vertices of them.
function cellCount(info) {
  return info.height * info.width * (info.depth ?? 1);
}

// ---------------------------------------------------------------------- maps

function describe(info) {
  const voxels = isVoxelMap(info);
  const unit = voxels ? "voxel" : "cell";
  const frame = info.resolution === null ? "no world frame" : `${info.resolution} m/${unit}`;
  const size = voxels
    ? `${info.height}×${info.width}×${info.depth} voxels`
    : `${info.height}×${info.width}`;
  return `${info.name ?? info.id} · ${size} · ${info.source_format} · ${frame}`;
}

async function loadMaps(selected) {
  const response = await fetch("/maps");
  if (!response.ok) throw new Error(await problemDetail(response));
  viewer.maps = (await response.json()).maps;
  const select = $("map-select");
  select.replaceChildren(
    ...viewer.maps.map((info) => new Option(describe(info), info.id, false, info.id === selected)),
  );
}

async function selectMap(id) {
  stop("");
  const info = viewer.maps.find((map) => map.id === id);
  if (!info) throw new Error(`no map with id ${JSON.stringify(id)}`);
  performance.mark("map selected");
  viewer.info = info;
  root.dataset.map = id;
  $("map-select").value = id;
  const origin = isVoxelMap(info) ? info.origin : info.origin?.slice(0, 2);
  $("map-info").textContent = hasFrame(info)
    ? `origin (${origin.join(", ")}) m, ${info.levels} levels`
    : `${info.levels} levels; points in ${isVoxelMap(info) ? "voxels" : "cells"} only`;
  $("units").value = hasFrame(info) ? $("units").value : "cell";
  $("units").disabled = !hasFrame(info);
  showPointForm();
  showSlices(info);
  view.setMap(info);
  painter.setMap(info);
  $("paint-error").textContent = "";
  $("brush").value = defaultBrush(info);
  brushChanged();
  setEnd("start", null);
  setEnd("goal", null);
  resetStream();
  viewer.version = null;
  root.dataset.version = String(info.version);
  // The picture is of the map's version when it is fetched: this one's or a later one.
  viewer.picture = { wanted: info.version, asked: info.version, loading: false };
  if (isVoxelMap(info)) {
    viewer.firstDrawPending = true;
    await loadSlice();
    return;
  }
  const bitmap = await fetchPicture(`/maps/${encodeURIComponent(id)}/image.png`);
  if (viewer.info !== info) return;
  viewer.firstDrawPending = true;
  view.setPicture(bitmap);
}

// A map picture as a bitmap; a refused request throws its problem's detail.
async function fetchPicture(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(await problemDetail(response));
  return createImageBitmap(await response.blob());
}

// The picture of map version `version` or a later one, unless one is drawn or on its way.
// One fetch at a time: versions that come while it is on its way get one fetch after it,
// of the newest (a drag makes a version every tenth of a second).
async function loadPicture(version) {
  const info = viewer.info;
  const picture = viewer.picture;
  if (!info || version <= picture.wanted) return;
  picture.wanted = version;
  if (picture.loading) return;
  picture.loading = true;
  try {
    while (viewer.picture === picture && picture.asked < picture.wanted) {
      const asked = picture.wanted;
      picture.asked = asked;
      const bitmap = await fetchPicture(
        `/maps/${encodeURIComponent(info.id)}/image.png?v=${asked}`,
      );
      if (viewer.picture !== picture) {
        bitmap.close();
        return;
      }
      view.setPicture(bitmap);
      painter.pictureAt(asked);
    }
  } catch (error) {
    // The stream goes on; the next version's picture is asked for again.
    if (viewer.picture === picture) {
      $("message").textContent = `could not get the map's picture: ${error.message}`;
    }
  } finally {
    picture.loading = false;
  }
}

// The height slider, the legend and the editing controls for the map: a voxel map is shown
// from its lowest slice, and not edited.
function showSlices(info) {
  const voxels = isVoxelMap(info);
  viewer.z = voxels ? 0 : null;
  viewer.slice = { drawn: null, loading: false };
  $("slice").hidden = !voxels;
  $("edit").hidden = voxels;
  $("legend-path").hidden = voxels;
  $("legend-height").hidden = !voxels;
  $("legend-slice").hidden = !voxels;
  if (!voxels) return;
  $("slice-z").max = String(info.depth - 1);
  $("slice-z").value = "0";
  $("slice-value").textContent = "0";
  $("height-scale").style.background = heightGradient();
  $("height-top").textContent = String(info.depth - 1);
  document.querySelector('input[name="drag-does"][value="pan"]').checked = true;
}

// The slice at the slider's height, unless it is drawn or on its way. One fetch at a time:
// heights chosen while it is on its way get one fetch after it, of the last chosen.
async function loadSlice() {
  const info = viewer.info;
  const slice = viewer.slice;
  if (slice.loading) return;
  slice.loading = true;
  try {
    while (viewer.slice === slice && slice.drawn !== viewer.z) {
      const z = viewer.z;
      const bitmap = await fetchPicture(`/maps/${encodeURIComponent(info.id)}/image.png?z=${z}`);
      if (viewer.slice !== slice) {
        bitmap.close();
        return;
      }
      slice.drawn = z;
      view.setPicture(bitmap, z);
    }
  } catch (error) {
    // The slider's next move asks again.
    if (viewer.slice === slice) {
      $("message").textContent = `could not get the slice's picture: ${error.message}`;
    }
  } finally {
    slice.loading = false;
  }
}

// The slider moved: the slice's picture, and the refinement shown drawn again at z.
function sliceChosen(z) {
  viewer.z = z;
  $("slice-value").textContent = String(z);
  loadSlice();
  if (viewer.shown >= 0) show(viewer.shown);
}

async function upload(event) {
  event.preventDefault();
  const form = new FormData();
  const file = $("upload-file").files[0];
  const yaml = $("upload-yaml").files[0];
  const name = $("upload-name").value.trim();
  if (!file) return;
  form.append("file", file);
  // Empty inputs are left out: an empty yaml part would be read as an empty YAML file.
  if (yaml) form.append("yaml", yaml);
  if (name) form.append("name", name);
  $("upload-error").textContent = "";
  $("upload-button").disabled = true;
  try {
    const response = await fetch("/maps", { method: "POST", body: form });
    if (!response.ok) {
      $("upload-error").textContent = await problemDetail(response);
      return;
    }
    const info = await response.json();
    await loadMaps(info.id);
    await selectMap(info.id);
  } finally {
    $("upload-button").disabled = false;
  }
}

// -------------------------------------------------------------- start, goal

function pointText(cell) {
  if (units() !== "xy") return cell.join(",");
  const centre = isVoxelMap(viewer.info) ? voxelCentre : cellCentre;
  return centre(viewer.info, cell).map(formatMetres).join(",");
}

function setEnd(name, cell) {
  viewer[name] = cell;
  $(name).value = cell ? pointText(cell) : "";
  view.setEnds(viewer.start, viewer.goal);
}

// A click on cell (row, col): on a voxel map the voxel (x, y) = (row, col) at the slice.
function pick(cell) {
  const radio = document.querySelector('input[name="click-sets"]:checked');
  setEnd(radio.value, viewer.z === null ? cell : [...cell, viewer.z]);
  // Start, then goal, then start again: two clicks set both.
  document.querySelector(
    `input[name="click-sets"][value="${radio.value === "start" ? "goal" : "start"}"]`,
  ).checked = true;
}

// A typed point: row,col or x,y by the units selector (x,y,z on a voxel map); the marker
// follows a valid one (the service judges the text itself when the stream starts).
function typed(name) {
  const info = viewer.info;
  const voxels = Boolean(info) && isVoxelMap(info);
  const point = parsePoint($(name).value, voxels ? 3 : 2);
  let cell = null;
  if (point && info) {
    const inMetres = voxels ? voxelOf : cellOf;
    cell = units() === "xy" ? inMetres(info, point) : point;
    const shape = voxels ? [info.height, info.width, info.depth] : [info.height, info.width];
    const inside = cell.every((v, k) => v >= 0 && v < shape[k]);
    if (!inside || !cell.every(Number.isInteger)) cell = null;
  }
  viewer[name] = cell;
  view.setEnds(viewer.start, viewer.goal);
}

function hover(cell) {
  const info = viewer.info;
  if (!cell || !info) {
    $("hover").textContent = info ? "outside the map" : "";
    return;
  }
  if (isVoxelMap(info)) {
    const voxel = [...cell, viewer.z];
    let text = `x ${voxel[0]}, y ${voxel[1]}, z ${voxel[2]}`;
    if (hasFrame(info)) text += ` · (${voxelCentre(info, voxel).map(formatMetres).join(", ")}) m`;
    $("hover").textContent = text;
    return;
  }
  let text = `row ${cell[0]}, col ${cell[1]}`;
  if (hasFrame(info)) {
    const [x, y] = cellCentre(info, cell);
    text += ` · x ${formatMetres(x)} m, y ${formatMetres(y)} m`;
  }
  $("hover").textContent = text;
}

// ------------------------------------------------------------------ painting

const BRUSHES = [1, 2, 3, 4, 6, 8];

// About a 128th of the map's longer side, as one of the brush sizes offered.
function defaultBrush(info) {
  const wanted = Math.max(info.height, info.width) / 128;
  return String(BRUSHES.filter((size) => size <= Math.max(wanted, 1)).at(-1));
}

function dragDoes() {
  return document.querySelector('input[name="drag-does"]:checked').value;
}

function brushChanged() {
  const does = dragDoes();
  view.setTool(does === "pan" ? "pan" : "paint", Number($("brush").value));
  $("hover").textContent =
    does === "pan"
      ? "Drag to pan, wheel to zoom, click to set a point."
      : `Drag to ${does === "paint" ? "paint obstacles" : "erase"}, wheel to zoom.`;
}

function stroke(phase, cell) {
  if (phase === "down") {
    $("paint-error").textContent = "";
    painter.begin(cell, dragDoes() === "paint" ? 1 : 0, Number($("brush").value));
  } else if (phase === "move") {
    painter.extend(cell);
  } else {
    painter.end(cell);
  }
}

// One rectangle of cells, all `value`: the map's new version.
async function patchCells({ top, left, rows }, value) {
  const values = rows.map((row) => row.map((painted) => (painted ? value : null)));
  const response = await fetch(`/maps/${encodeURIComponent(viewer.info.id)}`, {
    method: "PATCH",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ top, left, values }),
  });
  if (!response.ok) throw new Error(await problemDetail(response));
  return (await response.json()).version;
}

function painted() {
  root.dataset.paintPending = String(painter.pending);
  view.setPainted(painter.overlay);
}

// ------------------------------------------------------------------ streams

function params() {
  return {
    epsilon: $("epsilon").value,
    lambda1: $("lambda1").value,
    lambda2: $("lambda2").value,
  };
}

// The refinements of one map version: a new version's start from none.
function resetRefinements() {
  viewer.refinements = [];
  viewer.rawCosts = [];
  viewer.shown = -1;
  viewer.following = true;
  viewer.streamTree = null;
  viewer.trees?.close();
  viewer.trees = null;
  viewer.loading = false;
  viewer.drawnSeqs = new Set();
  root.dataset.refinements = "0";
  root.dataset.cost = "";
  root.dataset.drawnSeq = "0";
  $("replay").max = "1";
  $("replay").value = "1";
  $("replay").disabled = true;
  $("replay-label").textContent = "";
  showPanel(null);
  if (viewer.info) {
    view.tree?.close();
    view.show(null, null, null);
  }
}

function resetStream() {
  resetRefinements();
  if (viewer.info) plot.reset(cellCount(viewer.info));
}

// The stream plans on map version `version` now: its refinements come from seq 1, the
// first with a complete tree, drawn by a fresh tree worker.
function newVersion(version) {
  resetRefinements();
  viewer.version = version;
  root.dataset.version = String(version);
  viewer.streamTree = new StreamTree(viewer.info);
  viewer.trees = new TreeLoader(viewer.info, view.colours.obstacle);
  plot.newVersion(version);
}

function mapChanged(event) {
  const changed = JSON.parse(event.data);
  newVersion(changed.version);
  const { top, left, height, width } = changed.region;
  const where = `${height}×${width} cells at row ${top}, col ${left}`;
  setState("streaming", `map version ${changed.version} (${where} changed): planning again…`);
  loadPicture(changed.version);
}

function streamQuery() {
  const query = new URLSearchParams();
  for (const name of ["start", "goal"]) {
    const text = $(name).value.trim();
    if (!text) throw new Error(`set the ${name}: click the map or type ${pointForm()}`);
    query.set(units() === "xy" ? `${name}_xy` : name, text.replace(/\s+/g, ""));
  }
  for (const [name, value] of Object.entries(params())) query.set(name, value);
  const deadline = $("deadline").value.trim();
  if (deadline) query.set("deadline", deadline);
  // Each refinement then brings its tree's changes: every tree drawn, nothing fetched.
  query.set("tree_changes", "true");
  // After the optimum the stream stays open, and plans again on each new map version.
  query.set("follow", "true");
  return query;
}

function plan() {
  if (!viewer.info) return;
  let query;
  try {
    query = streamQuery();
  } catch (error) {
    setState("error", error.message);
    return;
  }
  stop("");
  resetStream();
  viewer.version = null;
  const id = viewer.info.id;
  viewer.streamTree = new StreamTree(viewer.info);
  viewer.trees = new TreeLoader(viewer.info, view.colours.obstacle);
  // The address bar shares the plan: opening it starts the same stream.
  const address = new URLSearchParams({ map: id, ...Object.fromEntries(query) });
  history.replaceState(null, "", `/?${address}`);
  const url = `/maps/${encodeURIComponent(id)}/plan/stream?${query}`;
  const source = new EventSource(url);
  viewer.source = source;
  setState("streaming", "streaming…");
  source.addEventListener("refinement", (event) => received(event));
  source.addEventListener("map", (event) => mapChanged(event));
  source.addEventListener("settled", (event) => {
    const settled = JSON.parse(event.data);
    if (settled.kept_from !== null && viewer.lastRefinement) {
      // The optimum of an earlier version still holds: it is this version's path, and its
      // one refinement.
      const kept = JSON.parse(viewer.lastRefinement);
      kept.map_version = settled.map_version;
      kept.seq = 1;
      received({ data: JSON.stringify(kept) });
    }
    const summary =
      settled.kept_from === null
        ? `${settled.refinements} refinements in ${settled.elapsed_ms} ms`
        : `the optimum of version ${settled.kept_from} still holds (no search)`;
    const why = viewer.refinements.at(-1)?.infeasible?.detail;
    setState(
      "settled",
      `settled on map version ${settled.map_version}: ${settled.reason}, ${summary}` +
        `${why ? `: ${why}` : ""}; the stream waits for the map to change`,
    );
  });
  source.addEventListener("done", (event) => {
    // Closed at once: an EventSource left open reconnects when the stream ends.
    source.close();
    viewer.source = null;
    const done = JSON.parse(event.data);
    const summary = `${done.refinements} refinements in ${done.elapsed_ms} ms`;
    const why = viewer.refinements.at(-1)?.infeasible?.detail;
    setState("done", `done: ${done.reason}, ${summary}${why ? `: ${why}` : ""}`);
  });
  source.addEventListener("error", (event) => {
    if (event.data) {
      // The service's own `event: error`, whose data is a problem.
      source.close();
      viewer.source = null;
      setState("error", JSON.parse(event.data).detail);
    } else if (source.readyState === EventSource.CLOSED) {
      viewer.source = null;
      refused(url);
    } else {
      $("message").textContent = "connection lost; reconnecting (the stream resumes)…";
    }
  });
}

// The service refused the stream (EventSource cannot read why): ask again for the problem.
async function refused(url) {
  const controller = new AbortController();
  try {
    const response = await fetch(url, { signal: controller.signal });
    setState("error", response.ok ? "the stream failed" : await problemDetail(response));
  } catch (error) {
    setState("error", `the stream failed: ${error.message}`);
  } finally {
    controller.abort();
  }
}

function stop(message) {
  if (!viewer.source) return;
  viewer.source.close();
  viewer.source = null;
  setState("idle", message);
}

function received(event) {
  viewer.lastRefinement = event.data;
  const refinement = JSON.parse(event.data);
  // Every new version is announced by `event: map`; this catches a stream that did not.
  if (viewer.version !== null && refinement.map_version !== viewer.version) {
    newVersion(refinement.map_version);
  }
  viewer.version = refinement.map_version;
  root.dataset.version = String(refinement.map_version);
  loadPicture(refinement.map_version);
  refinement.columns = viewer.streamTree.apply(refinement);
  refinement.treeOmitted = Boolean(refinement.tree_changes?.omitted);
  delete refinement.tree_changes;
  if (refinement.infeasible) {
    $("message").textContent = `no feasible path: ${refinement.infeasible.detail}`;
  }
  // The cost as the event wrote it: the top-level "cost" (path blocks have none).
  const rawCost = /"cost":([^,}]+)/.exec(event.data)[1];
  performance.mark(`refinement ${refinement.seq}`);
  viewer.refinements.push(refinement);
  viewer.rawCosts.push(rawCost);
  const count = viewer.refinements.length;
  root.dataset.refinements = String(count);
  root.dataset.cost = rawCost;
  plot.add(refinement);
  const replay = $("replay");
  replay.max = String(count);
  replay.disabled = count < 2;
  if (viewer.following) {
    replay.value = String(count);
    show(count - 1);
  } else {
    replayLabel();
  }
}

function replayLabel() {
  const count = viewer.refinements.length;
  $("replay-label").textContent = count ? `refinement ${viewer.shown + 1} of ${count}` : "";
}

// vertices: of the tree whose outlines are drawn; undefined while it is on its way.
function treeName(refinement, vertices) {
  const { kind, rule } = refinement.tree;
  if (refinement.kept_from != null) return `T_W: the path of version ${refinement.kept_from}`;
  const name = kind === "refined" ? `T_beta refined: ${rule}` : kind;
  if (refinement.treeOmitted) return `${name} (too many leaves to draw: the path alone)`;
  return vertices === undefined && kind !== "T_W" ? `${name} (drawing…)` : name;
}

function showPanel(refinement, vertices) {
  const set = (id, value) => {
    $(id).textContent = value;
  };
  if (!refinement) {
    for (const dd of document.querySelectorAll("#panel dd")) dd.textContent = "-";
    return;
  }
  set("panel-tree", treeName(refinement, vertices));
  set("panel-beta", refinement.beta === null ? "null" : String(refinement.beta));
  set("panel-vertices", String(refinement.vertices));
  set("panel-compression", `${(refinement.compression * 100).toPrecision(3)} %`);
  set("panel-cost", viewer.rawCosts[viewer.shown]);
  set("panel-feasible", String(refinement.feasible));
  set("panel-optimal", String(refinement.optimal));
  set("panel-seq", String(refinement.seq));
  set("panel-elapsed", String(refinement.elapsed_ms));
}

// Show refinement `index`: its path at once, its tree's leaves when they are here. One
// tree is prepared at a time; when it is ready, the refinement shown then gets its tree.
// So trees passed over while another was prepared are never prepared.
function show(index) {
  viewer.shown = index;
  const refinement = viewer.refinements[index];
  plot.select(index);
  showPanel(refinement, undefined);
  replayLabel();
  const source = leavesOf(refinement, viewer.z);
  if (!source) {
    // T_W: no leaves to wait for.
    showPanel(refinement, null);
    showLayer(null, refinement);
  } else if (!viewer.loading) {
    drawTree(index);
  } else {
    // Until its tree is here the previous outlines stay, under the new path.
    view.show(view.tree, refinement.path, null);
  }
}

// On a voxel map the tree is drawn at the slider's height: a layer made for another height
// than the slider's when it is ready is dropped too.
function drawTree(index) {
  const refinement = viewer.refinements[index];
  const z = viewer.z;
  const source = leavesOf(refinement, z);
  view.show(view.tree, refinement.path, null);
  const trees = viewer.trees;
  const passed = () => viewer.shown !== index || viewer.z !== z;
  viewer.loading = true;
  trees
    .load(source)
    .then(
      (layer) => {
        if (viewer.trees !== trees || passed()) {
          layer.close();
          return;
        }
        showPanel(refinement, layer.tree.vertices);
        showLayer(layer, refinement);
      },
      (error) => {
        if (viewer.trees !== trees || passed()) return;
        $("message").textContent = `could not get the tree's leaves: ${error.message}`;
        showLayer(null, refinement);
      },
    )
    .finally(() => {
      if (viewer.trees !== trees) return;
      viewer.loading = false;
      if (passed()) show(viewer.shown);
    });
}

// One layer lives at a time: a layer of a 4096² map holds a 64 MB obstacle mask.
function showLayer(layer, refinement) {
  const old = view.tree;
  view.show(layer, refinement.path, refinement.seq);
  if (old && old !== layer) old.close();
}

// After each frame: the first draw of the map, and each refinement's first full draw.
let frames = 0;
function framed(seq, milliseconds) {
  // Frame times are kept for the last few hundred frames only.
  if ((frames += 1) % 500 === 0) performance.clearMeasures("frame");
  performance.measure("frame", { start: performance.now() - milliseconds, duration: milliseconds });
  if (viewer.firstDrawPending) {
    viewer.firstDrawPending = false;
    performance.measure("map first draw", "map selected");
  }
  if (seq === null) return;
  root.dataset.drawnSeq = String(seq);
  if (!viewer.drawnSeqs.has(seq)) {
    viewer.drawnSeqs.add(seq);
    performance.measure(`refinement ${seq} drawn`, `refinement ${seq}`);
  }
}

// -------------------------------------------------------------------- wiring

function wire() {
  $("map-select").addEventListener("change", (event) => selectMap(event.target.value).catch(fail));
  $("upload").addEventListener("submit", (event) => upload(event).catch(fail));
  $("plan").addEventListener("click", plan);
  $("stop").addEventListener("click", () =>
    stop(`stopped after ${viewer.refinements.length} refinements`),
  );
  $("fit").addEventListener("click", () => view.fit());
  for (const radio of document.querySelectorAll('input[name="drag-does"]')) {
    radio.addEventListener("change", brushChanged);
  }
  $("brush").addEventListener("change", brushChanged);
  for (const name of ["start", "goal"]) $(name).addEventListener("change", () => typed(name));
  $("units").addEventListener("change", () => {
    for (const name of ["start", "goal"]) {
      $(name).value = viewer[name] ? pointText(viewer[name]) : "";
    }
    showPointForm();
  });
  $("slice-z").addEventListener("input", (event) => sliceChosen(Number(event.target.value)));
  $("replay").addEventListener("input", (event) => {
    const index = Number(event.target.value) - 1;
    viewer.following = index === viewer.refinements.length - 1;
    show(index);
  });
}

function fail(error) {
  setState("error", error.message);
}

// ?map=ID&start=r,c&goal=r,c (or start_xy, goal_xy) [&epsilon&lambda1&lambda2&deadline]:
// both ends given, the stream starts at once.
async function fromAddress() {
  const query = new URLSearchParams(location.search);
  const wanted = query.get("map");
  await loadMaps(wanted);
  const id = wanted ?? viewer.maps.find((info) => info.id === "demo")?.id ?? viewer.maps[0]?.id;
  if (!id) return;
  const loading = selectMap(id);
  for (const name of ["epsilon", "lambda1", "lambda2", "deadline"]) {
    if (query.has(name)) $(name).value = query.get(name);
  }
  const metres = query.has("start_xy") || query.has("goal_xy");
  if (metres) $("units").value = "xy";
  for (const name of ["start", "goal"]) {
    const text = query.get(metres ? `${name}_xy` : name);
    if (text) {
      $(name).value = text;
      typed(name);
    }
  }
  if ($("start").value && $("goal").value) plan();
  await loading;
}

wire();
fromAddress().catch(fail);
