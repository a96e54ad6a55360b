"""tools/submission_size.py: what a stop would submit, on hand-built repositories."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "submission_size", Path(__file__).resolve().parents[1] / "tools" / "submission_size.py")
submission_size = importlib.util.module_from_spec(_spec)
sys.modules["submission_size"] = submission_size  # dataclasses look their module up
_spec.loader.exec_module(submission_size)

MIB = 1 << 20


def git(repo: Path, *args: str) -> str:
    env = dict(os.environ, GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@t", GIT_COMMITTER_NAME="t",
               GIT_COMMITTER_EMAIL="t@t")
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True,
                          env=env).stdout.strip()


def noise(n: int, seed: int) -> bytes:
    """Incompressible bytes, like a checkpoint's floats."""
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


@pytest.fixture()
def repo(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    repo.mkdir()
    git(repo, "init", "-q", "-b", "main")
    (repo / "old.bin").write_bytes(noise(200_000, 0))
    git(repo, "add", "-A")
    git(repo, "commit", "-qm", "landed")
    return repo


def test_nothing_committed_since_the_checkout_is_empty(repo: Path) -> None:
    size = submission_size.measure(repo)
    assert (size.commits, size.pack_bytes, size.diff_bytes) == (0, 0, 0)
    assert size.base == git(repo, "rev-parse", "HEAD")  # main's reflog starts at the landed commit


def test_uncommitted_state_counts_as_its_commit_would_and_changes_nothing(repo: Path) -> None:
    (repo / "partials").mkdir()
    (repo / "partials" / "stage2.partial.pt").write_bytes(noise(MIB, 1))
    objects_before = sorted(p.name for p in (repo / ".git" / "objects").rglob("*"))
    status_before = git(repo, "status", "--porcelain")

    without = submission_size.measure(repo)
    assert without.diff_bytes == 0  # untracked files count only when named
    predicted = submission_size.measure(repo, with_paths=["partials"])
    # base85 of deflated noise: 5/4 of the bytes plus line framing, against the raw MiB
    assert MIB * 1.25 < predicted.diff_bytes < MIB * 1.35
    assert MIB < predicted.pack_bytes < MIB * 1.01
    assert predicted.commits == 0
    # the measurement wrote nothing into the repository: no object, no index entry
    assert sorted(p.name for p in (repo / ".git" / "objects").rglob("*")) == objects_before
    assert git(repo, "status", "--porcelain") == status_before

    git(repo, "add", "-A")
    git(repo, "commit", "-qm", "keep")
    committed = submission_size.measure(repo)
    assert (committed.commits, committed.diff_bytes) == (1, predicted.diff_bytes)
    assert abs(committed.pack_bytes - predicted.pack_bytes) < 200  # only the commit objects differ


def test_a_blob_the_landed_history_holds_packs_to_nothing_but_its_diff_counts(repo: Path) -> None:
    (repo / "copy.bin").write_bytes((repo / "old.bin").read_bytes())
    git(repo, "add", "-A")
    git(repo, "commit", "-qm", "copy")
    size = submission_size.measure(repo)
    assert size.pack_bytes < 1000  # a commit and a tree: the blob is already on the other side
    assert size.diff_bytes > 200_000


def test_committing_a_changed_checkpoint_twice_counts_both(repo: Path) -> None:
    sizes = []
    for seed in (2, 3):
        (repo / "state.pt").write_bytes(noise(300_000, seed))
        git(repo, "add", "-A")
        git(repo, "commit", "-qm", f"save {seed}")
        sizes.append(submission_size.measure(repo))
    assert sizes[1].commits == 2
    assert sizes[1].pack_bytes > 2 * 300_000
    assert sizes[1].diff_bytes > 2 * sizes[0].diff_bytes  # the second carries old and new


def test_over_caps_names_each_figure() -> None:
    size = submission_size.SubmissionSize("a" * 40, "b" * 40, 3, 300 * MIB, 230 * MIB)
    assert submission_size.over_caps(size, 448, 224) == ["diffs 230.0 MiB over the cap of 224 (limit 256)"]
    assert submission_size.over_caps(size, 200, 300) == ["packed 300.0 MiB over the cap of 200 (limit 512)"]
    assert submission_size.over_caps(size, 448, 256) == []


def test_cli_exit_codes(repo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (repo / "big.bin").write_bytes(noise(MIB // 2, 4))
    assert submission_size.main(["--repo", str(repo), "--with", "big.bin"]) == 0
    assert "(0 commits + uncommitted under big.bin): packed 0.5 MiB of 512" in capsys.readouterr().out
    assert submission_size.main(["--repo", str(repo), "--with", "big.bin", "--max-diff-mib", "0.5"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("submission_size: diffs 0.6 MiB over the cap of 0.5 (limit 256)") and err.endswith("it would not land, commit less")
    assert submission_size.main(["--repo", str(repo), "--base", "no-such-rev"]) == 2
    assert capsys.readouterr().err.strip().startswith("submission_size: git rev-parse:")
