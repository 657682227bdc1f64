"""`secad prepare`: meshes -> normalized voxels, occupancy samples and surface samples in one HDF5 file.

Each finished shape is first written as its own small file in a work folder beside the output
(`OUT.h5.parts/`), atomically, so a killed run loses at most the shapes in flight and `--resume`
skips the rest. When every shape is done the HDF5 file is assembled under a temporary name and renamed
into place, and the work folder is removed: a reader never sees a partial dataset.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import logging
import os
import re
import shutil
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from secad.atomic import atomic_open, atomic_path, remove_stale_temporaries
from secad.data import geometry
from secad.data.mesh import find_shape_files, load_mesh
from secad.data.pointcloud import is_point_cloud_file
from secad.data.shape import ARRAY_FIELDS, PreparedShape, shape_seed
from secad.errors import InputError, OutputError, SecadError

FORMAT_VERSION = 1
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PrepareConfig:
    """How shapes are sampled: 64^3 conservative voxels as the paper's encoder takes, occupancy and surface samples."""

    resolution: int = 64
    points: int = 16384
    surface_points: int = 8192
    noise: float | None = None  # std of the near-surface noise; None = one voxel (1 / resolution)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.resolution < 2:
            raise SecadError(f"--resolution must be at least 2, got {self.resolution}")
        if self.points < 2 or self.surface_points < 1:
            raise SecadError("--points must be at least 2 and --surface-points at least 1")

    @property
    def surface_noise(self) -> float:
        """The standard deviation of the near-surface samples' offsets: about a voxel."""
        return self.noise if self.noise is not None else 1.0 / self.resolution


def prepare_mesh(mesh, name: str, config: PrepareConfig) -> PreparedShape:  # noqa: ANN001 (trimesh)
    """Normalize an already loaded mesh and sample it."""
    normalized, center, scale = geometry.normalized_copy(mesh)
    rng = np.random.default_rng(shape_seed(name, config.seed))
    voxels = geometry.conservative_voxels(normalized, config.resolution)
    points, occupancy = geometry.occupancy_samples(normalized, config.points, config.surface_noise, rng)
    surface_points, surface_normals = geometry.surface_samples(
        normalized, config.surface_points, int(rng.integers(2**31))
    )
    return PreparedShape(
        name=name,
        voxels=voxels,
        points=points,
        occupancy=occupancy,
        surface_points=surface_points,
        surface_normals=surface_normals,
        center=center,
        scale=scale,
        preparation={"input": "mesh", "inside_test": "generalized winding number of the mesh (libigl)"},
    )


def prepare_shape(mesh_path: str | os.PathLike[str], config: PrepareConfig | None = None) -> PreparedShape:
    """Load one mesh, STEP file or point cloud and sample it; raises `InputError` for bad input."""
    path = Path(mesh_path)
    config = config or PrepareConfig()
    if is_point_cloud_file(path):
        from secad.data.scan import prepare_point_cloud

        return prepare_point_cloud(path, path.stem, config)
    return prepare_mesh(load_mesh(path), path.stem, config)


# ---------------------------------------------------------------------------------------------
# Many shapes: work folder, workers, resume, HDF5 assembly.


