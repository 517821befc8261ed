"""ROS map_server maps: the YAML metadata and nav2's rules from pixels to occupancy.

The YAML keys and the pixel rules follow nav2's
``nav2_map_server/src/map_io.cpp`` (``loadMapYaml`` / ``loadMapFromFile``, the
per-pixel version shipped up to Jazzy): see :func:`ros_occupancy`.

The YAML is read without anchors, aliases or tags (a map_server YAML has
none): a few hundred bytes that expand to gigabytes ("billion laughs") are
refused before anything is built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import yaml

from mapio.errors import InvalidValueError, MapFileError, excerpt
from mapio.frame import checked_frame_values
from mapio.images import Image, shade
from mapio.parsers import checked_float, checked_int

__all__ = ["MAX_YAML_BYTES", "RosParams", "parse_ros_yaml", "ros_occupancy"]

MAX_YAML_BYTES = 64 * 1024
"""The largest map YAML read; map_server's are a few hundred bytes."""

_MAX_SCALAR_CHARS = 1024
_MAX_DEPTH = 4


@dataclass(frozen=True)
class RosParams:
    """What a map_server YAML says about its image."""

    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


def _refuse(where: str, why: str) -> MapFileError:
    return MapFileError(f"map YAML: {why} (at {where})", field="yaml")


@dataclass
class _Level:
    """Where the walk is inside one mapping or sequence."""

    mapping: bool
    key: str | None = None  # mappings: the key whose value comes next
    expect_key: bool = True
    index: int = 0  # sequences: the item that comes next

    def filled(self) -> None:
        """One value of this level was read: move to the next slot."""
        if self.mapping:
            self.expect_key = True
        else:
            self.index += 1


def _check_plain(text: bytes) -> None:
    """Walk the YAML's events: no anchors, aliases, tags, long scalars or deep nesting.

    The walk builds nothing, so it costs the text's length however the text
    was crafted; :func:`yaml.safe_load` then runs on a document known to be
    plain. Errors name the key at fault (``origin``, ``origin[1]``).
    """
    levels: list[_Level] = []

    def where() -> str:
        parts = [
            (f".{level.key}" if level.key is not None else "")
            if level.mapping
            else f"[{level.index}]"
            for level in levels
        ]
        shown = "".join(parts).lstrip(".")
        return f"'{shown}'" if shown else "the top level"

    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(event, yaml.AliasEvent):
                raise _refuse(where(), "aliases (*name) are not accepted")
            if isinstance(event, yaml.CollectionEndEvent):
                levels.pop()
                if levels:
                    levels[-1].filled()
                continue
            if not isinstance(event, yaml.NodeEvent):
                continue
            if event.anchor is not None:
                raise _refuse(where(), f"anchors (&{event.anchor[:40]}) are not accepted")
            implicit = (
                any(event.implicit) if isinstance(event, yaml.ScalarEvent) else event.implicit
            )
            if event.tag is not None and not implicit:
                raise _refuse(where(), f"tags ({event.tag[:60]}) are not accepted")
            parent = levels[-1] if levels else None
            if isinstance(event, yaml.ScalarEvent):
                if len(event.value) > _MAX_SCALAR_CHARS:
                    raise _refuse(where(), f"a value of {len(event.value)} characters")
                if parent is not None and parent.mapping and parent.expect_key:
                    parent.key, parent.expect_key = event.value, False
                elif parent is not None:
                    parent.filled()
                continue
            if parent is not None and parent.mapping and parent.expect_key:
                raise _refuse(where(), "keys must be plain names")
            if len(levels) >= _MAX_DEPTH:
                raise _refuse(where(), f"nested more than {_MAX_DEPTH} levels")
            levels.append(_Level(mapping=isinstance(event, yaml.MappingStartEvent)))
    except yaml.YAMLError:
        return  # a syntax error: safe_load reports it with its line and column


def _load(yaml_text: bytes) -> object:
    if len(yaml_text) > MAX_YAML_BYTES:
        raise MapFileError(
            f"map YAML: {len(yaml_text)} bytes, over the {MAX_YAML_BYTES} a map_server "
            "YAML could need",
            field="yaml",
        )
    _check_plain(yaml_text)
    try:
        return yaml.safe_load(yaml_text)
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MapFileError(f"map YAML: cannot parse{where}: {problem}", field="yaml") from None
    except ValueError as exc:  # a scalar PyYAML's resolver cannot convert
        raise MapFileError(f"map YAML: {excerpt(str(exc))}", field="yaml") from None


def _number(doc: dict, key: str, minimum: float | None = None, maximum: float | None = None):
    if key not in doc or doc[key] is None:
        raise MapFileError(f"map YAML: missing required key '{key}'", field="yaml")
    # yaml-cpp's as<double>() (what nav2 uses) reads any scalar that reads as a
    # number, while PyYAML's YAML 1.1 resolver leaves 1e-05 or '0.25' as strings.
    return checked_float(
        doc[key],
        "yaml",
        what=f"map YAML: '{key}'",
        minimum=minimum,
        maximum=maximum,
        text_allowed=True,
    )


