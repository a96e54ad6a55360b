"""`mjpbench scenes ...`: make, inspect and picture scenes (synthetic or nuScenes)."""

from __future__ import annotations

import typer

from mjpbench.cli import app

scenes_app = typer.Typer(help="Make, inspect and picture scenes (synthetic or nuScenes dataroots).", no_args_is_help=True)
app.add_typer(scenes_app, name="scenes")
