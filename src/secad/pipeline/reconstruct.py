"""One shape end to end: prepare -> fine-tune -> convert -> evaluate, into one model folder."""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from secad import layout
from secad.errors import InputError
from secad.layout import ENCODER_IMAGE, INPUT_IMAGE
from secad.pipeline.options import PictureConfig, RunOptions

if TYPE_CHECKING:
    from collections.abc import Callable

    import torch

    from secad.train.config import FinetuneConfig
    from secad.train.finetune import FinetunedState
    from secad.train.image_encoder import ImageWeights

log = logging.getLogger(__name__)

HDF5_SUFFIXES = (".h5", ".hdf5")
# A picture input as report.html shows it: at most this many pixels on its longer side.
SHOWN_IMAGE_SIZE = 512
# The stages report.json times, and the columns of the batch and benchmark summaries.
# "convert" includes writing the model's files; "freecad" is the FreeCAD document (FreeCAD's own time)
TIMED_STAGES = ("prepare", "finetune", "convert", "refine", "freecad", "evaluate", "total")


def voxel_surface(shape: Any, normalized: bool) -> Any:
    """The ground truth of a dataset entry, which has no mesh: the surface of its voxels (a trimesh),
    in the input's units unless `normalized`."""
    import trimesh
    from skimage.measure import marching_cubes

    resolution = shape.voxels.shape[0]
    padded = np.pad(shape.voxels.astype(np.float32), 1)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = (vertices - 1 + 0.5) / resolution - 0.5
    if not normalized:
        vertices = vertices * float(shape.scale) + np.asarray(shape.center)
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)


@dataclass
class LoadedInput:
    """A prepared input and what the refinement reads of it: the mesh or the cleaned scan it came from
    (in the input's units), or neither for an entry of a prepared dataset. A mesh that samples its
    surface (marching cubes, a remeshed scan) has both: it is read as the scan of its points."""

    shape: Any  # PreparedShape
    mesh: Any = None  # trimesh.Trimesh
    scan: Any = None  # secad.data.scan.Scan


def load_input(input_path: Path, index: int | None = None, name: str | None = None) -> LoadedInput:
    """A mesh, STEP or point-cloud file prepared as `secad prepare` does, or one entry of a prepared
    .h5 file (by `index` or `name`)."""
    if input_path.suffix.lower() in HDF5_SUFFIXES:
        from secad.data.dataset import read_shape

        return LoadedInput(read_shape(input_path, index=index, name=name))
    if index is not None or name is not None:
        raise InputError(input_path, "--index and --name select an entry of a prepared .h5 file, not of a mesh")
    from secad.data.pointcloud import is_point_cloud_file
    from secad.data.prepare import PrepareConfig, prepare_mesh
    from secad.data.shape import shape_seed

    config = PrepareConfig()
    if is_point_cloud_file(input_path):
        from secad.data.scan import load_scan, prepare_scan

        scan = load_scan(input_path, seed=shape_seed(input_path.stem, config.seed))
        return LoadedInput(prepare_scan(scan, input_path.stem, config), scan=scan)
    from secad.data.mesh import load_mesh
    from secad.data.scan import mesh_surface_scan, prepare_scan, samples_its_surface

    mesh = load_mesh(input_path)
    if samples_its_surface(mesh):
        # a staircase of facets has no faces of the part's own: its points are the evidence, as a scan's
        scan = mesh_surface_scan(mesh, input_path, seed=shape_seed(input_path.stem, config.seed))
        return LoadedInput(prepare_scan(scan, input_path.stem, config), mesh=mesh, scan=scan)
    return LoadedInput(prepare_mesh(mesh, input_path.stem, config), mesh=mesh)