def _part_stem(path: Path) -> str:
    """A file name for a shape's part that is unique per input path and readable."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)[:80]
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    return f"{safe}-{digest}"


def _prepare_to_part(path: Path, part_dir: Path, config: PrepareConfig) -> tuple[str, str | None]:
    """Worker: prepare one shape into its part file. Returns (name, failure reason or None)."""
    stem = _part_stem(path)
    try:
        shape = prepare_shape(path, config)
    except InputError as error:
        reason = error.problem
    except Exception as error:  # a shape that breaks a library must not stop the others
        reason = f"{type(error).__name__}: {error}"
    else:
        with atomic_path(part_dir / f"{stem}.npz", suffix=".npz") as temporary:
            np.savez(temporary, name=np.array(shape.name), scale=np.array(shape.scale),
                     **{key: getattr(shape, key) for key in ARRAY_FIELDS})
        return shape.name, None
    with atomic_open(part_dir / f"{stem}.failed.json") as handle:
        json.dump({"name": path.stem, "path": str(path), "reason": reason}, handle)
    return path.stem, reason


def select_by_manifest(files: list[Path], manifest: str | os.PathLike[str], split: str) -> list[Path]:
    """Keep the files whose stem the manifest lists with the given split."""
    manifest_path = Path(manifest)
    try:
        with open(manifest_path, newline="") as handle:
            rows = list(csv.DictReader(handle))
    except OSError as error:
        raise InputError(manifest_path, f"cannot read manifest ({error.strerror})") from error
    if not rows or "name" not in rows[0] or "split" not in rows[0]:
        raise InputError(manifest_path, "manifest needs 'name' and 'split' columns")
    wanted = {row["name"] for row in rows if row["split"] == split}
    if not wanted:
        raise InputError(manifest_path, f"no rows with split '{split}'")
    return [path for path in files if path.stem in wanted]


@dataclass
class PrepareSummary:
    """What a `secad prepare` run did: the file, the shapes done, skipped and failed."""

    output: Path
    done: int
    failed: list[tuple[str, str]]
    skipped: int  # finished in an earlier, interrupted run


def _check_work_folder(part_dir: Path, config: PrepareConfig, resume: bool) -> None:
    settings = part_dir / "config.json"
    wanted = dataclasses.asdict(config)
    if part_dir.exists() and not resume:
        shutil.rmtree(part_dir)
    if part_dir.exists() and settings.exists():
        found = json.loads(settings.read_text())
        if found != wanted:
            raise SecadError(
                f"{part_dir}: an interrupted run with other settings ({found}) is here; "
                "rerun with the same settings or without --resume"
            )
    try:
        part_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        problem = f"cannot create the work folder ({error.strerror or error})"
        raise OutputError(part_dir, problem, error.errno) from error
    # A run killed mid-write leaves temporaries of its part files (and of the HDF5 file, removed by
    # the caller); nothing else writes here while this run holds the work folder.
    remove_stale_temporaries(part_dir)
    with atomic_open(settings) as handle:
        json.dump(wanted, handle)


def prepare_dataset(
    inputs: Iterable[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    config: PrepareConfig | None = None,
    *,
    workers: int = 1,
    resume: bool = False,
    manifest: str | os.PathLike[str] | None = None,
    split: str | None = None,
    progress: bool = True,
) -> PrepareSummary:
    """Prepare every shape under `inputs` into the HDF5 file `output`.

    Raises `SecadError` when the output cannot be written or when every input failed (then no HDF5
    file is left behind).
    """
    config = config or PrepareConfig()
    output = Path(output)
    files, problems = find_shape_files(list(inputs))
    for path, reason in problems:
        log.warning("%s: %s", path, reason)
    if not files:
        path, reason = problems[0] if problems else ("inputs", "nothing to prepare")
        raise InputError(path, reason)
    if manifest is not None:
        files = select_by_manifest(files, manifest, split or "train")
        if not files:
            raise InputError(manifest, f"none of the inputs is listed with split '{split}'")
    if output.exists() and output.is_dir():
        raise SecadError(f"{output}: is a folder, not an HDF5 file path")
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SecadError(f"{output}: cannot create its folder ({error.strerror})") from error
    if not os.access(output.parent, os.W_OK):
        raise SecadError(f"{output}: folder {output.parent} is not writable")
    part_dir = output.with_name(output.name + ".parts")
    _check_work_folder(part_dir, config, resume)
    remove_stale_temporaries(output.parent, output.name)

    existing = {p.name for p in part_dir.iterdir()}
    todo = [p for p in files if f"{_part_stem(p)}.npz" not in existing
            and f"{_part_stem(p)}.failed.json" not in existing]
    skipped = len(files) - len(todo)
    failures = 0
    from tqdm import tqdm

    bar = tqdm(total=len(files), initial=skipped, unit="shape", desc="prepare", disable=not progress,
               dynamic_ncols=True)
    try:
        if workers <= 1:
            results = (_prepare_to_part(path, part_dir, config) for path in todo)
            for name, reason in results:
                failures += _report(name, reason, bar, failures)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [pool.submit(_prepare_to_part, path, part_dir, config) for path in todo]
                try:
                    for future in as_completed(futures):
                        name, reason = future.result()
                        failures += _report(name, reason, bar, failures)
                except BaseException:
                    # A part that cannot be written (disk full, say) stops the run: the rest would
                    # fail the same way. Leaving the pool would otherwise wait for every queued shape.
                    for future in futures:
                        future.cancel()
                    raise
    finally:
        bar.close()

    stems = [_part_stem(p) for p in files]
    done = [s for s in stems if (part_dir / f"{s}.npz").exists()]
    failed = [(str(path), reason) for path, reason in problems]
    for stem in stems:
        failure_file = part_dir / f"{stem}.failed.json"
        if failure_file.exists():
            record = json.loads(failure_file.read_text())
            failed.append((record["name"], record["reason"]))
    if not done:
        shutil.rmtree(part_dir, ignore_errors=True)
        reasons = "; ".join(f"{name}: {reason}" for name, reason in failed[:5])
        raise SecadError(f"every input failed, no dataset written ({reasons})")
    write_hdf5(output, [part_dir / f"{s}.npz" for s in done], failed, config)
    shutil.rmtree(part_dir, ignore_errors=True)
    return PrepareSummary(output=output, done=len(done), failed=failed, skipped=skipped)


def _report(name: str, reason: str | None, bar, failures: int) -> int:  # noqa: ANN001 (tqdm)
    if reason is not None:
        log.warning("%s: %s", name, reason)
    bar.update(1)
    bar.set_postfix(failed=failures + (reason is not None))
    return int(reason is not None)


def write_hdf5(output: Path, parts: list[Path], failed: list[tuple[str, str]], config: PrepareConfig) -> None:
    """Assemble part files into the HDF5 layout, atomically."""
    with atomic_path(output, suffix=".h5") as temporary:
        try:
            _write_hdf5_file(temporary, parts, failed, config)
        except (OSError, RuntimeError) as error:
            # HDF5 reports a failed write (a full disk, a file size limit) as an OSError or RuntimeError
            # whose message carries the errno; name the output, not the temporary.
            found = re.search(r"errno = (\d+)", str(error))
            code = int(found.group(1)) if found else getattr(error, "errno", None)
            reason = os.strerror(code) if code else str(error)
            raise OutputError(output, f"could not be written ({reason})", code) from error


def _write_hdf5_file(path: Path, parts: list[Path], failed: list[tuple[str, str]], config: PrepareConfig) -> None:
    import h5py

    count = len(parts)
    resolution = config.resolution
    string = h5py.string_dtype("utf-8")
    with h5py.File(path, "w") as file:
        file.attrs["format"] = "secad-shapes"
        file.attrs["format_version"] = FORMAT_VERSION
        file.attrs["resolution"] = resolution
        file.attrs["points"] = config.points
        file.attrs["surface_points"] = config.surface_points
        file.attrs["seed"] = config.seed
        # One chunk per shape, compressed: voxels are mostly empty, and training reads whole shapes.
        layout = {
            "voxels": ((resolution,) * 3, np.uint8),
            "points": ((config.points, 3), np.float32),
            "occupancy": ((config.points,), np.uint8),
            "surface_points": ((config.surface_points, 3), np.float32),
            "surface_normals": ((config.surface_points, 3), np.float32),
            "center": ((3,), np.float64),
        }
        datasets = {
            key: file.create_dataset(key, (count, *shape), dtype=dtype, chunks=(1, *shape),
                                     compression="gzip", compression_opts=1, shuffle=True)
            for key, (shape, dtype) in layout.items()
        }
        names = file.create_dataset("names", (count,), dtype=string)
        scale = file.create_dataset("scale", (count,), dtype=np.float64)
        for index, part in enumerate(parts):
            with np.load(part) as data:
                names[index] = str(data["name"])
                scale[index] = float(data["scale"])
                for key in layout:
                    datasets[key][index] = data[key]
        # (F, 2) strings: name, reason of each shape that could not be prepared.
        failed_table = np.array([[name, reason] for name, reason in failed], dtype=object).reshape(-1, 2)
        file.create_dataset("failed", data=failed_table, dtype=string)
