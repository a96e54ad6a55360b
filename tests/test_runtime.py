"""Process-level runtime settings the CLI applies."""

import sys

import pytest

from mjpbench import cli
from mjpbench.runtime import tune_allocator


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_allocator_tuning_applies_on_linux_and_can_be_repeated():
    assert tune_allocator() is True
    assert tune_allocator() is True


def test_the_cli_tunes_the_allocator_before_running_a_command(monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "tune_allocator", lambda: calls.append("tuned") or True)
    monkeypatch.setattr(cli, "app", lambda: calls.append("app"))
    cli.main()
    assert calls == ["tuned", "app"]
