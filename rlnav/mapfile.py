"""ROS ``map_server`` maps read as walls: the YAML and its PGM image, as map_saver writes them for
gmapping, Cartographer or slam_toolbox.

The YAML's fields are map_server's: ``image`` (relative to the YAML's folder), ``resolution`` (m per
cell), ``origin`` (x, y, yaw of the image's lower-left cell), ``negate``, ``occupied_thresh``,
``free_thresh`` and ``mode``. A cell is occupied where its occupancy (255 - value) / 255, or value / 255
with ``negate``, exceeds ``occupied_thresh``, as map_server's trinary and scale modes both decide.
Unknown and free cells are free space: only the occupied ones become bodies, merged into few boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

WALL_HEIGHT = 1.0   # m, as tall as the paper's boxes: well above the lidar


class MapError(ValueError):
    pass


@dataclass(frozen=True)
class OccupancyMap:
    occupied: np.ndarray                  # bool [i, j]: i along the map's x, j along its y
    resolution: float                     # m per cell
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)   # pose of cell (0, 0)'s outer corner

    def _to_world(self, x, y):
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        return ox + c * x - s * y, oy + s * x + c * y

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The axis-aligned box around the whole map."""
        w, h = (n * self.resolution for n in self.occupied.shape)
        xs, ys = zip(*(self._to_world(x, y) for x in (0.0, w) for y in (0.0, h)))
        return (min(xs), min(ys)), (max(xs), max(ys))

    def boxes(self, height: float = WALL_HEIGHT) -> list[tuple[tuple[float, float, float], tuple[float, float], float]]:
        """The occupied cells as (size, position, yaw) boxes, merged into as few as the greedy allows."""
        r, yaw = self.resolution, self.origin[2]
        out = []
        for i, j, ni, nj in merge_cells(self.occupied):
            x, y = self._to_world((i + ni / 2) * r, (j + nj / 2) * r)
            out.append(((ni * r, nj * r, height), (x, y), yaw))
        return out


def merge_cells(occ: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the True cells of ``occ`` exactly with rectangles (i, j, ni, nj): from each cell not yet
    covered, the longest run along j, then as many rows along i as repeat that whole run. One body per
    rectangle instead of one per cell keeps the physics and the lidar's broadphase cheap."""
    left = np.array(occ, dtype=bool)
    nx = left.shape[0]
    out = []
    for i, j in np.argwhere(left):
        if not left[i, j]:
            continue
        run = left[i, j:]
        nj = int(run.argmin()) if not run.all() else len(run)
        ni = 1
        while i + ni < nx and left[i + ni, j:j + nj].all():
            ni += 1
        left[i:i + ni, j:j + nj] = False
        out.append((int(i), int(j), ni, nj))
    return out


def read_pgm(path) -> tuple[np.ndarray, int]:
    """A PGM image (binary P5 or plain P2) as rows top to bottom, with its maxval."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MapError(f"{path}: cannot read the image: {e.strerror}") from None
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(f"{path}: not a PGM image (P5 or P2); save the map with map_saver, which writes PGM")
    # The header: magic, width, height, maxval, separated by whitespace, with '#' comments.
    fields, pos = [], 2
    while len(fields) < 3:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            while pos < len(data) and data[pos:pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace() and data[end:end + 1] != b"#":
            end += 1
        if end == pos:
            raise MapError(f"{path}: PGM header ends early")
        try:
            fields.append(int(data[pos:end]))
        except ValueError:
            raise MapError(f"{path}: PGM header field {data[pos:end]!r} is not an integer") from None
        pos = end
    width, height, maxval = fields
    if width < 1 or height < 1 or not 0 < maxval < 65536:
        raise MapError(f"{path}: PGM header {width} x {height}, maxval {maxval} is not a valid image")
    n = width * height
    if magic == b"P5":
        body = data[pos + 1:]               # exactly one whitespace byte after maxval
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        if len(body) < n * dtype.itemsize:
            raise MapError(f"{path}: PGM data holds {len(body)} bytes, {width} x {height} needs {n * dtype.itemsize}")
        pixels = np.frombuffer(body, dtype=dtype, count=n)
    else:
        try:
            pixels = np.array(data[pos:].split(), dtype=np.int64)
        except ValueError:
            raise MapError(f"{path}: plain PGM data has a value that is not an integer") from None
        if len(pixels) != n:
            raise MapError(f"{path}: plain PGM data holds {len(pixels)} values, {width} x {height} needs {n}")
    if pixels.max(initial=0) > maxval:
        raise MapError(f"{path}: a pixel exceeds maxval {maxval}")
    return pixels.reshape(height, width).astype(np.int64), maxval


def load_map(path) -> OccupancyMap:
    """A map_server YAML (and the image it names) as an occupancy map."""
    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except OSError as e:
        raise MapError(f"{path}: cannot read the map: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise MapError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(meta, dict):
        raise MapError(f"{path}: expected a YAML map with image, resolution and origin")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapError(f"{path}: field '{key}' is missing")

    def number(key, default=None):
        v = meta.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise MapError(f"{path}: field '{key}' must be a number, got {v!r}")
        return float(v)

    res = number("resolution")
    if res <= 0:
        raise MapError(f"{path}: field 'resolution' must be > 0, got {res!r}")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) != 3 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin):
        raise MapError(f"{path}: field 'origin' must be [x, y, yaw], got {origin!r}")
    occ_th, free_th = number("occupied_thresh", 0.65), number("free_thresh", 0.196)
    if not 0.0 <= free_th <= occ_th <= 1.0:
        raise MapError(f"{path}: needs 0 <= free_thresh <= occupied_thresh <= 1, got {free_th} and {occ_th}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise MapError(f"{path}: field 'mode' must be trinary or scale, got {mode!r}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1):
        raise MapError(f"{path}: field 'negate' must be 0 or 1, got {negate!r}")
    if not isinstance(meta["image"], str):
        raise MapError(f"{path}: field 'image' must be a file name, got {meta['image']!r}")
    rows, maxval = read_pgm(path.parent / meta["image"])
    p = rows / maxval if negate else (maxval - rows) / maxval
    # Image row 0 is the top of the map (largest y); the grid's j runs up.
    occupied = (p > occ_th)[::-1].T
    return OccupancyMap(occupied=np.ascontiguousarray(occupied), resolution=res,
                        origin=(float(origin[0]), float(origin[1]), float(origin[2])))
