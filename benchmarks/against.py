"""Timing the current tree against an older revision, side by side in one benchmark run.

Two revisions of `mjpbench` cannot be imported into one process (same package name), so a
benchmark runs its own worker function once per *round* in a child process for each tree, the
old revision from a temporary `git worktree` and the current one from `src/`, alternating
old/new round after round so that machine load hits both alike. The worker must only use APIs
that exist in both revisions; it prints one JSON object (its timings) as its last stdout line.

    from against import compare_revisions
    results = compare_revisions("9360381", __file__, ["--worker", ...], rounds=5)
    # {"9360381": [dict, ...], "current": [dict, ...]}
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


class RevisionError(ValueError):
    """The revision named by --against does not exist in this repository."""


def resolve_revision(rev: str) -> str:
    """Full commit hash of `rev`; `RevisionError` (one line) when git does not know it."""
    proc = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0 or not proc.stdout.strip():
        raise RevisionError(f"--against: unknown revision {rev!r} in {REPO}")
    return proc.stdout.strip()


def check_against(rev: str | None) -> bool:
    """For a benchmark's --against: True if `rev` is None or a known revision; otherwise prints
    the one-line error and returns False (the benchmark then exits with code 2)."""
    if rev is None:
        return True
    try:
        resolve_revision(rev)
    except RevisionError as err:
        print(f"error: {err}", file=sys.stderr)
        return False
    return True


@contextlib.contextmanager
def worktree(rev: str) -> Iterator[Path]:
    """A detached checkout of `rev` in a temporary folder, removed afterwards."""
    commit = resolve_revision(rev)
    with tempfile.TemporaryDirectory(prefix="mjpbench-against-") as tmp:
        path = Path(tmp) / "tree"
        subprocess.run(
            ["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet", str(path), commit],
            check=True,
            capture_output=True,
        )
        try:
            yield path
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(path)], capture_output=True)


def run_worker(src: Path, script: str, args: Sequence[str], threads: int = 1) -> dict:
    """Run `script args` with `src` first on the import path; its last stdout line as JSON."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = str(threads)
    env["MKL_NUM_THREADS"] = str(threads)
    proc = subprocess.run([sys.executable, script, *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"worker {script} on {src} failed: {tail[0]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def compare_revisions(rev: str, script: str, args: Sequence[str], rounds: int, threads: int = 1) -> dict[str, list[dict]]:
    """Alternate the worker on `rev`'s tree and on the current tree, `rounds` times each."""
    results: dict[str, list[dict]] = {rev: [], "current": []}
    with worktree(rev) as old_tree:
        for _ in range(rounds):
            results[rev].append(run_worker(old_tree / "src", script, args, threads))
            results["current"].append(run_worker(REPO / "src", script, args, threads))
    return results