def refinement_surface(loaded: LoadedInput, scan_surface: Any = None) -> Any:
    """The input as the refinement reads it (secad.cad.refine.surface.Surface), in normalized units:
    the mesh; for a scan, its oriented points, the surface of its winding number for sections and the
    scan's own inside test (read as `scan_surface`, a ScanSurfaceConfig, says; its defaults when None);
    for a dataset entry, the surface of its voxels."""
    import trimesh

    from secad.cad.refine.scan_surface import ScanSurface
    from secad.cad.refine.surface import MeshSurface
    from secad.data import geometry

    shape = loaded.shape
    center, scale = np.asarray(shape.center, dtype=np.float64), float(shape.scale)
    if loaded.scan is not None:
        from secad.data.scan_sampling import scan_surface_mesh, scan_surface_resolution

        unit = loaded.scan.normalized(center, scale)
        spacing = float(np.sqrt(np.median(unit.areas)))
        resolution = max(spacing, 1.0 / scan_surface_resolution(unit))
        return ScanSurface(scan_surface_mesh(unit), unit.points, unit.normals, unit.areas, unit.inside, resolution,
                           scan_surface, unit.measured, unit.noise)
    if loaded.mesh is not None:
        vertices = (np.asarray(loaded.mesh.vertices, dtype=np.float64) - center) / scale
        mesh = trimesh.Trimesh(vertices, np.asarray(loaded.mesh.faces), process=False)
    else:
        mesh = voxel_surface(shape, normalized=True)
    return MeshSurface(mesh, inside=lambda points: geometry.inside(mesh, points))


def convert_state(state: Any, options: RunOptions) -> Any:
    """The paper's CAD conversion of a fine-tuned state (a ConversionResult). When it is to be refined,
    in normalized units (the refinement's) and not yet built (a refined program replaces it)."""
    from secad.cad.convert import convert_field
    from secad.train.finetune import shape_field

    if options.refine.mode == "none":
        return convert_field(shape_field(state), options.convert)
    return convert_field(shape_field(state), dataclasses.replace(options.convert, normalized=True), build=False)


def conversion(state: Any, options: RunOptions, loaded: LoadedInput | None = None) -> tuple[Any, dict[str, Any]]:
    """A fine-tuned state converted to CAD and refined against the input when it is known
    (`refine_conversion`): the ConversionResult in the output's units and the refinement's report."""
    refining = loaded is not None and options.refine.mode != "none"
    surface = refinement_surface(loaded, options.refine.scan_surface) if refining else None
    return refine_conversion(convert_state(state, options), surface, options)


def refine_conversion(result: Any, surface: Any, options: RunOptions) -> tuple[Any, dict[str, Any]]:
    """The conversion with its program refined from the input (secad.cad.refine), in the output's units
    and built, and report.json's "refinement". Without a surface (nothing to refine against) or when the
    refinement does not fit better, the network's program, built."""
    from secad.cad.convert import build_conversion
    from secad.cad.refine.refine import in_input_units, refine_program
    from secad.cad.solid import build_solid

    if options.refine.mode == "none":
        return result, {"mode": "none"}

    def in_output_units(program: dict[str, Any]) -> dict[str, Any]:
        return program if options.convert.normalized else in_input_units(program)

    entry: dict[str, Any] = {"mode": options.refine.mode, "applied": False, "kept_network_because": "no input"}
    if surface is not None:
        refined = refine_program(result.program, surface, options.refine,
                                 units="normalized" if options.convert.normalized else "input")
        entry = {"mode": options.refine.mode, **refined.report}
        if entry.get("applied"):
            # the refinement built and checked the solid in the output's units (a valid one, as applied).
            # The learned SDF under a refined sketch would show the network's sketch, not this one:
            # the sketch drawings are drawn from the curves alone.
            return dataclasses.replace(result, program=in_output_units(refined.program), built=refined.solid,
                                       sketches={}, config=options.convert), entry
    network = build_conversion(result)
    if options.convert.normalized:
        return dataclasses.replace(network, config=options.convert), entry
    program = in_input_units(network.program)
    return dataclasses.replace(network, program=program, built=build_solid(program), config=options.convert), entry


def network_metrics(network: Any, ground_truth: Any, options: RunOptions, scan: Any = None) -> dict[str, Any] | None:
    """The metrics of the network's own conversion (what `--refine none` would have written), scored
    from its triangulation (against `scan`, the cleaned input, where the ground truth is its point
    cloud); None when it gives no valid solid."""
    from secad.cad import exporters
    from secad.cad.convert import build_conversion
    from secad.cad.refine.refine import in_input_units
    from secad.cad.solid import build_solid
    from secad.eval.metrics import evaluate

    built = build_conversion(network)
    program = built.program if options.convert.normalized else in_input_units(built.program)
    solid = build_solid(program)
    if not solid.valid:
        return None
    size = float(program["normalization"]["scale"]) if program["units"] == "input" else 1.0
    mesh = exporters.tessellate(solid.shape, options.convert.mesh_tolerance * size)
    return evaluate(mesh, ground_truth, program=program, pred_normalized=options.convert.normalized, scan=scan)


