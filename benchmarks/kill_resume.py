"""Kill tests of `secad prepare --resume` and of `secad reconstruct` over many shapes.

    python benchmarks/kill_resume.py [--kills 5] [--seed 0] [--only prepare|reconstruct] [--work DIR]

For each command: a run that is never interrupted gives the reference. A second run into another
output is SIGKILLed (with any worker processes) at random moments, `--kills` times, each time after a
random number of shapes have finished plus a random part of the next one, and started again (prepare
with `--resume`; reconstruct resumes by itself) until it completes. Its outputs must then be complete
and identical to the reference's:

- prepare: the HDF5 file's datasets and attributes bit for bit, and no work folder or temporary left.
- reconstruct: the same shape folders and failure records, every file in each folder byte for byte,
  except what records when it was made: report.json is compared without its timings (`timings`,
  `convert_stages`, FreeCAD's and the refinement's seconds), report.html not at all (it shows those
  timings), model.step without its header's FILE_NAME line (a time stamp), sketches/*.dxf by their
  ENTITIES section (the header holds creation times and random GUIDs), model.FCStd member by member
  without what Document.xml records of the FreeCAD session (dates, saved path, UUID, object ids);
  summary.csv without its seconds columns; no temporary left.

Before comparing, the reference itself is checked to be deterministic where it matters: reconstruct of
the same shape with the same seed gives the same program.json (fine-tuning is seeded).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import random
import re
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kill_common import Watched, format_table, leftover_temporaries, run_secad  # noqa: E402

TIMEOUT = 1200.0
# Few fine-tune steps and coarse grids: the kill test is about the files, not the model's quality.
RECONSTRUCT_OPTIONS = ("--steps", "2", "--grid", "16", "--mc-resolution", "16")


# ---------------------------------------------------------------------------------------------
# Inputs


def write_meshes(folder: Path, count: int, seed: int = 0, broken: bool = True) -> Path:
    """`count` small meshes of random proportions (boxes, cylinders, L-shapes), and one broken file, first
    in the folder's order, so that the last shape, the one a late kill interrupts, is real work."""
    import trimesh

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for index in range(count):
        kind = index % 3
        size = rng.uniform(0.3, 1.0, 3)
        if kind == 0:
            mesh = trimesh.creation.box(size)
        elif kind == 1:
            mesh = trimesh.creation.cylinder(radius=size[0] / 2, height=size[2], sections=32)
        else:
            leg = trimesh.creation.box([size[0], size[1] / 3, size[2] / 3])
            other = trimesh.creation.box([size[0] / 3, size[1], size[2] / 3])
            mesh = trimesh.util.concatenate([leg, other.apply_translation([size[0] / 3, size[1] / 3, 0])])
        mesh.export(folder / f"shape_{index:02d}.ply")
    if broken:
        (folder / "aa_broken.stl").write_bytes(b"not a mesh")
    return folder


# ---------------------------------------------------------------------------------------------
# Comparisons


def compare_hdf5(reference: Path, candidate: Path) -> list[str]:
    """Differences between two HDF5 files: datasets (dtype, shape, bytes) and attributes."""
    import h5py

    differences: list[str] = []
    with h5py.File(reference, "r") as first, h5py.File(candidate, "r") as second:
        if sorted(first.keys()) != sorted(second.keys()):
            return [f"datasets {sorted(first.keys())} != {sorted(second.keys())}"]
        if dict(first.attrs) != dict(second.attrs):
            differences.append(f"attributes {dict(first.attrs)} != {dict(second.attrs)}")
        for key in first:
            a, b = first[key][()], second[key][()]
            if a.dtype != b.dtype or a.shape != b.shape:
                differences.append(f"{key}: {a.dtype}{a.shape} != {b.dtype}{b.shape}")
            elif a.dtype.kind == "O":
                if a.tolist() != b.tolist():
                    differences.append(f"{key}: different values")
            elif a.tobytes() != b.tobytes():
                differences.append(f"{key}: different bytes")
    return differences


