"""How long the FreeCAD export (model.FCMacro run to model.FCStd) adds per shape.

    python benchmarks/freecad_export.py [PROGRAM.json ...] [--repeats 3] [--runners freecadcmd] [--no-build]

Without arguments it times the hand-made test parts (tests/cad_programs.py) and the converted
programs in tests/data/programs/converted_*.json. For each program it runs `write_freecad` with
freecadcmd and, where FreeCAD's Python module is importable by this Python, with the module in a
plain Python process (what `find_freecad` falls back to), and prints the best of `--repeats` runs of
each, with the model's curves, the sketches' remaining degrees of freedom, the seconds of the macro's
volume check and that volume's relative error against build_solid's, and the time secad's own
build_solid takes for comparison (--no-build: neither timed nor compared), and at the end how many
sketches are fully constrained (0 DoF). --runners picks freecadcmd, module or both. A run of freecadcmd on an empty
macro gives its start-up time.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from secad.cad.freecad import MODULE_FOLDERS, write_freecad
from secad.cad.program import load_program
from secad.cad.solid import build_solid

ROOT = Path(__file__).resolve().parent.parent


def best_of(repeats: int, work: object) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        work()  # type: ignore[operator]
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("programs", nargs="*", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--runners", default="freecadcmd,module", help="comma-separated: freecadcmd, module")
    parser.add_argument("--no-build", action="store_true", help="do not time secad's own build_solid")
    args = parser.parse_args()
    if args.programs:
        # a model folder's program.json goes by its folder's name
        names = [path.parent.name if path.stem == "program" else path.stem for path in args.programs]
        programs = {name: load_program(path) for name, path in zip(names, args.programs, strict=True)}
    else:
        sys.path.insert(0, str(ROOT / "tests"))
        from cad_programs import all_programs

        programs = all_programs()
    executable = shutil.which("freecadcmd")
    module = next((Path(folder) for folder in MODULE_FOLDERS if (Path(folder) / "FreeCAD.so").is_file()), None)
    wanted = args.runners.split(",")
    runners = {
        name: path
        for name, path in (("freecadcmd", executable), ("module", module))
        if path is not None and name in wanted
    }
    if not runners:
        raise SystemExit("FreeCAD is not installed")
    with tempfile.TemporaryDirectory() as work:
        folder = Path(work)
        if executable:
            empty = folder / "empty.FCMacro"
            empty.write_text("pass\n")
            start_up = best_of(args.repeats, lambda: subprocess.run([executable, str(empty)], capture_output=True))
            print(f"freecadcmd start-up (empty macro): {start_up:.2f} s")
        header = f"{'program':34} {'curves':>6} {'build_solid':>11} " + " ".join(f"{name:>10}" for name in runners)
        print(header + f" {'volume s':>9} {'vol. error':>10}  dof per sketch")
        totals = dict.fromkeys(runners, 0.0)
        sketches = constrained = 0
        for name, program in programs.items():
            curves = sum(len(loop["curves"]) for cylinder in program["cylinders"] for loop in cylinder["loops"])
            built: list = []

            def build(program=program, built=built) -> None:
                built.append(build_solid(program))

            package = None if args.no_build else best_of(1, build)
            row = f"{name:34} {curves:6d} " + ("          -" if package is None else f"{package:10.2f}s")
            for runner, path in runners.items():
                seconds = best_of(args.repeats, lambda path=path, program=program: write_freecad(program, folder, path))
                totals[runner] += seconds
                row += f" {seconds:9.2f}s"
            result = write_freecad(program, folder)
            error = "-" if not built else f"{(result['volume'] - built[0].volume()) / built[0].volume():+.1e}"
            row += f" {result['stages']['volume']:8.2f}s {error:>10}"
            sketches += len(result["sketches"])
            constrained += sum(sketch["dof"] == 0 for sketch in result["sketches"])
            print(row + "  " + " ".join(str(sketch["dof"]) for sketch in result["sketches"]))
        print("mean per shape: " + ", ".join(f"{r} {t / len(programs):.2f} s" for r, t in totals.items()))
        print(f"sketches at 0 DoF: {constrained} of {sketches}")


if __name__ == "__main__":
    main()