def settled_without_finetune(refinement: dict[str, Any], config: FinetuneConfig, scan: bool) -> tuple[bool, str]:
    """Whether the refined model of the pre-trained network's proposal is the model, so that no
    fine-tune can change it (FinetuneConfig.when, settled_fit), and why or why not, for report.json."""
    if not refinement.get("applied"):
        return False, f"the refinement was not applied: {refinement.get('kept_network_because', 'unknown')}"
    # A kept cylinder profiled by the input's section has the input's edges; only its extent and which
    # parts of the section it takes are the network's, and the fit below judges those.
    kept = [entry for entry in refinement.get("cylinders", []) if entry.get("kept")]
    drawn = [str(entry["index"]) for entry in kept if entry.get("profile_source") != "section"]
    if drawn:
        which = f"sketch of cylinder {drawn[0]}" if len(drawn) == 1 else f"sketches of cylinders {', '.join(drawn)}"
        return False, f"the refined model keeps the network's own {which}"
    fits = refinement["fit_after"]
    if scan:
        fit, bar, samples = float(fits["iou"]), config.settled_scan_fit, "the scan's occupancy samples"
    else:
        fit, bar, samples = float(fits["uniform_iou"]), config.settled_fit, "uniform samples"
    if fit < bar:
        return False, f"the refined model fits {samples} with IoU {fit:.4f} < {bar}"
    if kept:
        plural = "s" if len(kept) > 1 else ""
        names = ", ".join(str(entry["index"]) for entry in kept)
        keeps = f"keeps network cylinder{plural} {names} only with the input's sections as profile{plural}"
    else:
        keeps = "keeps no network cylinder"
    return True, f"the refined proposal {keeps} and fits {samples} with IoU {fit:.4f} >= {bar}"


def always_finetuned_because(options: RunOptions, pretrained: bool, refined: bool) -> str:
    """Why a reconstruction fine-tunes without first refining the pre-trained proposal."""
    if options.finetune.when == "always":
        return "fine-tuning every shape (when: always)"
    if not pretrained:
        return "no pre-trained weights: the initialization proposes nothing"
    if not refined:
        return "no refinement: the network's own conversion is the model"
    return f"{options.finetune.steps} fine-tune steps were asked for"


def write_conversion(
    result: Any,
    out_dir: str | Path,
    options: RunOptions,
    *,
    state: Any,
    report_extra: dict[str, Any] | None = None,
    before_commit: Any = None,
) -> dict[str, Any]:
    """The model folder of a conversion: the CAD files (secad.cad.outputs), mc.obj of the learned field,
    and the fine-tuned state it came from (so that the folder can be converted, edited or interpolated
    again without fine-tuning); returns the report."""
    from secad.cad.convert import write_outputs
    from secad.pipeline.field_mesh import write_field_mesh
    from secad.train.finetune import save_finetuned

    normalized = options.convert.normalized
    units_factor = 1.0 if normalized else float(result.field.scale)
    units_shift = np.zeros(3) if normalized else np.asarray(result.field.center, dtype=np.float64)

    def add_field_files(folder: Path, report: dict[str, Any]) -> None:
        started = time.perf_counter()
        report["marching_cubes"] = None
        if options.field_mesh.resolution > 0 and result.field.occupancy is not None:
            report["marching_cubes"] = write_field_mesh(
                result,
                folder / layout.FIELD_MESH,
                options.field_mesh,
                eta=state.model_config.eta,
                phi=state.model_config.phi,
                units_factor=units_factor,
                units_shift=units_shift,
            )
            if "faces" in report["marching_cubes"]:
                report["files"].append(layout.FIELD_MESH)
        report["convert_stages"]["marching_cubes"] = round(time.perf_counter() - started, 4)
        save_finetuned(state, folder / layout.STATE)
        report["files"].append(layout.STATE)
        if before_commit is not None:
            before_commit(folder, report)

    extra = {"field_mesh_config": dataclasses.asdict(options.field_mesh), **(report_extra or {})}
    return write_outputs(result, out_dir, report_extra=extra, before_commit=add_field_files)


