"""Corpus build time per room-minute of motion, by step (rooms, preprocess, motion, write).

    .venv/bin/python benchmarks/corpus.py [--rooms 3] [--minutes 1.0]

Builds into a temporary folder with a fresh scene cache, so preprocessing is included once per room.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.config import DEFAULT_CORPUS  # noqa: E402
from scenemotion.datasets.corpus.build import build_corpus  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=int, default=3)
    parser.add_argument("--minutes", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    config = DEFAULT_CORPUS.replace(rooms=args.rooms, minutes_per_room=args.minutes)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        report = build_corpus(config, Path(tmp) / "corpus")
        total = time.perf_counter() - start
    room_minutes = report.manifest["frames"] / report.manifest["fps"] / 60.0
    print(f"{args.rooms} rooms, {room_minutes:.2f} min of motion, {report.manifest['frames']} frames, "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print("| step | seconds | seconds per room-minute |")
    print("|---|---|---|")
    for step, seconds in report.timings_s.items():
        print(f"| {step} | {seconds:.1f} | {seconds / room_minutes:.2f} |")
    print(f"| total (incl. body load) | {total:.1f} | {total / room_minutes:.2f} |")


if __name__ == "__main__":
    main()
