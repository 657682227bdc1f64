"""Kill test of `secad train`: SIGKILL it at random moments, resume each time, and check the damage.

    python benchmarks/kill_train.py [--kills 20] [--seed 0] [--checkpoint-every 5] [--work DIR]

A tiny network trains on a tiny generated dataset. Each round starts `secad train` (with `--resume`
once RUN_DIR/last.pt exists), waits until it has trained a random number of steps past its starting
point (up to three checkpoint intervals; one round in five instead at a random moment of its start-up),
waits a further random fraction of a step, and SIGKILLs its process group. After each kill:

- every checkpoint in RUN_DIR (last.pt, best.pt) loads with `read_checkpoint`;
- the step in last.pt never goes back, and the steps lost (the last step the killed process printed
  minus the step in last.pt) are at most one checkpoint interval.

Then one last run finishes the training, which must reach its final step with no temporary files left
behind, and (unless --no-compare) its parameters must equal those of a run that was never killed, bit
for bit. A result table is printed; the exit status is 0 when every check passed.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kill_common import Watched, format_table, leftover_temporaries, run_secad  # noqa: E402

# The tiny network of the tests: trains at tens of steps per second on one core.
MODEL = {"latent_dim": 16, "sketch_width": 32, "encoder_channels": [4, 4, 8, 8, 16]}
SHAPES = 40  # with batch 2, an epoch is 20 steps: longer than a checkpoint interval
START_TIMEOUT = 300.0


def write_dataset(path: Path, shapes: int = SHAPES, points: int = 1024, seed: int = 0) -> Path:
    """Boxes of random proportions, sampled like `secad prepare` (half uniform, half near the surface),
    in the layout it writes."""
    import h5py

    rng = np.random.default_rng(seed)
    centres = (np.arange(64) + 0.5) / 64 - 0.5
    grid = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1)
    records: dict[str, list[np.ndarray]] = {key: [] for key in ("voxels", "points", "occupancy", "surface")}
    for _ in range(shapes):
        half = rng.uniform(0.08, 0.45, 3)
        uniform = rng.uniform(-0.5, 0.5, (points // 2, 3))
        surface = rng.uniform(-1.0, 1.0, (points // 2, 3)) * half
        axis = rng.integers(0, 3, points // 2)
        rows = np.arange(points // 2)
        surface[rows, axis] = np.sign(surface[rows, axis]) * half[axis]
        sampled = np.concatenate([uniform, surface + rng.normal(0.0, 1 / 64, surface.shape)]).astype(np.float32)
        records["voxels"].append((np.abs(grid) <= half + 1 / 128).all(-1).astype(np.uint8))
        records["points"].append(sampled)
        records["occupancy"].append((np.abs(sampled) <= half).all(1).astype(np.uint8))
        records["surface"].append(surface.astype(np.float32))
    with h5py.File(path, "w") as file:
        file.attrs["resolution"] = 64
        file.attrs["format_version"] = 1
        file.create_dataset("names", data=[f"box{i}" for i in range(shapes)], dtype=h5py.string_dtype("utf-8"))
        file.create_dataset("voxels", data=np.stack(records["voxels"]))
        file.create_dataset("points", data=np.stack(records["points"]))
        file.create_dataset("occupancy", data=np.stack(records["occupancy"]))
        file.create_dataset("surface_points", data=np.stack(records["surface"]))
        file.create_dataset("surface_normals", data=np.zeros_like(np.stack(records["surface"])))
        file.create_dataset("center", data=np.zeros((shapes, 3)))
        file.create_dataset("scale", data=np.ones(shapes))
    return path


def write_config(path: Path, checkpoint_every: int) -> Path:
    train = {"checkpoint_every": checkpoint_every, "log_every": 1, "batch_size": 2, "points_per_shape": 256}
    path.write_text(json.dumps({"model": MODEL, "train": train}))
    return path


def checkpoint_steps(run_dir: Path) -> dict[str, int]:
    """The step of every checkpoint in the run folder; raises if one does not load."""
    from secad.train.checkpoints import read_checkpoint

    return {path.name: int(read_checkpoint(path)["step"]) for path in sorted(run_dir.glob("*.pt"))}


@dataclass
class KillRound:
    number: int
    start_step: int  # the step in last.pt when the round started
    moment: str  # "training" or "start-up"
    killed_at: int | None  # the last step the killed process printed (None: it printed none)
    last_step: int  # the step in last.pt after the kill
    checkpoints: int  # checkpoint files on disk, all of which loaded
    leftovers: int  # temporaries of the killed writer left on disk (removed by the next save)
    seconds: float

    @property
    def lost(self) -> int:
        return max(0, (self.killed_at if self.killed_at is not None else self.start_step) - self.last_step)


@dataclass
class KillTrainResult:
    rounds: list[KillRound]
    total_steps: int
    checkpoint_every: int
    final_step: int
    final_leftovers: int
    identical: bool | None  # parameters equal to an uninterrupted run's (None: not compared)
    problems: list[str]
    seconds: float

    @property
    def passed(self) -> bool:
        return not self.problems

    def table(self) -> str:
        rows = [
            (
                r.number,
                r.moment,
                r.start_step,
                "–" if r.killed_at is None else r.killed_at,
                r.last_step,
                r.lost,
                r.checkpoints,
                r.leftovers,
                f"{r.seconds:.1f}",
            )
            for r in self.rounds
        ]
        header = ("kill", "moment", "from step", "killed at step", "last.pt step", "lost", "ckpts ok", "tmp", "s")
        worst = max((r.lost for r in self.rounds), default=0)
        lines = [
            format_table(header, rows),
            "",
            f"{len(self.rounds)} kills; most steps lost by one kill: {worst} (checkpoint interval "
            f"{self.checkpoint_every}); final step {self.final_step}/{self.total_steps}; temporaries left at "
            f"the end: {self.final_leftovers}; parameters equal to an uninterrupted run: "
            f"{'not compared' if self.identical is None else 'yes' if self.identical else 'NO'}; "
            f"{self.seconds:.0f} s in all.",
            "PASSED" if self.passed else "FAILED: " + "; ".join(self.problems),
        ]
        return "\n".join(lines)


def _train_arguments(data: Path, run_dir: Path, config: Path, steps: int, resume: bool) -> list[str]:
    arguments = ["train", "--data", str(data), "-o", str(run_dir), "--steps", str(steps), "--config", str(config)]
    return [*arguments, "--resume"] if resume else arguments


def run_kill_test(
    work: Path,
    *,
    kills: int = 20,
    seed: int = 0,
    checkpoint_every: int = 5,
    total_steps: int | None = None,
    compare: bool = True,
) -> KillTrainResult:
    """The kill test in the folder `work`; see the module docstring."""
    started = time.perf_counter()
    rng = random.Random(seed)
    data = write_dataset(work / "train.h5", seed=seed)
    config = write_config(work / "config.json", checkpoint_every)
    # Each kill trains at most 3 checkpoint intervals past its start: with this many steps the run
    # outlasts every kill.
    steps = total_steps or (3 * kills + 2) * checkpoint_every
    run_dir = work / "killed"
    rounds: list[KillRound] = []
    problems: list[str] = []
    step_seconds = 0.05  # refined from what the runs print
    startup_seconds = 3.0  # the time to the first step printed, refined likewise

    for number in range(1, kills + 1):
        last = run_dir / "last.pt"
        start_step = checkpoint_steps(run_dir).get("last.pt", 0) if last.is_file() else 0
        round_started = time.perf_counter()
        if start_step + 3 * checkpoint_every >= steps:
            break  # (only with a --steps too small for the kills) no room left for another kill
        watched = Watched(_train_arguments(data, run_dir, config, steps, resume=last.is_file()))
        if rng.random() < 0.2:  # a moment of the start-up: imports, reading the checkpoint, the first steps
            moment = "start-up"
            # at a random moment before the first step of this run is printed, or at that step: a
            # resumed run with few steps left can finish within the first run's start-up time
            watched.wait_for_progress(start_step + 1, rng.uniform(0.0, startup_seconds))
        else:
            moment = "training"
            target = start_step + rng.randint(1, 3 * checkpoint_every)
            if not watched.wait_for_progress(target, START_TIMEOUT):
                problems.append(f"kill {number}: the run ended before the kill ({watched.stderr[-500:]})")
                watched.kill()
                break
            step_seconds = watched.seconds_per_unit() or step_seconds
            startup_seconds = watched.progress_seen[0][0]
            # A random moment within the next step: its forward, backward, update or checkpoint write.
            time.sleep(rng.uniform(0.0, 1.5 * step_seconds))
        finished_by_itself = not watched.running
        watched.kill()
        if finished_by_itself:
            problems.append(f"kill {number}: the run finished before it was killed")
        try:
            found = checkpoint_steps(run_dir) if run_dir.is_dir() else {}
        except Exception as error:  # a checkpoint that does not load is what this test looks for
            problems.append(f"kill {number}: a checkpoint does not load: {error}")
            found = {}
        last_step = found.get("last.pt", 0)
        record = KillRound(
            number,
            start_step,
            moment,
            watched.progress,
            last_step,
            len(found),
            len(leftover_temporaries(run_dir)) if run_dir.is_dir() else 0,
            time.perf_counter() - round_started,
        )
        rounds.append(record)
        if last_step < start_step:
            problems.append(f"kill {number}: last.pt went back from step {start_step} to {last_step}")
        if record.lost > checkpoint_every:
            problems.append(f"kill {number}: {record.lost} steps lost, more than the interval {checkpoint_every}")

    code, _, stderr = run_secad(
        _train_arguments(data, run_dir, config, steps, resume=(run_dir / "last.pt").is_file()), START_TIMEOUT * 4
    )
    if code != 0:
        problems.append(f"the last run failed ({code}): {stderr[-500:]}")
    final = checkpoint_steps(run_dir) if (run_dir / "last.pt").is_file() else {}
    final_step = final.get("last.pt", 0)
    if final_step != steps:
        problems.append(f"the run ended at step {final_step}, not {steps}")
    final_leftovers = len(leftover_temporaries(run_dir))
    if final_leftovers:
        problems.append(f"temporaries left at the end: {[str(p) for p in leftover_temporaries(run_dir)]}")

    identical = None
    if compare and final_step == steps:
        reference = work / "uninterrupted"
        code, _, stderr = run_secad(_train_arguments(data, reference, config, steps, resume=False), START_TIMEOUT * 4)
        if code != 0:
            problems.append(f"the uninterrupted run failed ({code}): {stderr[-500:]}")
        else:
            identical = _same_parameters(run_dir / "last.pt", reference / "last.pt")
            if not identical:
                problems.append("the resumed run's parameters differ from the uninterrupted run's")
    return KillTrainResult(
        rounds, steps, checkpoint_every, final_step, final_leftovers, identical, problems, time.perf_counter() - started
    )


def _same_parameters(a: Path, b: Path) -> bool:
    import torch

    from secad.train.checkpoints import read_checkpoint

    first, second = read_checkpoint(a), read_checkpoint(b)
    if first["step"] != second["step"] or first["model"].keys() != second["model"].keys():
        return False
    return all(torch.equal(first["model"][key], second["model"][key]) for key in first["model"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=20, help="SIGKILLs (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments and the data (default 0)")
    parser.add_argument("--checkpoint-every", type=int, default=5, help="steps between checkpoints (default 5)")
    parser.add_argument("--steps", type=int, help="training steps (default: enough to outlast the kills)")
    parser.add_argument("--no-compare", action="store_true", help="skip the uninterrupted run to compare with")
    parser.add_argument("--work", type=Path, help="work folder, kept (default: a temporary one, removed)")
    args = parser.parse_args(argv)
    if args.kills < 1 or args.checkpoint_every < 1:
        parser.error("--kills and --checkpoint-every must be at least 1")

    def run(work: Path) -> KillTrainResult:
        return run_kill_test(
            work,
            kills=args.kills,
            seed=args.seed,
            checkpoint_every=args.checkpoint_every,
            total_steps=args.steps,
            compare=not args.no_compare,
        )

    if args.work is not None:
        args.work.mkdir(parents=True, exist_ok=True)
        result = run(args.work)
    else:
        with tempfile.TemporaryDirectory(prefix="secad-kill-train-") as folder:
            result = run(Path(folder))
    print(result.table())
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