def _without_timings(text: bytes) -> object:
    report = json.loads(text)
    for key in ("timings", "convert_stages"):
        report.pop(key, None)
    for key in ("seconds", "stages"):
        (report.get("freecad") or {}).pop(key, None)
    (report.get("refinement") or {}).pop("timings", None)
    return report


# What Document.xml records of the session that saved it: dates, the path it was saved to, a random
# UUID, and object ids that count on from what FreeCAD created at start-up.
_FREECAD_SESSION = re.compile(
    rb'(name="(CreationDate|LastModifiedDate|FileName|Uid)"[^>]*>\s*<(String|Uuid) value=")[^"]*"|\bid="[0-9]+"'
)


def _freecad_document(data: bytes) -> object:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    members["Document.xml"] = _FREECAD_SESSION.sub(rb"\1", members.get("Document.xml", b""))
    return members


def _step_without_time_stamp(text: bytes) -> bytes:
    return b"\n".join(line for line in text.splitlines() if not line.startswith(b"FILE_NAME("))


def _dxf_entities(text: bytes) -> bytes:
    lines = [line.strip() for line in text.splitlines()]
    starts = [i for i in range(len(lines) - 1) if lines[i] == b"2" and lines[i + 1] == b"ENTITIES"]
    if not starts:
        return text
    start = starts[0]
    end = next((i for i in range(start, len(lines)) if lines[i].strip() == b"ENDSEC"), len(lines))
    return b"\n".join(lines[start:end])


# How each file of a shape folder is compared; None: not compared (see the module docstring).
FILE_RULES: dict[str, Callable[[bytes], object] | None] = {
    "report.json": _without_timings,
    "report.html": None,
    "model.step": _step_without_time_stamp,
    "model.FCStd": _freecad_document,
    ".dxf": _dxf_entities,
}


def _rule(name: str) -> Callable[[bytes], object] | None | bool:
    if name in FILE_RULES:
        return FILE_RULES[name]
    suffix = Path(name).suffix
    return FILE_RULES[suffix] if suffix in FILE_RULES else True


def _files(folder: Path) -> list[str]:
    return sorted(str(path.relative_to(folder)) for path in folder.rglob("*") if path.is_file())


