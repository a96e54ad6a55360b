"""The `mjpbench` command line: a thin Typer layer over library functions that return data.

Each command group lives in its own module here and is registered below. Library code raises
`mjpbench.errors.InputError` on bad input; `_Group.invoke` turns it into one line on stderr and
exit code 2, so no command needs its own handler.
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from mjpbench import __version__
from mjpbench.errors import InputError
from mjpbench.runtime import tune_allocator


class _Group(TyperGroup):
    def invoke(self, ctx):  # noqa: ANN001 - click's signature
        try:
            return super().invoke(ctx)
        except InputError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None


app = typer.Typer(
    cls=_Group,
    help="Benchmark and ablate learned multi-modal joint input pruning (MJP) for BEV perception.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mjpbench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Benchmark and ablate learned multi-modal joint input pruning (MJP) for BEV perception."""


def _register() -> None:
    # Command groups register themselves on `app` when imported; import order is help order.
    from mjpbench.cli import scenes  # noqa: F401
    from mjpbench.cli import scenes_realism  # noqa: F401
    from mjpbench.cli import eval as _eval  # noqa: F401
    from mjpbench.cli import measure as _measure  # noqa: F401
    from mjpbench.cli import train as _train  # noqa: F401
    from mjpbench.cli import sweep as _sweep  # noqa: F401
    from mjpbench.cli import latency as _latency  # noqa: F401
    from mjpbench.cli import report as _report  # noqa: F401


_register()


def main() -> None:
    tune_allocator()
    app()
