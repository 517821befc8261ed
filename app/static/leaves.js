// Where a refinement's leaves come from: the one function to switch when the stream sends them.
//
// Today a refinement names the beta of the tree T_beta it grew from (after the
// planner's schedule ends it keeps the last beta while it splits leaves along
// the path), so its leaves are fetched as GET /maps/{id}/abstraction?beta=B
// &format=columns, once per beta. On T_W (optimal) every cell is a leaf:
// nothing to fetch and no outlines to draw.

// A function of a refinement that resolves to its tree's leaves, as
// {beta, vertices, compression, columns: {row, col, size, cost, obstacle}}, or to
// null when there are no outlines to draw (T_W, or a tree without a beta).
export function leafSource(mapId, params) {
  const trees = new Map();
  return function leavesOf(refinement) {
    if (refinement.optimal || refinement.beta === null) return Promise.resolve(null);
    let tree = trees.get(refinement.beta);
    if (!tree) {
      const query = new URLSearchParams({ beta: String(refinement.beta), format: "columns" });
      for (const [name, value] of Object.entries(params)) query.set(name, value);
      tree = fetch(`/maps/${encodeURIComponent(mapId)}/abstraction?${query}`).then(
        async (response) => {
          if (!response.ok) {
            const problem = await response.json();
            throw new Error(problem.detail);
          }
          return response.json();
        },
      );
      // A failed fetch is not kept, so showing the refinement again retries it.
      tree.catch(() => trees.delete(refinement.beta));
      trees.set(refinement.beta, tree);
    }
    return tree;
  };
}
