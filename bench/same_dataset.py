"""Is the dataset that two versions of simgen make byte for byte the same?

Generates one dataset with the simgen of a git commit (in a temporary worktree) and one with
the working tree, same flags, and compares every shard's SHA-256 and the manifests' configs.
Used to show that a refactor changed no output::

    python bench/same_dataset.py --ref 3991936                    # make demo's flags
    python bench/same_dataset.py --ref HEAD~3 -- --n 100 --workers 2
    python bench/same_dataset.py --compare data/a data/b          # two datasets on disk

Prints one line per table and a verdict; exits 1 if anything differs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from simgen.dataset.compare import compare_datasets

ROOT = Path(__file__).resolve().parents[1]
DEMO_FLAGS = ["--n", "1000", "--workers", "2"]  # as `make demo`, seed 0


def generate(tree: Path, out: Path, flags: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "simgen.generate", *flags, "--out", str(out), "--quiet"],
        cwd=tree,
        env=env,
        check=True,
    )
    return time.perf_counter() - t0


def compare(a: Path, b: Path) -> bool:
    """Print how datasets ``a`` and ``b`` differ (one line a table) and whether they do not."""
    same, lines = compare_datasets(a, b)
    print("\n".join(lines))
    return same


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", help="git commit whose simgen makes the reference dataset")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"), help="two datasets")
    p.add_argument("flags", nargs="*", help="generator flags after -- (default: make demo's)")
    a = p.parse_args()
    if a.compare:
        return 0 if compare(*a.compare) else 1
    if not a.ref:
        p.error("pass --ref COMMIT or --compare A B")
    flags = a.flags or DEMO_FLAGS
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "ref"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(tree), a.ref], cwd=ROOT, check=True
        )
        try:
            t_ref = generate(tree, Path(tmp) / "ref-data", flags)
            t_new = generate(ROOT, Path(tmp) / "new-data", flags)
            print(
                f"generated with {a.ref} in {t_ref:.1f} s, with the working tree in {t_new:.1f} s"
            )
            same = compare(Path(tmp) / "ref-data", Path(tmp) / "new-data")
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False
            )
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