def parse_ros_yaml(yaml_text: bytes) -> RosParams:
    """Validate the keys nav2's ``loadMapYaml`` reads.

    The YAML must hold ``image``, ``resolution``, ``origin`` (3 numbers),
    ``occupied_thresh`` and ``free_thresh``; ``mode`` defaults to trinary (any
    case) as in nav2. Two deviations from nav2's ``loadMapYaml``: a missing
    ``negate`` reads as 0 (nav2 refuses the file), and the thresholds must lie
    in ``[0, 1]`` with ``free_thresh < occupied_thresh`` (nav2 checks that
    only when saving).

    Raises
    ------
    MapFileError
        With ``field="yaml"``, naming the key at fault.
    """
    doc = _load(bytes(yaml_text))
    if not isinstance(doc, dict):
        raise MapFileError(
            "map YAML: expected a mapping of keys (image, resolution, ...), "
            f"got {type(doc).__name__}",
            field="yaml",
        )
    image = doc.get("image")
    if image is None:
        raise MapFileError("map YAML: missing required key 'image'", field="yaml")
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(
            f"map YAML: 'image' must name the image file, got {excerpt(image)}", field="yaml"
        )
    if "resolution" not in doc or doc["resolution"] is None:
        raise MapFileError("map YAML: missing required key 'resolution'", field="yaml")
    if doc.get("origin") is None:
        raise MapFileError("map YAML: missing required key 'origin'", field="yaml")
    try:
        resolution, origin = checked_frame_values(doc["resolution"], doc["origin"], "yaml")
    except InvalidValueError as exc:
        raise MapFileError(f"map YAML: {exc.reason}", field="yaml") from None

    occupied = _number(doc, "occupied_thresh", 0.0, 1.0)
    free = _number(doc, "free_thresh", 0.0, 1.0)
    if not free < occupied:
        raise MapFileError(
            f"map YAML: thresholds out of order: free_thresh ({free}) must be smaller than "
            f"occupied_thresh ({occupied})",
            field="yaml",
        )

    # nav2 requires 'negate' (an int, or a bool); a missing one is read as 0 here.
    negate = doc.get("negate", 0)
    if negate is None:
        negate = 0
    if isinstance(negate, str):
        negate = negate.strip()
        negate = int(negate) if negate in ("0", "1") else negate
    if not isinstance(negate, bool):
        negate = checked_int(
            negate, "yaml", what="map YAML: 'negate' (0/1 or true/false)", minimum=0, maximum=1
        )

    mode = doc.get("mode", "trinary")
    if mode is None:
        mode = "trinary"
    if not isinstance(mode, str) or mode.lower() not in ("trinary", "scale", "raw"):
        raise MapFileError(
            f"map YAML: unsupported mode {excerpt(mode)}; expected 'trinary', 'scale' or 'raw'",
            field="yaml",
        )
    return RosParams(
        resolution=resolution,
        origin=origin,
        negate=bool(negate),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode.lower(),
    )


def ros_occupancy(image: Image, params: RosParams, unknown: float) -> np.ndarray:
    """Apply nav2's ``loadMapFromFile`` pixel rules; values become value / 100.

    * ``shade`` in ``[0, 1]`` is the mean of the R, G, B channels divided by the
      maximum sample value (a grey pixel has R = G = B). In trinary mode an
      image with an alpha channel has its alpha averaged in as a fourth
      channel: ``shade = (R + G + B + A) / 4 / max``.
    * ``occ = shade if negate else 1 - shade``.
    * trinary (default): ``occ > occupied_thresh`` -> 100,
      ``occ < free_thresh`` -> 0, otherwise unknown.
    * scale: a pixel that is not fully opaque is unknown; otherwise as trinary
      but the band ``free_thresh <= occ <= occupied_thresh`` becomes
      ``rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100)``
      (round half to even).
    * raw: ``v = round(shade * 255)`` (half away from zero), ``negate`` is
      ignored; ``v`` in 0..100 is kept, anything else is unknown.

    The stored probability is ``value / 100``, unknown -> ``unknown``. The
    picture is not flipped: row 0 stays the image's top row, which nav2 stores
    as the OccupancyGrid's last row.

    nav2's development branch replaced the per-pixel loop in 2025
    (ros-navigation/navigation2 PR #5071) by a vectorised one whose rules
    differ at the edges (luminance grey instead of the channel mean, ``>=`` /
    ``<=`` thresholds, any non-opaque pixel unknown, raw = the grey byte);
    the rules above are those of the released map_server.
    """
    mode = params.mode
    out = shade(image, with_alpha=(mode == "trinary"))
    if mode == "raw":
        # occ_percent = std::round(shade * 255); negate is not used in raw mode.
        out *= 255.0
        out += 0.5
        np.floor(out, out=out)
        bad = (out < 0.0) | (out > 100.0)
        out /= 100.0
        np.copyto(out, unknown, where=bad)
        return out

    if not params.negate:
        np.subtract(1.0, out, out=out)  # occ = 1 - shade
    occupied = out > params.occupied_thresh
    free = out < params.free_thresh
    if mode == "trinary":
        out.fill(unknown)
        np.copyto(out, 1.0, where=occupied)
        np.copyto(out, 0.0, where=free)
        return out

    # scale: rint((occ - free) / (occupied - free) * 100) in the band.
    not_opaque = image.opaque()
    out -= params.free_thresh
    out /= params.occupied_thresh - params.free_thresh
    out *= 100.0
    np.rint(out, out=out)
    np.copyto(out, 100.0, where=occupied)
    np.copyto(out, 0.0, where=free)
    out /= 100.0
    if not_opaque is not None:
        np.logical_not(not_opaque, out=not_opaque)
        np.copyto(out, unknown, where=not_opaque)
    return out
