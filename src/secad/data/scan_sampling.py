"""A cleaned, normalized scan sampled as the pipeline reads shapes: conservative voxels, occupancy
and surface samples, the inside test checked against the points' own evidence, and the surface of
its winding number for what needs a mesh.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage

from secad.errors import SecadError

if TYPE_CHECKING:
    from secad.data.scan import Scan


def scan_voxels(scan: Scan, resolution: int) -> np.ndarray:
    """uint8 (R, R, R) conservative voxels of a normalized scan, indexed [x, y, z].

    A voxel is set when a point of the scan lies in it (walls thinner than a voxel, whose winding number
    may stay below 0.5 everywhere), or its centre or one of its corners is inside (the inside test's
    surface then passes through or around it, as for the mesh's conservative voxels). Corners are
    tested only in a band of `_VOXEL_BAND` voxels around the points; beyond it each connected region is
    on one side, so a few centres (and those on a coarse lattice) decide it, unless they disagree (a
    region that reaches inside through a side the scanner never saw), when every centre of the region
    is tested.
    """
    cells = np.clip(np.floor((scan.points + 0.5) * resolution).astype(np.int64), 0, resolution - 1)
    occupied = np.zeros((resolution,) * 3, dtype=bool)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    band = ndimage.binary_dilation(occupied, iterations=_VOXEL_BAND)
    grid = occupied.copy()
    pitch = 1.0 / resolution

    # In the band: centres and the corners of every voxel.
    near = np.argwhere(band)
    corner_ids = (near[:, None, :] + np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T)
    corner_ids = corner_ids.reshape(-1, 3)
    flat = (corner_ids[:, 0] * (resolution + 1) + corner_ids[:, 1]) * (resolution + 1) + corner_ids[:, 2]
    unique, inverse = np.unique(flat, return_inverse=True)
    corners = np.stack([unique // (resolution + 1) ** 2, (unique // (resolution + 1)) % (resolution + 1),
                        unique % (resolution + 1)], axis=1) * pitch - 0.5
    centres = (near + 0.5) * pitch - 0.5
    inside = scan.inside(np.concatenate([centres, corners]))
    corner_inside = inside[len(centres):][inverse.reshape(-1)].reshape(len(near), 8)
    hit = inside[: len(centres)] | corner_inside.any(axis=1)
    grid[near[hit, 0], near[hit, 1], near[hit, 2]] = True

    # Beyond the band: a few centres per connected region, all of them where those disagree.
    labels, count = ndimage.label(~band)
    if count:
        flat_labels = labels.ravel()
        order = np.argsort(flat_labels, kind="stable")
        starts = np.searchsorted(flat_labels[order], np.arange(1, count + 2))
        probes = [order[starts[r]:starts[r + 1]] for r in range(count)]
        # A few evenly spread members of each region, and every member on a lattice of every
        # _PROBE_STRIDE-th voxel, so that a region reaching inside through a gap is probed inside too.
        on_lattice = (np.stack(np.unravel_index(np.arange(grid.size), grid.shape), axis=1) % _PROBE_STRIDE == 0).all(1)
        picks = [np.union1d(m[np.linspace(0, len(m) - 1, min(_REGION_PROBES, len(m))).astype(int)],
                            m[on_lattice[m]]) for m in probes]
        centre_of = lambda index: (np.stack(np.unravel_index(index, grid.shape), axis=1) + 0.5) * pitch - 0.5  # noqa: E731
        probe_inside = scan.inside(centre_of(np.concatenate(picks)))
        bounds = np.cumsum([0] + [len(p) for p in picks])
        flat_grid = grid.reshape(-1)
        for region, members in enumerate(probes):
            votes = probe_inside[bounds[region]:bounds[region + 1]]
            if votes.all():
                flat_grid[members] = True
            elif votes.any():
                flat_grid[members[scan.inside(centre_of(members))]] = True
    return grid.astype(np.uint8)


_VOXEL_BAND = 2


_REGION_PROBES = 8


_PROBE_STRIDE = 4


def scan_occupancy_samples(scan: Scan, count: int, noise: float,
                           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """As `geometry.occupancy_samples`: half near the surface (points drawn by area, plus Gaussian noise),
    half uniform in the cube, labelled by the inside test."""
    near_count = count // 2
    chosen = rng.choice(len(scan.points), near_count, p=scan.areas / scan.areas.sum())
    near = scan.points[chosen] + rng.normal(scale=noise, size=(near_count, 3))
    uniform = rng.uniform(-0.5, 0.5, size=(count - near_count, 3))
    points = np.clip(np.concatenate([near, uniform]), -0.5, 0.5)
    return points.astype(np.float32), scan.inside(points).astype(np.uint8)


def scan_surface_samples(scan: Scan, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`count` of the scan's points, drawn by area (uniform over the surface), with their normals."""
    chosen = rng.choice(len(scan.points), count, p=scan.areas / scan.areas.sum())
    return scan.points[chosen].astype(np.float32), scan.normals[chosen].astype(np.float32)


# the 14 directions the rays of `escaping_rays` follow: a cube's faces and corners
_RAY_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
                           + [[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], dtype=np.float64)


def escaping_rays(points: np.ndarray, queries: np.ndarray, pitch: float) -> np.ndarray:
    """Per query, how many of 14 rays (`_RAY_DIRECTIONS`) leave the points' box without passing through
    a cell (of size `pitch`, grown by one cell) that holds a point: the directions it sees out in."""
    low, high = points.min(axis=0) - 2 * pitch, points.max(axis=0) + 2 * pitch
    shape = np.ceil((high - low) / pitch).astype(np.int64) + 1
    cells = np.zeros(tuple(shape), dtype=bool)
    index = np.floor((points - low) / pitch).astype(np.int64)
    cells[index[:, 0], index[:, 1], index[:, 2]] = True
    cells = ndimage.binary_dilation(cells)
    steps = int(np.ceil(np.linalg.norm(high - low) / (0.5 * pitch)))
    counts = np.zeros(len(queries), dtype=np.int64)
    for direction in _RAY_DIRECTIONS:
        alive = np.arange(len(queries))
        position = queries.astype(np.float64).copy()
        for _ in range(steps):
            if len(alive) == 0:
                break
            position += 0.5 * pitch * direction
            cell = np.floor((position - low) / pitch).astype(np.int64)
            out = np.any((cell < 0) | (cell >= shape), axis=1)
            counts[alive[out]] += 1
            keep = ~out
            keep[keep] = ~cells[cell[keep, 0], cell[keep, 1], cell[keep, 2]]
            alive, position = alive[keep], position[keep]
    return counts


def inside_check(unit: Scan, points: np.ndarray, occupancy: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """The inside test of a normalized scan checked against the points' own evidence (`escaping_rays`
    from up to `escape_samples` of the occupancy samples it calls inside), for report.json."""
    config = unit.config
    inside = np.flatnonzero(occupancy.astype(bool))
    chosen = inside[rng.permutation(len(inside))[: config.escape_samples]]
    spacing = math.sqrt(float(np.median(unit.areas)))
    counts = escaping_rays(unit.points, points[chosen].astype(np.float64), 2 * spacing)
    share = float(np.mean(counts >= config.escape_rays)) if len(chosen) else 0.0
    return {
        "samples": len(chosen),
        "seeing_out_share": round(share, 4),
        "filled": share > config.filled_share,
        "rule": (f"of the occupancy samples the inside test calls inside, the share from which at least "
                 f"{config.escape_rays} of 14 rays leave the points' box without meeting a point (cells of 2 "
                 f"point spacings, grown by one); above {config.filled_share} the inside test filled space the "
                 "scanner saw through (a thin-walled cavity)"),
    }


SCAN_SURFACE_RESOLUTION = 128  # the grid that a scan's surface is meshed on, per unit of its largest extent


# Where thin walls were rebuilt the grid is made finer, to this many cells across the median wall, up to
# MAX_SCAN_SURFACE_RESOLUTION (filling the grid from its band holds several arrays of the grid's size).
CELLS_ACROSS_WALL = 2


MAX_SCAN_SURFACE_RESOLUTION = 320


# A cell of the meshing grid spans this many point spacings at most (within the resolutions above). The
# band the winding number is evaluated in is a few cells around each point, so its cost follows the
# number of points, whatever the grid.
SPACINGS_PER_CELL = 1.5


def scan_surface_resolution(unit: Scan) -> int:
    """The meshing grid for a normalized scan's surface: at least `SCAN_SURFACE_RESOLUTION`; finer where
    the points are closer together, so that a cell spans `SPACINGS_PER_CELL` point spacings (the points
    of a slender part lie closer than those of a compact one, and a grid coarser than they are makes
    its sections wobble by a cell); and finer where thin walls were rebuilt, so that a wall spans
    `CELLS_ACROSS_WALL` cells (a wall thinner than a cell meshes as scattered fragments, and its
    sections come out empty). Never finer than `MAX_SCAN_SURFACE_RESOLUTION`."""
    spacing = math.sqrt(float(np.median(unit.areas)))
    wanted = math.ceil(1.0 / (SPACINGS_PER_CELL * spacing))
    if unit.wall_thickness > 0.0:
        wanted = max(wanted, math.ceil(CELLS_ACROSS_WALL / unit.wall_thickness))
    return int(min(max(SCAN_SURFACE_RESOLUTION, wanted), MAX_SCAN_SURFACE_RESOLUTION))


def scan_surface_mesh(unit: Scan, resolution: int | None = None):  # noqa: ANN201 (trimesh.Trimesh)
    """The level 0.5 of a normalized scan's winding number, by marching cubes on the cells of a
    resolution^3 grid over [-0.5, 0.5]^3 (`scan_surface_resolution` unless given) that the points' box
    reaches, grown by a few cells (closed at the grid's faces): a surface of the scan for what needs a
    mesh (sections, planar directions). The winding number is evaluated only in a band around the
    points; beyond it each voxel takes the side of the band voxel nearest to it. Beyond the points' box
    it is 0, as the inside test is, so the cells left out of a slender part's grid hold nothing."""
    import trimesh
    from skimage.measure import marching_cubes

    resolution = resolution or scan_surface_resolution(unit)
    pitch = 1.0 / resolution
    margin = 0.5 * math.sqrt(float(np.median(unit.areas)))
    low, high = unit.points.min(axis=0) - margin, unit.points.max(axis=0) + margin
    # the box's cells and 3 more each way (the band's 2 and one of zeros), within the cube
    first = np.clip(np.floor((low + 0.5) * resolution).astype(np.int64) - 3, 0, resolution)
    last = np.clip(np.ceil((high + 0.5) * resolution).astype(np.int64) + 3, 0, resolution)
    shape = tuple(int(n) for n in last - first)
    cells = np.clip(np.floor((unit.points + 0.5) * resolution).astype(np.int64) - first, 0, np.asarray(shape) - 1)
    band = np.zeros(shape, dtype=bool)
    band[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    band = ndimage.binary_dilation(band, iterations=2)
    values = np.zeros(shape, dtype=np.float32)
    near = np.argwhere(band)
    values[band] = unit.winding_numbers((near + first + 0.5) * pitch - 0.5).astype(np.float32)
    # off the band the field is flat: the value of the nearest band voxel (gathered a slab at a time,
    # so that no index array of the grid's size is made beyond the transform's own)
    nearest = ndimage.distance_transform_edt(~band, return_distances=False, return_indices=True)
    flat = values.reshape(-1)
    filled = np.empty_like(values)
    for x in range(shape[0]):
        filled[x] = flat[np.ravel_multi_index(tuple(nearest[:, x]), values.shape)]
    del nearest
    values = filled
    # as the inside test, nothing beyond the points' bounding box
    for axis in range(3):
        centres = (first[axis] + np.arange(shape[axis]) + 0.5) * pitch - 0.5
        outside = (centres < low[axis]) | (centres > high[axis])
        values[(slice(None),) * axis + (outside,)] = 0.0
    if not values.min() < 0.5 < values.max():
        raise SecadError("the scan's inside test finds no surface to mesh")
    padded = np.pad(values, 1, constant_values=0.0)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = (vertices - 1 + first + 0.5) * pitch - 0.5
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)