def reconstruct(
    input_path: str | Path,
    out_dir: str | Path,
    options: RunOptions | None = None,
    *,
    index: int | None = None,
    name: str | None = None,
    progress: bool = False,
    report_assets: Path | None = None,
    compare_network: bool = False,
    mask: str | Path | None = None,
) -> dict[str, Any]:
    """Reconstruct one mesh (or one entry of a prepared .h5 file, by `index` or `name`, or a picture,
    with its `mask` when it has one: `reconstruct_image`) as a CAD model in `out_dir`, with
    report.html; returns the report, which is also out_dir/report.json.
    `report_assets`: a folder whose copy of the viewer's scripts the page shares (a batch's) instead
    of holding its own. `compare_network`: also score the paper's conversion of the network's
    sketches, unrefined, into report.json's "network_metrics" (the benchmark shows both)."""
    from secad.atomic import check_writable
    from secad.data.images import is_image_file
    from secad.eval.metrics import evaluate
    from secad.eval.report import write_report
    from secad.model.network import resolve_impl, resolve_precision, select_device
    from secad.train.finetune import finetune_shape
    from secad.train.weights import resolve_weights

    options = options or RunOptions()
    input_path = Path(input_path)
    if not input_path.exists():
        raise InputError(input_path, "no such file")
    if is_image_file(input_path):
        if index is not None or name is not None:
            raise InputError(input_path, "--index and --name select an entry of a prepared .h5 file, not of a picture")
        return reconstruct_image(input_path, out_dir, options, mask=mask, report_assets=report_assets)
    if mask is not None:
        raise InputError(input_path, "--mask tells the part from the background of a picture, not of a mesh")
    weights = resolve_weights(options.weights)
    # Before minutes of fine-tuning, not after: an output folder that cannot be written (read-only, not
    # a folder) is an error now. A disk that fills up meanwhile still fails the write, leaving nothing.
    check_writable(out_dir)

    timings: dict[str, float] = {}
    total_started = time.perf_counter()
    started = time.perf_counter()
    is_dataset = input_path.suffix.lower() in HDF5_SUFFIXES
    loaded = load_input(input_path, index, name)
    shape = loaded.shape
    timings["prepare"] = time.perf_counter() - started

    started = time.perf_counter()
    surface = refinement_surface(loaded, options.refine.scan_surface) if options.refine.mode != "none" else None
    timings["refine"] = time.perf_counter() - started
    timings["finetune"] = timings["convert"] = 0.0

    def fit_and_refine(config: Any) -> tuple[Any, Any, Any, dict[str, Any]]:
        started = time.perf_counter()
        state = finetune_shape(shape, weights, config, progress=progress)
        timings["finetune"] += time.perf_counter() - started
        started = time.perf_counter()
        network = convert_state(state, options)
        timings["convert"] += time.perf_counter() - started
        started = time.perf_counter()
        result, refinement = refine_conversion(network, surface, options)
        timings["refine"] += time.perf_counter() - started
        return state, network, result, refinement

    pretrained = weights is not None
    # how the refined model of the pre-trained proposal fitted, beside the decision it led to
    proposal_fit: dict[str, Any] | None = None
    if options.finetune.only_when_needed(pretrained, refined=surface is not None):
        proposal = dataclasses.replace(options.finetune, steps=0, weighting="balanced")
        state, network, result, refinement = fit_and_refine(proposal)
        settled, because = settled_without_finetune(refinement, options.finetune, scan=loaded.scan is not None)
        proposal_fit = {"applied": bool(refinement.get("applied")), **refinement.get("fit_after", {})}
    else:
        settled, because = False, always_finetuned_because(options, pretrained, refined=surface is not None)
    if not settled:
        state, network, result, refinement = fit_and_refine(options.finetune)

    def evaluate_and_time(folder: Path, report: dict[str, Any]) -> None:
        evaluate_started = time.perf_counter()
        report["metrics"] = None
        if result.valid:
            ground_truth = voxel_surface(shape, options.convert.normalized) if is_dataset else input_path
            report["metrics"] = evaluate(
                folder / layout.MODEL_STEP,
                ground_truth,
                program=result.program,
                pred_normalized=options.convert.normalized,
                scan=loaded.scan,
            )
            if is_dataset:
                report["metrics_note"] = "ground truth: the surface of the entry's voxels"
        else:
            report["metrics_note"] = "not evaluated: no valid solid"
        timings["evaluate"] = time.perf_counter() - evaluate_started
        comparison_seconds = 0.0
        if result.valid and compare_network and refinement.get("applied"):
            # the benchmark's score of the network's own conversion: built and evaluated for the
            # comparison only, so its seconds are kept apart from the reconstruction's
            comparison_started = time.perf_counter()
            report["network_metrics"] = network_metrics(network, ground_truth, options, loaded.scan)
            comparison_seconds = time.perf_counter() - comparison_started
            report["network_metrics_seconds"] = round(comparison_seconds, 3)
        writing = ("export", "sketch_files", "marching_cubes")
        timings["convert"] += sum(report["convert_stages"].get(stage, 0.0) for stage in writing)
        timings["freecad"] = report["convert_stages"].get("freecad", 0.0)
        timings["total"] = time.perf_counter() - total_started - comparison_seconds
        report["timings"] = {key: round(value, 3) for key, value in timings.items()}
        device = select_device()
        report["finetune"] = {
            "fine_tuned": not settled,
            "because": because,
            "proposal_fit": proposal_fit,
            "steps": state.steps,
            "weights": str(weights) if weights else None,
            "weighting": options.finetune.weighting_for(pretrained=weights is not None),
            "impl": resolve_impl(options.finetune.impl, device),
            "precision": resolve_precision(options.finetune.precision, device),
            **state.metrics,
        }

    report_extra: dict[str, Any] = {"name": shape.name, "input": str(input_path.resolve())}
    if is_dataset:
        report_extra["input_entry"] = shape.name
    if shape.preparation is not None:
        report_extra["preparation"] = shape.preparation
    report_extra["refinement"] = refinement
    report = write_conversion(
        result, out_dir, options, state=state, report_extra=report_extra, before_commit=evaluate_and_time
    )
    write_report(out_dir, input_mesh=None if is_dataset else input_path, shared_assets=report_assets)
    return report


