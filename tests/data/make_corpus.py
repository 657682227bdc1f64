"""Write the hostile-input corpus of tests/data/hostile/ (run from anywhere: `python tests/data/make_corpus.py`).

The files are committed; this script documents how the binary ones were made and rebuilds them the
same way (fixed seeds, no timestamps). Each file is described in tests/data/README.md.
"""

from __future__ import annotations

import datetime
import io
import json
import pickle
import struct
import zipfile
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import trimesh

from secad.model.config import ModelConfig
from secad.model.network import SECADNet

HERE = Path(__file__).resolve().parent / "hostile"

# A network small enough that its weights take a few KB: one encoder layer on 4^3 voxels.
TINY = ModelConfig(num_cylinders=2, latent_dim=8, sketch_layers=2, sketch_width=8, encoder_channels=(8,),
                   voxel_resolution=4)
OTHER = ModelConfig(num_cylinders=3, latent_dim=8, sketch_layers=2, sketch_width=8, encoder_channels=(8,),
                    voxel_resolution=4)


def write(name: str, data: bytes | str) -> None:
    path = HERE / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)


def box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(1.0, 0.5, 0.25))


def obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def binary_stl(triangles: np.ndarray, claimed: int | None = None) -> bytes:
    """A binary STL of (T, 3, 3) triangles whose header claims `claimed` triangles (default: T)."""
    body = b"".join(struct.pack("<12fH", 0, 0, 0, *t.reshape(-1), 0) for t in triangles)
    count = len(triangles) if claimed is None else claimed
    return b"secad hostile corpus".ljust(80, b" ") + struct.pack("<I", count) + body


