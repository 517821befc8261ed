// Where a refinement's leaves come from: the one function to switch when the stream sends them.
//
// Today a refinement names the beta of the tree T_beta it grew from (after the
// planner's schedule ends it keeps the last beta while it splits leaves along
// the path), so its leaves are GET /maps/{id}/abstraction?beta=B&format=columns,
// kept by beta in the tree worker. On T_W (optimal) every cell is a leaf:
// nothing to fetch and no outlines to draw.

// A function of a refinement giving null (no outlines to draw: T_W, or a tree
// without a beta) or its leaves' source for the tree worker: {key, url}, or
// {key, columns} with the columns {row, col, size, obstacle} themselves.
export function leafSource(mapId, params) {
  return function leavesOf(refinement) {
    if (refinement.optimal || refinement.beta === null) return null;
    const query = new URLSearchParams({ beta: String(refinement.beta), format: "columns" });
    for (const [name, value] of Object.entries(params)) query.set(name, value);
    return {
      key: `beta ${refinement.beta}`,
      url: `/maps/${encodeURIComponent(mapId)}/abstraction?${query}`,
    };
  };
}
