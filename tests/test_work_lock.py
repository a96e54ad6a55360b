"""The folder lock that keeps two processes off one run or anchor (`mjpbench.work_lock`)."""

from __future__ import annotations

import os
import socket

import pytest

from _lock_fixtures import HeldElsewhere
from mjpbench.work_lock import LOCK_NAME, Held, exclusive, holder_of, is_held


def test_a_folder_another_process_holds_is_refused_naming_it_and_free_once_it_ends(tmp_path):
    folder = tmp_path / "run"
    with HeldElsewhere(folder) as other:
        assert is_held(folder)
        with pytest.raises(Held) as refused:
            with exclusive(folder):
                pytest.fail("entered a folder another process holds")
        assert refused.value.holder == other.holder
        assert str(folder) in str(refused.value)
    assert not is_held(folder)
    with exclusive(folder):
        assert holder_of(folder) == f"pid {os.getpid()} on {socket.gethostname()}"
        assert is_held(folder)  # by this process: any holder counts


def test_a_killed_holder_leaves_nothing_to_clean_up(tmp_path):
    other = HeldElsewhere(tmp_path / "run")
    other.kill()
    assert (tmp_path / "run" / LOCK_NAME).exists() and not is_held(tmp_path / "run")
    with exclusive(tmp_path / "run"):
        pass


def test_a_waiter_is_told_who_holds_the_folder_and_takes_it_when_the_holder_lets_go(tmp_path):
    folder = tmp_path / "anchor"
    other = HeldElsewhere(folder)
    told = []

    def on_wait(holder: str) -> None:
        told.append(holder)
        other.release()  # the holder finishes while we wait

    with exclusive(folder, on_wait=on_wait):
        assert holder_of(folder).startswith(f"pid {os.getpid()} ")
    assert told == [other.holder]


def test_a_free_folder_is_made_and_taken_without_waiting(tmp_path):
    with exclusive(tmp_path / "new" / "run", on_wait=lambda _h: pytest.fail("waited for a free folder")):
        assert (tmp_path / "new" / "run" / LOCK_NAME).is_file()
    assert holder_of(tmp_path / "nowhere") == "unknown" and not is_held(tmp_path / "nowhere")
