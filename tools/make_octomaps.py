"""Write the small OctoMap files the tests read (``tests/data``), and what OctoMap itself
reads from them.

Run from the repository's root, with the OctoMap Python binding installed (it is
not a dependency of the project; only this script needs it)::

    pip install octomap-python   # imports as `octomap`; written with 1.10.0.0
    python tools/make_octomaps.py

It lives outside ``tests/`` so that nothing the test command collects or imports needs
the binding. It writes, into ``tests/data``:

- ``room.ot``: an ``OcTree`` (full format, log-odds per node) of a small room at
  0.1 m: one scan from inside (free space along the rays, occupied walls, pruned
  by OctoMap), and a few voxels given set log-odds, so that the leaves have
  several sizes and probabilities;
- ``room.bt``: the same tree in the binary format (OctoMap's ``writeBinary``,
  which turns it to max likelihood and prunes it first);
- ``room_color.ot``: a ``ColorOcTree`` at 0.05 m with coloured occupied voxels and
  a free one;
- ``octomaps.json``: for each file, as the binding reads it back: ``resolution``,
  ``size`` (nodes), ``leaves`` (``[x, y, z, size, p]``: centre and edge in metres,
  p(occupied)) and ``probes`` (``[x, y, z, p]`` at points in and around the tree,
  ``p`` null where OctoMap knows nothing).

The output is deterministic: the same binding writes the same bytes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import octomap

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
SENSOR = np.array([0.05, 0.05, 0.05])


def room_points() -> np.ndarray:
    """Points on the walls, floor and ceiling of the box [-0.4, 0.4] x [-0.3, 0.3] x [-0.2, 0.2]."""
    xs, ys, zs = np.arange(-0.4, 0.41, 0.1), np.arange(-0.3, 0.31, 0.1), np.arange(-0.2, 0.21, 0.1)
    points = []
    for y in ys:
        for z in zs:
            points += [(-0.4, y, z), (0.4, y, z)]
    for x in xs:
        for z in zs:
            points += [(x, -0.3, z), (x, 0.3, z)]
        for y in ys:
            points += [(x, y, -0.2), (x, y, 0.2)]
    return np.array(points) + 0.01  # off the voxel faces


def room(resolution: float = 0.1) -> octomap.OcTree:
    tree = octomap.OcTree(resolution)
    tree.insertPointCloud(room_points(), SENSOR)
    for point, log_odds in [((0.65, 0.05, 0.05), 1.5), ((0.65, 0.15, 0.05), -0.7)]:
        tree.updateNode(np.array(point), log_odds)
    tree.updateInnerOccupancy()
    return tree


def colour_room() -> octomap.ColorOcTree:
    tree = octomap.ColorOcTree(0.05)
    for i, point in enumerate(room_points()[::7] * 0.5):
        tree.updateNode(point, True)
        tree.setNodeColor(point, (40 * i) % 256, 100, 200)
    tree.updateNode(np.array([0.01, 0.01, 0.01]), False)
    tree.updateInnerOccupancy()
    return tree


def truth(tree: octomap.OcTree) -> dict:
    """What the binding reads: resolution, node count, leaves and probes."""
    leaves = [
        [
            *(round(float(v), 4) for v in leaf.getCoordinate()),
            round(leaf.getSize(), 4),
            round(leaf.getOccupancy(), 7),
        ]
        for leaf in tree.begin_leafs()
    ]
    probes = []
    for x in np.arange(-0.77, 0.9, 0.2):
        for y in np.arange(-0.57, 0.6, 0.2):
            for z in (-0.27, 0.03, 0.23):
                point = np.array([x, y, z])
                try:
                    p = round(tree.search(point).getOccupancy(), 7)
                except octomap.NullPointerException:
                    p = None
                probes.append([round(float(v), 4) for v in point] + [p])
    return {
        "resolution": tree.getResolution(),
        "size": tree.size(),
        "leaves": leaves,
        "probes": probes,
    }


def read_back(path: Path, kind: type) -> octomap.OcTree:
    """The tree the binding reads from a file it wrote."""
    if path.suffix == ".bt":
        tree = kind(0.1)  # readBinary takes the resolution from the file
        tree.readBinary(str(path).encode())
        return tree
    return kind.read(str(path))


def main() -> None:
    files = {
        "room.ot": (room(), "write", octomap.OcTree),
        "room.bt": (room(), "writeBinary", octomap.OcTree),
        "room_color.ot": (colour_room(), "write", octomap.ColorOcTree),
    }
    expected = {}
    for name, (tree, writer, kind) in files.items():
        path = DATA / name
        getattr(tree, writer)(str(path).encode())
        expected[name] = truth(read_back(path, kind))
        print(
            f"{name}: {path.stat().st_size} bytes, {expected[name]['size']} nodes, "
            f"{len(expected[name]['leaves'])} leaves"
        )
    (DATA / "octomaps.json").write_text(json.dumps(expected, separators=(",", ":")) + "\n")


if __name__ == "__main__":
    main()