def decoded_towards_training_shapes(
    latent: torch.Tensor,
    weights: ImageWeights,
    decoded: Callable[[torch.Tensor], tuple[FinetunedState, Any]],
    config: PictureConfig,
    unbuilt: tuple[FinetunedState, Any],
) -> tuple[FinetunedState, Any, dict[str, Any]]:
    """A picture's code that decoded to no solid, moved towards the nearest training shapes' codes as
    `config` (PictureConfig) says: the first (state, conversion) that builds a valid solid, or `unbuilt`
    when none does, and what report.json's image_encoder.code says of it."""
    tried = 0
    for name, distance, code in weights.nearest_training_codes(latent, config.neighbours):
        for share in config.shares:
            tried += 1
            state, result = decoded((1.0 - share) * latent + share * code)
            if result.valid:
                return state, result, {
                    "source": "moved towards a training shape's code: the picture's own decoded to no solid",
                    "training_shape": name, "distance": round(distance, 4), "share": share, "codes_tried": tried,
                }
    because = ("no training code decoded to a solid" if tried else
               "the image-encoder weights hold no training codes" if weights.training_codes is None else
               "moving towards training codes is switched off (neighbours 0)")
    return *unbuilt, {"source": "picture", "decoded_to_no_solid": True, "codes_tried": tried, "because": because}


