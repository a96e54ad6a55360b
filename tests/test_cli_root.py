from typer.testing import CliRunner

from mjpbench import __version__
from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.presets import get_preset

import pytest

runner = CliRunner()


def test_version_prints_package_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"mjpbench {__version__}"


def test_help_lists_scenes_group():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "scenes" in result.stdout


def test_unknown_preset_is_an_input_error_naming_choices():
    with pytest.raises(InputError, match="unknown preset 'huge'.*small, small-v1, paper, tiny"):
        get_preset("huge")
    assert get_preset("small").name == "small"
