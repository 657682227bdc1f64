"""Step time and peak memory under each malloc policy (secad/allocator.py), alternated in fresh processes.

    python benchmarks/allocator_ab.py [--rounds 4] [--policies system,reuse,heap] [--skip-pretrain]

A policy is a process-wide setting, so each measurement is a fresh process (``SECAD_MALLOC=<policy>``)
timing the fast fine-tune step (`secad bench step`'s: 1 shape, 4 heads, 4,096 points, mean of 20 steps)
and, in its own spawned process, the fast pre-training step (batch 24 x 8,192 points, mean of 2 steps,
peak resident memory). The policies take turns round after round so that a machine whose speed drifts
(a shared VM) is seen by all of them alike; the medians over the rounds are printed as a table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

MEASURE = """
import json, sys
from secad.allocator import configure_allocator
from secad.train.bench import time_finetune_step, time_pretrain_step
if __name__ == "__main__":
    record = {"policy": configure_allocator()}
    record["finetune_ms"] = time_finetune_step("fast", steps=20)
    if sys.argv[1] == "with-pretrain":
        record["pretrain_ms"], peak_bytes = time_pretrain_step("fast", steps=2)
        record["pretrain_peak_gib"] = peak_bytes / 2**30
    print(json.dumps(record))
"""


def measure(policy: str, with_pretrain: bool) -> dict[str, float | str]:
    result = subprocess.run(
        [sys.executable, "-c", MEASURE, "with-pretrain" if with_pretrain else "finetune-only"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "SECAD_MALLOC": policy},
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--policies", default="system,reuse,heap")
    parser.add_argument("--skip-pretrain", action="store_true")
    args = parser.parse_args()
    policies = args.policies.split(",")
    records: dict[str, list[dict[str, float | str]]] = {policy: [] for policy in policies}
    for round_number in range(args.rounds):
        for policy in policies:
            record = measure(policy, not args.skip_pretrain)
            records[policy].append(record)
            print(f"round {round_number + 1}: {json.dumps(record)}", file=sys.stderr, flush=True)
    keys = ["finetune_ms"] + ([] if args.skip_pretrain else ["pretrain_ms", "pretrain_peak_gib"])
    print("| policy (applied) | " + " | ".join(f"median {key}" for key in keys) + " | rounds |")
    print("|---|" + "---|" * (len(keys) + 1))
    for policy, rows in records.items():
        applied = ",".join(sorted({str(row["policy"]) for row in rows}))
        medians = [f"{statistics.median(float(row[key]) for row in rows):.1f}" for key in keys]
        print(f"| {policy} ({applied}) | " + " | ".join(medians) + f" | {len(rows)} |")


if __name__ == "__main__":
    main()