def meshes() -> None:
    mesh = box()
    triangles = mesh.vertices[mesh.faces]
    stl = binary_stl(triangles)
    write("stl_truncated.stl", stl[: len(stl) // 2])
    write("stl_huge_count_2e31.stl", binary_stl(triangles[:2], claimed=2**31))
    write("stl_huge_count_max.stl", binary_stl(triangles[:2], claimed=2**32 - 1))
    write("stl_header_only.stl", binary_stl(triangles[:0]))
    write("stl_ascii_garbage.stl", "solid broken\n facet normal what is this\n  outer loop\n   vertex 1 2\n")
    nan_triangles = triangles.copy()
    nan_triangles[0, 0, 0] = np.nan
    write("stl_binary_nan.stl", binary_stl(nan_triangles))
    write("stl_degenerate.stl", binary_stl(np.repeat(triangles[:, :1, :], 3, axis=1)))

    header = "ply\nformat ascii 1.0\nelement vertex {v}\nproperty float x\nproperty float y\nproperty float z\n" \
             "element face {f}\nproperty list uchar int vertex_indices\nend_header\n"
    body = "".join(f"{x} {y} {z}\n" for x, y, z in mesh.vertices)
    body += "".join(f"3 {a} {b} {c}\n" for a, b, c in mesh.faces)
    write("ply_ascii_huge_vertex_count.ply", header.format(v=10**12, f=12) + body)
    write("ply_ascii_huge_face_count.ply", header.format(v=8, f=10**12) + body)
    binary_header = header.replace("ascii", "binary_little_endian")
    write("ply_binary_huge_vertex_count.ply", binary_header.format(v=10**12, f=12).encode()
          + mesh.vertices.astype("<f4").tobytes())
    ply = mesh.export(file_type="ply")
    write("ply_binary_truncated.ply", ply[: len(ply) - 40])
    write("ply_garbage.ply", b"ply\n" + np.random.default_rng(1).integers(0, 256, 600, dtype=np.uint8).tobytes())
    faces_text = "".join(f"3 {a} {b} {c}\n" for a, b, c in mesh.faces[1:])
    vertices_text = "".join(f"{x} {y} {z}\n" for x, y, z in mesh.vertices)
    write("ply_face_index_out_of_range.ply", header.format(v=8, f=12) + vertices_text + "3 0 1 4000\n" + faces_text)
    write("ply_negative_face_index.ply", header.format(v=8, f=12) + vertices_text + "3 0 -5 1\n" + faces_text)

    write("obj_garbage.obj", np.random.default_rng(2).integers(0, 256, 700, dtype=np.uint8).tobytes())
    inf_vertices = mesh.vertices.copy()
    inf_vertices[3, 1] = np.inf
    write("obj_inf.obj", obj_text(inf_vertices, mesh.faces))
    write("obj_face_index_out_of_range.obj", obj_text(mesh.vertices, mesh.faces) + "f 1 2 999999999\n")
    write("obj_only_comments.obj", "# a mesh file with nothing in it\n# v 0 0 0\n\n")
    collinear = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 1, 0], [0, 2, 0]], dtype=float)
    write("obj_degenerate_collinear.obj", obj_text(collinear, np.array([[0, 1, 2], [1, 2, 3], [0, 4, 5]])))
    # Two boxes that pass through each other in one mesh: the surface intersects itself.
    other = box()
    other.apply_transform(trimesh.transformations.rotation_matrix(0.6, (0, 0, 1)))
    other.apply_translation((0.2, 0.1, 0.05))
    crossing = trimesh.util.concatenate([box(), other])
    write("obj_self_intersecting.obj", obj_text(crossing.vertices, crossing.faces))
    write("obj_open.obj", obj_text(mesh.vertices, mesh.faces[2:]))
    write("obj_inverted.obj", obj_text(mesh.vertices, mesh.faces[:, ::-1]))

    write("off_huge_count.off", "OFF\n1000000000000 1000000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    off = mesh.export(file_type="off")
    write("off_truncated.off", off[: len(off) // 2])
    write("off_bad_header.off", "OFF\nmany some none\n0 0 0\n")

    glb = mesh.export(file_type="glb")
    write("glb_truncated.glb", glb[: len(glb) // 2])
    # The right magic and version, then a total length and chunk length far beyond the file.
    write("glb_huge_chunk.glb", b"glTF" + struct.pack("<II", 2, 2**31) + struct.pack("<I", 2**31 - 20) + b"JSON"
          + b"{}" + b"\x00" * 30)
    write("gltf_bad_json.gltf", '{"asset": {"version": "2.0"}, "meshes": [ {"primitives": [')
    write("gltf_missing_buffer.gltf", json.dumps({
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"uri": "no_such_buffer.bin", "byteLength": 1000}],
        "bufferViews": [{"buffer": 0, "byteLength": 96}, {"buffer": 0, "byteOffset": 96, "byteLength": 72}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 1]},
            {"bufferView": 1, "componentType": 5125, "count": 36, "type": "SCALAR"},
        ],
    }))
    write("gltf_no_meshes.gltf", json.dumps({"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}]}))


STEP_HEADER = """ISO-10303-21;
HEADER;
FILE_DESCRIPTION(('secad hostile corpus'),'2;1');
FILE_NAME('x.step','2026-01-01T00:00:00',(''),(''),'','','');
FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));
ENDSEC;
"""


def steps() -> None:
    write("step_garbage.step", np.random.default_rng(3).integers(0, 256, 900, dtype=np.uint8).tobytes())
    write("step_empty_data.step", STEP_HEADER + "DATA;\nENDSEC;\nEND-ISO-10303-21;\n")
    write("step_header_only.stp", STEP_HEADER)
    # A real point and direction, then a line cut off in the middle of an entity.
    write("step_truncated.step", STEP_HEADER + "DATA;\n#1=CARTESIAN_POINT('',(0.,0.,0.));\n"
          "#2=DIRECTION('',(0.,0.,1.));\n#3=AXIS2_PLACEMENT_3D('',#1,#2,")
    write("step_dangling_refs.step", STEP_HEADER + "DATA;\n#1=MANIFOLD_SOLID_BREP('',#99);\n"
          "#2=ADVANCED_BREP_SHAPE_REPRESENTATION('',(#1),#98);\nENDSEC;\nEND-ISO-10303-21;\n")


def secad_h5(path: Path, **override: Any) -> None:
    """A one-shape file of the SECAD layout on a 4^3 grid, with `override` replacing or removing datasets."""
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.5, 0.5, (1, 64, 3)).astype(np.float32)
    contents: dict[str, Any] = {
        "names": np.array([b"cube"]),
        "voxels": np.zeros((1, 4, 4, 4), dtype=np.uint8),
        "points": points,
        "occupancy": (np.abs(points) < 0.25).all(axis=2).astype(np.uint8),
        "surface_points": points[:, :16],
        "surface_normals": np.tile(np.float32([0, 0, 1]), (1, 16, 1)),
        "center": np.zeros((1, 3)),
        "scale": np.ones(1),
    }
    contents["voxels"][0, 1:3, 1:3, 1:3] = 1
    contents.update(override)
    with h5py.File(path, "w", libver="latest") as file:
        for key, value in contents.items():
            if value is None:
                continue
            if callable(value):
                value(file, key)
            else:
                file.create_dataset(key, data=value)


def hdf5() -> None:
    secad_h5(HERE / "h5_ok_tiny.h5")
    secad_h5(HERE / "h5_missing_points.h5", points=None)
    secad_h5(HERE / "h5_points_two_columns.h5", points=np.zeros((1, 64, 2), dtype=np.float32))
    secad_h5(HERE / "h5_string_voxels.h5", voxels=np.array([[[[b"x"] * 4] * 4] * 4]))
    nan_points = np.full((1, 64, 3), np.nan, dtype=np.float32)
    secad_h5(HERE / "h5_nan_points.h5", points=nan_points)
    secad_h5(HERE / "h5_count_mismatch.h5", names=np.array([b"a", b"b"]))
    secad_h5(HERE / "h5_voxels_group.h5", voxels=lambda file, key: file.create_group(key))
    secad_h5(HERE / "h5_zero_shapes.h5", names=np.array([], dtype="S1"), voxels=np.zeros((0, 4, 4, 4), np.uint8),
             points=np.zeros((0, 64, 3), np.float32), occupancy=np.zeros((0, 64), np.uint8),
             surface_points=np.zeros((0, 16, 3), np.float32), surface_normals=np.zeros((0, 16, 3), np.float32),
             center=np.zeros((0, 3)), scale=np.zeros(0))
    # Datasets that claim enormous sizes but are never written, so HDF5 stores nothing for them: a few
    # KB on disk, terabytes once read.
    secad_h5(HERE / "h5_huge_voxel_grid.h5",
             voxels=lambda file, key: file.create_dataset(key, shape=(1, 8192, 8192, 8192), dtype=np.uint8,
                                                          chunks=(1, 64, 64, 64)))
    secad_h5(HERE / "h5_huge_point_count.h5",
             points=lambda file, key: file.create_dataset(key, shape=(1, 10**11, 3), dtype=np.float32,
                                                          chunks=(1, 4096, 3)),
             occupancy=lambda file, key: file.create_dataset(key, shape=(1, 10**11), dtype=np.uint8,
                                                             chunks=(1, 4096)))
    secad_h5(HERE / "h5_scale_text.h5", scale=np.array([b"big"]))
    with h5py.File(HERE / "h5_imnet_values_mismatch.h5", "w", libver="latest") as file:
        file["voxels"] = np.zeros((1, 4, 4, 4, 1), np.uint8)
        file["points_64"] = np.zeros((1, 10, 3), np.float32)
        file["values_64"] = np.zeros((1, 7, 1), np.float32)
    good = (HERE / "h5_ok_tiny.h5").read_bytes()
    write("h5_truncated.h5", good[: len(good) // 3])


class _Exploit:
    """Unpickling this calls os.system on a command that creates the file named by $SECAD_PICKLE_MARKER."""

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        import os

        return os.system, ('touch "${SECAD_PICKLE_MARKER:-/nonexistent/secad-marker}"',)


def _zip_checkpoint(data_pickle: bytes) -> bytes:
    """A torch zip checkpoint (the layout torch.save writes) whose data.pkl is the given bytes."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, content in (("archive/data.pkl", data_pickle), ("archive/byteorder", b"little"),
                              ("archive/version", b"3\n"), ("archive/.data/serialization_id", b"0" * 40)):
            info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
            archive.writestr(info, content)
    return buffer.getvalue()


def torch_bytes(payload: object) -> bytes:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def finetuned_payload(config: ModelConfig = TINY) -> dict[str, Any]:
    torch.manual_seed(0)
    network = SECADNet(config)
    return {
        "format": "secad-finetuned", "format_version": 1, "model_config": config.to_dict(),
        "latent": torch.zeros(config.latent_dim), "box_head": network.box_head.state_dict(),
        "sketch_heads": network.sketch_heads.state_dict(), "name": "tiny", "center": [0.0, 0.0, 0.0],
        "scale": 1.0, "steps": 0, "metrics": {},
    }


def checkpoints() -> None:
    torch.manual_seed(0)
    write("ckpt_ok_tiny.pt", torch_bytes({"format": "secad-checkpoint", "format_version": 1,
                                          "model_config": TINY.to_dict(), "model": SECADNet(TINY).state_dict(),
                                          "step": 0}))
    write("ckpt_other_model_state_dict.pt", torch_bytes(torch.nn.Linear(4, 2).state_dict()))
    write("ckpt_weights_of_another_config.pt", torch_bytes({
        "format": "secad-checkpoint", "format_version": 1, "model_config": TINY.to_dict(),
        "model": SECADNet(OTHER).state_dict(), "step": 0}))
    good = (HERE / "ckpt_ok_tiny.pt").read_bytes()
    write("ckpt_truncated_zip.pt", good[: len(good) // 2])
    write("ckpt_empty.pt", b"")
    write("ckpt_pickle_exploit_zip.pt", _zip_checkpoint(pickle.dumps(_Exploit(), protocol=2)))
    write("ckpt_pickle_exploit_legacy.pt", pickle.dumps(_Exploit(), protocol=2))
    write("ckpt_not_a_dict.pt", torch_bytes([1, 2, 3]))
    write("ckpt_format_version_99.pt", torch_bytes({"format": "secad-checkpoint", "format_version": 99}))
    huge = TINY.to_dict() | {"num_cylinders": 10**9, "sketch_width": 10**6}
    write("ckpt_huge_model_config.pt", torch_bytes({"format": "secad-checkpoint", "format_version": 1,
                                                    "model_config": huge, "model": {}, "step": 0}))
    write("ckpt_model_config_wrong_types.pt", torch_bytes({
        "format": "secad-checkpoint", "format_version": 1,
        "model_config": TINY.to_dict() | {"num_cylinders": "four", "encoder_channels": "abc"}, "model": {},
        "step": 0}))

    write("state_ok_tiny.pt", torch_bytes(finetuned_payload()))
    write("state_missing_keys.pt", torch_bytes({k: v for k, v in finetuned_payload().items()
                                                if k not in ("latent", "sketch_heads")}))
    write("state_latent_wrong_shape.pt", torch_bytes(finetuned_payload() | {"latent": torch.zeros(3, 3)}))
    write("state_nan_latent.pt", torch_bytes(finetuned_payload() | {"latent": torch.full((8,), float("nan"))}))
    payload = finetuned_payload()
    payload["box_head"] = {k: torch.full_like(v, float("inf")) for k, v in payload["box_head"].items()}
    write("state_inf_box_head.pt", torch_bytes(payload))
    write("state_wrong_types.pt", torch_bytes(finetuned_payload() | {"center": "origin", "steps": "many",
                                                                     "metrics": 5}))
    write("state_zero_scale.pt", torch_bytes(finetuned_payload() | {"scale": 0.0}))
    write("state_of_another_config.pt", torch_bytes(finetuned_payload(OTHER) | {"model_config": TINY.to_dict()}))


SQUARE = [{"type": "line", "start": [-0.2, -0.2], "end": [0.2, -0.2]},
          {"type": "line", "start": [0.2, -0.2], "end": [0.2, 0.2]},
          {"type": "line", "start": [0.2, 0.2], "end": [-0.2, 0.2]},
          {"type": "line", "start": [-0.2, 0.2], "end": [-0.2, -0.2]}]


def cylinder(**override: Any) -> dict[str, Any]:
    entry: dict[str, Any] = {"index": 0, "origin": [0, 0, 0], "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                             "quaternion": [1, 0, 0, 0], "half_height": 0.1,
                             "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": SQUARE}]}
    entry.update(override)
    return entry


def program(cylinders: Any, **override: Any) -> dict[str, Any]:
    document = {"format": "secad-program", "version": 1, "units": "normalized",
                "normalization": {"center": [0, 0, 0], "scale": 1.0}, "cylinders": cylinders, "boolean": "union"}
    document.update(override)
    return document


def programs() -> None:
    def dump(name: str, document: Any) -> None:
        write(name, json.dumps(document, allow_nan=True))

    dump("program_ok_square.json", program([cylinder()]))
    dump("program_missing_cylinders.json", {k: v for k, v in program([]).items() if k != "cylinders"})
    dump("program_cylinder_missing_origin.json", program([{k: v for k, v in cylinder().items() if k != "origin"}]))
    dump("program_wrong_format.json", program([cylinder()], format="something-else"))
    dump("program_cylinders_not_list.json", program({"0": cylinder()}))
    dump("program_cylinder_not_object.json", program([1, "two"]))
    dump("program_loops_not_list.json", program([cylinder(loops="square")]))
    dump("program_loop_not_object.json", program([cylinder(loops=[7])]))
    dump("program_depth_is_text.json", program([cylinder(loops=[{"depth": "0", "parent": None, "curves": SQUARE}])]))
    dump("program_origin_is_text.json", program([cylinder(origin="here")]))
    dump("program_curve_points_missing.json",
         program([cylinder(loops=[{"depth": 0, "parent": None, "curves": [{"type": "line"}]}])]))
    dump("program_absurd_1e300.json", program([cylinder(origin=[1e300, -1e300, 0], half_height=1e300)]))
    dump("program_nan.json", program([cylinder(half_height=float("nan"), origin=[float("nan"), 0, 0])]))
    dump("program_origin_nan.json", program([cylinder(origin=[0, float("nan"), 0])]))
    dump("program_origin_inf.json", program([cylinder(origin=[0, 0, float("inf")])]))
    dump("program_rotation_inf.json", program([cylinder(rotation=[[1, 0, float("-inf")], [0, 1, 0], [0, 0, 1]])]))
    dump("program_negative_radius.json", program([cylinder(loops=[{"depth": 0, "parent": None, "curves": [
        {"type": "circle", "center": [0, 0], "radius": -1.0}]}])]))
    dump("program_bspline_huge_degree.json", program([cylinder(loops=[{"depth": 0, "parent": None, "curves": [
        {"type": "bspline", "degree": 10**9, "knots": [0, 1], "multiplicities": [10**9 + 1, 10**9 + 1],
         "control_points": [[0, 0], [1, 0], [0, 1]], "periodic": False}]}])]))
    # A closed 200-gon (many curves, each a valid line): builds, slowly only if the builder is quadratic.
    angles = np.linspace(0, 2 * np.pi, 201)
    ring = [[round(0.3 * np.cos(a), 3), round(0.3 * np.sin(a), 3)] for a in angles[:-1]]
    many = [{"type": "line", "start": ring[i], "end": ring[(i + 1) % 200]} for i in range(200)]
    dump("program_200_curves.json", program([cylinder(loops=[{"depth": 0, "parent": None, "curves": many}])]))
    dump("program_hole_without_parent.json", program([cylinder(loops=[
        {"depth": 0, "parent": None, "curves": SQUARE}, {"depth": 1, "parent": 5, "curves": SQUARE}])]))
    write("program_truncated.json", json.dumps(program([cylinder()]))[:150])
    write("program_not_utf8.json", b"\xff\xfe\x00{\x00\"\x00" + bytes(range(128, 256)))
    write("program_empty.json", b"")
    dump("program_is_a_list.json", [program([cylinder()])])


def xyz_text(points: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.4f}" for v in row) + "\n" for row in points)


def binary_ply_points(points: np.ndarray, normals: np.ndarray | None = None, claimed: int | None = None) -> bytes:
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points) if claimed is None else claimed}"]
    header += [f"property float {name}" for name in names] + ["end_header"]
    table = points if normals is None else np.concatenate([points, normals], axis=1)
    return ("\n".join(header) + "\n").encode() + table.astype("<f4").tobytes()


def npy_bytes(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=allow_pickle)
    return buffer.getvalue()


def point_clouds() -> None:
    """Point clouds, all named cloud_*: the readers of secad.data.pointcloud and the checks of secad.data.scan."""
    rng = np.random.default_rng(7)
    mesh = box()
    points, faces = trimesh.sample.sample_surface(mesh, 300, seed=rng)
    normals = mesh.face_normals[faces]
    write("cloud_ok_box.xyz", xyz_text(points))
    write("cloud_ok_box_normals.ply", binary_ply_points(points, normals))
    write("cloud_too_few.ply", binary_ply_points(points[:50]))
    write("cloud_duplicates.xyz", xyz_text(np.repeat(points[:10], 30, axis=0)))
    plane = np.concatenate([rng.uniform(-1, 1, (300, 2)), np.zeros((300, 1))], axis=1)
    write("cloud_plane.xyz", xyz_text(plane))
    write("cloud_line.xyz", xyz_text(np.outer(rng.uniform(-1, 1, 300), [1.0, 2.0, -0.5])))
    nan = points.copy()
    nan[17, 1] = np.nan
    write("cloud_nan.xyz", xyz_text(nan))
    write("cloud_not_numbers.xyz", "these are words\nand not points at all\n" * 20)
    write("cloud_binary_garbage.xyz", rng.integers(0, 256, 900, dtype=np.uint8).tobytes())
    text = xyz_text(points)
    write("cloud_truncated.xyz", text[: len(text) // 2 + 7])
    write("cloud_pts_count_mismatch.pts", "1000\n" + text)
    ply = binary_ply_points(points)
    write("cloud_truncated.ply", ply[: len(ply) // 2])
    write("cloud_huge_count.ply", binary_ply_points(points[:20], claimed=10**12))
    npy = npy_bytes(points)
    write("cloud_npy_truncated.npy", npy[: len(npy) // 2])
    # A header claiming 10^12 points over 20 of them: read as claimed, it would take 24 TB.
    write("cloud_npy_huge_header.npy", _npy_claiming(points[:20], 10**12))
    write("cloud_npy_two_columns.npy", npy_bytes(points[:, :2]))
    write("cloud_npy_object.npy", npy_bytes(np.array([points[:5], "text"], dtype=object), allow_pickle=True))
    buffer = io.BytesIO()
    np.savez(buffer, a=points, b=points)
    write("cloud_npz_no_points.npz", buffer.getvalue())
    buffer = io.BytesIO()
    np.savez_compressed(buffer, points=points)
    write("cloud_npz_truncated.npz", buffer.getvalue()[: len(buffer.getvalue()) // 2])
    import laspy

    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    header.offsets = np.zeros(3)
    header.creation_date = datetime.date(2026, 1, 1)  # laspy writes today's date otherwise
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    buffer = io.BytesIO()
    las.write(buffer)
    write("cloud_ok_box.las", buffer.getvalue())
    write("cloud_las_truncated.las", buffer.getvalue()[: len(buffer.getvalue()) // 2])


def _npy_claiming(points: np.ndarray, rows: int) -> bytes:
    """An .npy file of `points` whose header claims `rows` rows."""
    header = {"descr": "<f8", "fortran_order": False, "shape": (rows, 3)}
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, header)
    return buffer.getvalue() + points.astype("<f8").tobytes()


def main() -> None:
    HERE.mkdir(parents=True, exist_ok=True)
    meshes()
    point_clouds()
    steps()
    hdf5()
    checkpoints()
    programs()
    for path in sorted(HERE.iterdir()):
        assert path.stat().st_size < 16_000, f"{path.name} is {path.stat().st_size} bytes"
    print(f"{len(list(HERE.iterdir()))} files in {HERE}")


if __name__ == "__main__":
    main()