def _summary_without_seconds(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return [{k: v for k, v in row.items() if not k.endswith("_s")} for row in csv.DictReader(handle)]


def compare_batches(reference: Path, candidate: Path) -> list[str]:
    """Differences between two `secad reconstruct` batch folders, by the rules of the module docstring."""
    differences: list[str] = []
    leftovers = leftover_temporaries(candidate)
    if leftovers:
        differences.append(f"temporaries left: {[str(p) for p in leftovers]}")
    first = sorted(p.name for p in reference.iterdir())
    second = sorted(p.name for p in candidate.iterdir() if p not in leftovers)
    if first != second:
        differences.append(f"entries {first} != {second}")
    for name in sorted(set(first) & set(second)):
        a, b = reference / name, candidate / name
        if name == "summary.csv":
            if _summary_without_seconds(a) != _summary_without_seconds(b):
                differences.append("summary.csv: different rows (seconds aside)")
        elif name.endswith(".failed.json"):
            if json.loads(a.read_bytes())["reason"] != json.loads(b.read_bytes())["reason"]:
                differences.append(f"{name}: different reasons")
        elif a.is_file():
            if a.read_bytes() != b.read_bytes():
                differences.append(f"{name}: different bytes")
        else:
            if _files(a) != _files(b):
                differences.append(f"{name}/: files {_files(a)} != {_files(b)}")
            for relative in sorted(set(_files(a)) & set(_files(b))):
                rule = _rule(relative)
                if rule is None:
                    continue
                left, right = (a / relative).read_bytes(), (b / relative).read_bytes()
                if rule is True:
                    same = left == right
                else:
                    same = rule(left) == rule(right)  # type: ignore[operator]
                if not same:
                    differences.append(f"{name}/{relative}: different")
    return differences


# ---------------------------------------------------------------------------------------------
# The kill loops


@dataclass
class KillResumeResult:
    command: str
    shapes: int
    kills: list[tuple[int, int, float]] = field(default_factory=list)  # (finished before, finished after, s)
    differences: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.differences and not self.problems

    def table(self) -> str:
        rows = [(i + 1, before, after, f"{seconds:.1f}") for i, (before, after, seconds) in enumerate(self.kills)]
        lines = [
            f"## {self.command}: {self.shapes} shapes, {len(self.kills)} kills",
            "",
            format_table(("kill", "shapes done before", "shapes done after the kill", "s"), rows),
            "",
            f"outputs identical to the uninterrupted run: {'yes' if not self.differences else 'NO'}; "
            f"{self.seconds:.0f} s in all.",
            "PASSED" if self.passed else "FAILED: " + "; ".join(self.problems + self.differences),
        ]
        return "\n".join(lines)


def kill_loop(
    command: Callable[[int], list[str]],
    finished: Callable[[], int],
    total: int,
    kills: int,
    rng: random.Random,
    result: KillResumeResult,
) -> None:
    """Start `command(round)` and SIGKILL it once 0 or 1 more shapes have `finished`, plus a random part
    of one shape's time, `kills` times (or until it completes first); then run it to its end."""
    shape_seconds = 1.0  # the time between two finished shapes, refined from the runs
    for number in range(kills):
        before = finished()
        if before >= total:
            break
        started = time.perf_counter()
        watched = Watched(command(number))
        target = before + rng.randint(0, min(1, total - 1 - before))
        count, changed, gaps = before, None, []
        while watched.running and count < target:
            time.sleep(0.005)
            now = finished()
            if now > count:
                moment = time.perf_counter()
                if changed is not None:  # the first gap holds the start-up as well
                    gaps.append((moment - changed) / (now - count))
                count, changed = now, moment
        if gaps:
            shape_seconds = sorted(gaps)[len(gaps) // 2]
        time.sleep(rng.uniform(0.0, shape_seconds))
        interrupted = watched.running
        watched.kill()
        if not interrupted:
            break  # it completed before the kill landed: nothing left to interrupt
        result.kills.append((before, finished(), time.perf_counter() - started))
    code, _, stderr = run_secad(command(kills), TIMEOUT)
    if code != 0:
        result.problems.append(f"the resumed run to the end failed ({code}): {stderr[-400:]}")


def run_prepare_kill(work: Path, *, kills: int = 5, shapes: int = 12, seed: int = 0) -> KillResumeResult:
    started = time.perf_counter()
    rng = random.Random(seed)
    inputs = write_meshes(work / "meshes", shapes, seed)
    result = KillResumeResult("secad prepare --resume", shapes + 1)
    reference = work / "reference.h5"
    code, _, stderr = run_secad(["prepare", str(inputs), "-o", str(reference), "--no-progress"], TIMEOUT)
    if code != 0:
        result.problems.append(f"the uninterrupted run failed: {stderr[-400:]}")
        return result
    output = work / "killed" / "out.h5"
    parts = output.with_name(output.name + ".parts")

    def finished() -> int:
        if output.is_file():
            return shapes + 1
        return sum(1 for p in parts.glob("*") if p.name.endswith((".npz", ".failed.json"))) if parts.is_dir() else 0

    def command(number: int) -> list[str]:
        return ["prepare", str(inputs), "-o", str(output), "--no-progress", *(["--resume"] if number else [])]

    kill_loop(command, finished, shapes + 1, kills, rng, result)
    if not output.is_file():
        result.problems.append(f"{output} was not written")
    else:
        result.differences += compare_hdf5(reference, output)
    if parts.exists():
        result.problems.append(f"{parts} was left behind")
    leftovers = leftover_temporaries(output.parent)
    if leftovers:
        result.problems.append(f"temporaries left: {[str(p) for p in leftovers]}")
    result.seconds = time.perf_counter() - started
    return result


def finished_shapes(out_dir: Path) -> int:
    """Shapes of a batch folder that have finished: complete folders and failure records."""
    if not out_dir.is_dir():
        return 0
    folders = sum(1 for p in out_dir.iterdir() if (p / "report.json").is_file())
    return folders + sum(1 for _ in out_dir.glob("*.failed.json"))


def check_deterministic(inputs: Path, work: Path) -> list[str]:
    """Reconstruct the first mesh twice: the same program.json (and the same deterministic files)?"""
    mesh = sorted(inputs.glob("*.ply"))[0]
    folders = []
    for attempt in ("first", "second"):
        folder = work / f"determinism_{attempt}"
        code, _, stderr = run_secad(["reconstruct", str(mesh), "-o", str(folder), *RECONSTRUCT_OPTIONS], TIMEOUT)
        if not (folder / "program.json").is_file():
            return [f"reconstruct of {mesh} failed ({code}): {stderr[-400:]}"]
        folders.append(folder)
    if (folders[0] / "program.json").read_bytes() != (folders[1] / "program.json").read_bytes():
        return ["reconstruct is not deterministic: two runs of one shape gave different program.json"]
    return []


def run_reconstruct_kill(
    work: Path, *, kills: int = 5, shapes: int = 5, seed: int = 0, workers: int = 1
) -> KillResumeResult:
    started = time.perf_counter()
    rng = random.Random(seed)
    inputs = write_meshes(work / "meshes", shapes, seed)
    result = KillResumeResult(f"secad reconstruct (batch, {workers} workers)", shapes + 1)
    result.problems += check_deterministic(inputs, work)
    options = [*RECONSTRUCT_OPTIONS, "--workers", str(workers)]
    reference = work / "reference"
    code, _, stderr = run_secad(["reconstruct", str(inputs), "-o", str(reference), *options], TIMEOUT)
    if code != 0:
        result.problems.append(f"the uninterrupted run failed ({code}): {stderr[-400:]}")
        return result
    output = work / "killed"
    kill_loop(
        lambda number: ["reconstruct", str(inputs), "-o", str(output), *options],
        lambda: finished_shapes(output),
        shapes + 1,
        kills,
        rng,
        result,
    )
    result.differences += compare_batches(reference, output)
    result.seconds = time.perf_counter() - started
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=5, help="SIGKILLs per command (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments and the meshes (default 0)")
    parser.add_argument("--only", choices=("prepare", "reconstruct"), help="one command only")
    parser.add_argument("--prepare-shapes", type=int, default=12, help="meshes for prepare (default 12)")
    parser.add_argument("--reconstruct-shapes", type=int, default=5, help="meshes for reconstruct (default 5)")
    parser.add_argument("--workers", type=int, default=1, help="reconstruct --workers (default 1)")
    parser.add_argument("--work", type=Path, help="work folder, kept (default: a temporary one, removed)")
    args = parser.parse_args(argv)

    def run(work: Path) -> list[KillResumeResult]:
        results = []
        if args.only in (None, "prepare"):
            prepare = run_prepare_kill(work / "prepare", kills=args.kills, shapes=args.prepare_shapes, seed=args.seed)
            results.append(prepare)
        if args.only in (None, "reconstruct"):
            results.append(
                run_reconstruct_kill(
                    work / "reconstruct",
                    kills=args.kills,
                    shapes=args.reconstruct_shapes,
                    seed=args.seed,
                    workers=args.workers,
                )
            )
        return results

    if args.work is not None:
        args.work.mkdir(parents=True, exist_ok=True)
        results = run(args.work)
    else:
        with tempfile.TemporaryDirectory(prefix="secad-kill-resume-") as folder:
            results = run(Path(folder))
    print("\n\n".join(result.table() for result in results))
    return 0 if all(result.passed for result in results) else 1


if __name__ == "__main__":
    sys.exit(main())
