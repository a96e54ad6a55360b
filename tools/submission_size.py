"""What this checkout would submit at a stop, measured the way the landing limits it.

A stop submits the commits made since the session's checkout (the landed main it was given) and
lands nothing when they pack, as git sends them, to more than 512 MiB, or when their diffs, added
up as text, exceed 256 MiB. Partial checkpoints (~50 MB of float weights and optimizer state each,
barely compressible) are nearly all of that, and each commit of a changed one adds its whole size
again: on 2026-12-24 six mid-session commits of them lost a whole session's rows. So the lanes'
`keep` / `save` measure here before they leave state to be committed.

The diff text is counted as `git log -p --binary` prints it (a binary file's forward and reverse
hunks, deflated and base85-encoded), the larger of the ways a binary change can be counted as text.
`--with PATH` adds what committing the working tree's changes under PATH would add: they are
written to a throwaway commit in a temporary object store beside the repository's, so nothing in
the repository, its index or its refs changes.

    python tools/submission_size.py [--base REV] [--with PATH ...] [--max-pack-mib N] [--max-diff-mib N]

Prints one line; exits 1 (naming the figure over its cap) when either cap is exceeded, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

MIB = 1 << 20
PACK_LIMIT_MIB = 512  # the landing's limits
DIFF_LIMIT_MIB = 256
# The caps `keep` checks by default leave room for the commits made after it (rows, reports, notes).
DEFAULT_PACK_CAP_MIB = 448
DEFAULT_DIFF_CAP_MIB = 224


class SizeError(Exception):
    """Bad input (no such revision, not a repository): one line for the user."""


@dataclass(frozen=True)
class SubmissionSize:
    base: str
    tip: str
    commits: int
    pack_bytes: int
    diff_bytes: int


def _git(repo: Path, *args: str, env: dict[str, str] | None = None, stdin: bytes | None = None) -> bytes:
    done = subprocess.run(["git", "-C", str(repo), *args], input=stdin, capture_output=True, env=env)
    if done.returncode != 0:
        lines = done.stderr.decode().strip().splitlines()
        raise SizeError(f"git {args[0]}: {lines[-1] if lines else 'failed'}")
    return done.stdout


def checkout_base(repo: Path) -> str:
    """The commit this checkout's main started from: the oldest entry of main's reflog."""
    log = _git(repo, "reflog", "show", "--format=%H", "refs/heads/main").split()
    if not log:
        raise SizeError("main has no reflog here: name the landed commit with --base")
    return log[-1].decode()


def _count_bytes(repo: Path, base: str, tip: str, env: dict[str, str] | None) -> tuple[int, int]:
    """Packed bytes and diff-text bytes of base..tip."""
    objects = _git(repo, "rev-list", "--objects", f"{base}..{tip}", env=env)
    pack = _git(repo, "pack-objects", "--stdout", "-q", env=env, stdin=objects) if objects else b""
    diff = _git(repo, "log", "-p", "--binary", "--format=", f"{base}..{tip}", env=env)
    return len(pack), len(diff)


def measure(repo: Path, base: str | None = None, with_paths: list[str] | None = None) -> SubmissionSize:
    """The submission from `base` (default: the checkout's start) to HEAD, plus the uncommitted
    changes under `with_paths` (tracked or not, deletions included) as if committed on top."""
    repo = repo.resolve()
    base_sha = _git(repo, "rev-parse", "--verify", f"{base or checkout_base(repo)}^{{commit}}").decode().strip()
    head = _git(repo, "rev-parse", "HEAD").decode().strip()
    commits = len(_git(repo, "rev-list", f"{base_sha}..{head}").split())
    if not with_paths:
        return SubmissionSize(base_sha, head, commits, *_count_bytes(repo, base_sha, head, None))
    git_dir = Path(_git(repo, "rev-parse", "--absolute-git-dir").decode().strip())
    with tempfile.TemporaryDirectory() as scratch:
        env = dict(os.environ)
        env["GIT_INDEX_FILE"] = str(Path(scratch) / "index")
        (Path(scratch) / "objects").mkdir()
        env["GIT_OBJECT_DIRECTORY"] = str(Path(scratch) / "objects")
        env["GIT_ALTERNATE_OBJECT_DIRECTORIES"] = str(git_dir / "objects")
        _git(repo, "read-tree", "HEAD", env=env)
        _git(repo, "add", "-A", "--", *with_paths, env=env)
        tree = _git(repo, "write-tree", env=env).decode().strip()
        if tree == _git(repo, "rev-parse", "HEAD^{tree}").decode().strip():
            tip = head
        else:
            tip = _git(repo, "commit-tree", tree, "-p", head, "-m", "uncommitted", env=env).decode().strip()
        return SubmissionSize(base_sha, head, commits, *_count_bytes(repo, base_sha, tip, env))


def over_caps(size: SubmissionSize, pack_cap_mib: float, diff_cap_mib: float) -> list[str]:
    """Each figure over its cap, as a phrase; empty when the submission fits."""
    over = []
    if size.pack_bytes > pack_cap_mib * MIB:
        over.append(f"packed {size.pack_bytes / MIB:.1f} MiB over the cap of {pack_cap_mib:g} (limit {PACK_LIMIT_MIB})")
    if size.diff_bytes > diff_cap_mib * MIB:
        over.append(f"diffs {size.diff_bytes / MIB:.1f} MiB over the cap of {diff_cap_mib:g} (limit {DIFF_LIMIT_MIB})")
    return over


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repo", default=".", help="the repository (default: the current folder)")
    parser.add_argument("--base", help="the landed commit the submission starts after (default: main's reflog start)")
    parser.add_argument("--with", dest="with_paths", nargs="+", default=[], metavar="PATH",
                        help="count the uncommitted changes under these paths as if committed")
    parser.add_argument("--max-pack-mib", type=float, default=DEFAULT_PACK_CAP_MIB)
    parser.add_argument("--max-diff-mib", type=float, default=DEFAULT_DIFF_CAP_MIB)
    args = parser.parse_args(argv)
    try:
        size = measure(Path(args.repo), args.base, args.with_paths)
    except SizeError as err:
        print(f"submission_size: {err}", file=sys.stderr)
        return 2
    extra = f" + uncommitted under {' '.join(args.with_paths)}" if args.with_paths else ""
    print(f"submission since {size.base[:7]} ({size.commits} commits{extra}): packed "
          f"{size.pack_bytes / MIB:.1f} MiB of {PACK_LIMIT_MIB}, diffs {size.diff_bytes / MIB:.1f} MiB of {DIFF_LIMIT_MIB}")
    over = over_caps(size, args.max_pack_mib, args.max_diff_mib)
    if over:
        print(f"submission_size: {'; '.join(over)}: it would not land, commit less", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