def reconstruct_image(
    input_path: Path,
    out_dir: str | Path,
    options: RunOptions,
    *,
    mask: str | Path | None = None,
    report_assets: Path | None = None,
) -> dict[str, Any]:
    """Reconstruct a PNG or JPEG picture of a part into `out_dir`; returns the report, which is also
    out_dir/report.json.

    A picture has no 3D evidence: nothing refines the network's extrusions or fine-tunes its code (the
    learned prior is the whole model), and there is no ground truth to score it against. The image
    encoder (secad.train.image_encoder) gives the shape code that the voxel network's heads decode; the
    model is in the normalized units (the part's largest extent 1): a picture has no scale.
    """
    import torch
    from PIL import Image

    from secad.atomic import check_writable
    from secad.data.images import frame_image, read_image
    from secad.eval.report import write_report
    from secad.train.finetune import FinetunedState
    from secad.train.image_encoder import read_image_weights
    from secad.train.weights import resolve_image_weights

    check_writable(out_dir)
    timings: dict[str, float] = {}
    total_started = started = time.perf_counter()
    weights_path = resolve_image_weights(options.image_weights)
    grey, part = read_image(input_path, mask)
    weights = read_image_weights(weights_path)
    framing = weights.framing
    framed = frame_image(grey, part, weights.encoder.config.image_size, framing["fill"], framing["background"])
    timings["prepare"] = time.perf_counter() - started

    started = time.perf_counter()
    # nothing to refine against; the model in the normalized units the network draws in
    unrefined = dataclasses.replace(options, refine=dataclasses.replace(options.refine, mode="none"),
                                    convert=dataclasses.replace(options.convert, normalized=True))

    def decoded(code: torch.Tensor) -> tuple[FinetunedState, Any]:
        state = FinetunedState(model_config=weights.model_config, latent=code.detach().clone(),
                               box_head=weights.box_head, sketch_heads=weights.sketch_heads, name=input_path.stem,
                               center=np.zeros(3), scale=1.0, metrics={})
        return state, refine_conversion(convert_state(state, unrefined), None, unrefined)[0]

    latent = weights.encode(framed)
    state, result = decoded(latent)
    code_source: dict[str, Any] = {"source": "picture"}
    if not result.valid:
        state, result, code_source = decoded_towards_training_shapes(latent, weights, decoded, options.picture,
                                                                     (state, result))
    timings["finetune"] = timings["refine"] = 0.0
    timings["convert"] = time.perf_counter() - started

    def finish(folder: Path, report: dict[str, Any]) -> None:
        shown = Image.fromarray(np.rint(grey * 255).astype(np.uint8), mode="L")
        shown.thumbnail((SHOWN_IMAGE_SIZE, SHOWN_IMAGE_SIZE))
        shown.save(folder / INPUT_IMAGE)
        Image.fromarray(np.rint(np.clip(framed, 0, 1) * 255).astype(np.uint8), mode="L").save(folder / ENCODER_IMAGE)
        report["files"].extend([INPUT_IMAGE, ENCODER_IMAGE])
        report["metrics"] = None
        report["metrics_note"] = "not evaluated: a picture has no 3D ground truth to score the model against"
        writing = ("export", "sketch_files", "marching_cubes")
        timings["convert"] += sum(report["convert_stages"].get(stage, 0.0) for stage in writing)
        timings["freecad"] = report["convert_stages"].get("freecad", 0.0)
        timings["evaluate"] = 0.0
        timings["total"] = time.perf_counter() - total_started
        report["timings"] = {key: round(value, 3) for key, value in timings.items()}

    report_extra: dict[str, Any] = {
        "name": input_path.stem,
        "input": str(input_path.resolve()),
        "input_kind": "image",
        "image": {
            "size": [int(grey.shape[1]), int(grey.shape[0])],
            "part_pixels": int(part.sum()),
            "mask": str(Path(mask).resolve()) if mask is not None else None,
            "encoder_input": ENCODER_IMAGE,
            "framing": framing,
            "units": "normalized: the part's largest extent is 1 (a picture has no scale)",
        },
        "image_encoder": {
            "weights": str(weights_path),
            "step": weights.step,
            "voxel_weights": weights.voxel_weights,
            "voxel_weights_sha256": weights.voxel_weights_sha256,
            "latent_norm": round(float(torch.linalg.vector_norm(latent)), 4),
            "code": code_source,
        },
        "refinement": {"mode": "none", "applied": False,
                       "kept_network_because": "a picture has no 3D input to refine against"},
        "finetune": {"fine_tuned": False, "because": "a picture has no 3D samples to fine-tune on", "steps": 0},
    }
    report = write_conversion(result, out_dir, unrefined, state=state, report_extra=report_extra,
                              before_commit=finish)
    write_report(out_dir, shared_assets=report_assets)
    return report
