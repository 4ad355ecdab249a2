"""Run a benchmark against an older revision of the packages and this one, turn about.

This project's VM runs the same code up to twice as slow at some hours as at others, so a
before/after comparison is only fair when the two alternate within the same minutes. For each
round this puts the three packages' sources of `REV` in the working tree (the colcon workspace
links to them, so the built executables run them too), runs the command, puts this revision's
back and runs it again. The working tree must be clean; it is restored whatever happens.

    python bench/interleave.py cf55a77 --rounds 3 -- python bench/sim_graph.py --repeats 1
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["fadm_control/fadm_control", "fadm_sim/fadm_sim", "fadm_drivers/fadm_drivers"]


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the older revision (any git commit name)")
    parser.add_argument("--rounds", type=int, default=3)
    argv = sys.argv[1:]
    if "--" not in argv or argv.index("--") == len(argv) - 1:
        parser.error("give the benchmark command after --")
    split = argv.index("--")
    args, command = parser.parse_args(argv[:split]), argv[split + 1 :]
    if git("status", "--porcelain", "--untracked-files=no", "--", *PACKAGES).strip():
        print("the packages have uncommitted changes: commit or stash them first", file=sys.stderr)
        return 2
    old = git("rev-parse", "--short", args.rev).strip()
    new = git("rev-parse", "--short", "HEAD").strip()
    try:
        for round_number in range(1, args.rounds + 1):
            for label, rev in ((f"{old} (old)", args.rev), (f"{new} (this)", "HEAD")):
                git("checkout", rev, "--", *PACKAGES)
                print(f"== round {round_number}, {label}: {' '.join(command)}", flush=True)
                subprocess.run(command, cwd=ROOT, check=False)
    finally:
        git("checkout", "HEAD", "--", *PACKAGES)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
