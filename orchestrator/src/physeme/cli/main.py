"""Entry point of the ``physeme`` command."""

from __future__ import annotations

import logging
import sys
from typing import Annotated

import typer

from physeme import __version__
from physeme.cli import (
    align,
    bench,
    capture,
    demo,
    invert,
    jobs,
    model,
    physemes,
    run,
    serve,
    synth,
    token,
    worker,
)
from physeme.cli.common import err_console
from physeme.errors import PhysemeError

app = typer.Typer(
    name="physeme",
    help=(
        "Physeme: physics-based speech animation of the human face.\n\n"
        "It solves motion-captured speech (markers at 120 Hz) for the muscle activations and "
        "jaw pose of a finite-element face, frame by frame, as a batch on a cluster; cuts the "
        "activation signals into phoneme pieces (physemes); and synthesizes new words from "
        "audio and a transcript by arranging, blending and simulating physemes.\n\n"
        "Each command group below has its own --help."
    ),
    no_args_is_help=True,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(worker.app, name="worker")
app.add_typer(demo.app, name="demo")
app.add_typer(model.app, name="model")
app.add_typer(capture.app, name="capture")
app.add_typer(jobs.app, name="jobs")
app.add_typer(token.app, name="token")
app.add_typer(physemes.app, name="physemes")
app.add_typer(bench.app, name="bench")
# One command, `physeme align AUDIO ...` (unnamed, so its options follow AUDIO).
app.add_typer(align.app)
# One command, `physeme serve` (unnamed, like align).
app.add_typer(serve.app)
# One command, `physeme run JOB_ID` (unnamed, like serve); and `physeme runner serve`.
app.add_typer(run.app)
app.add_typer(invert.app)
app.add_typer(run.runner_app, name="runner")
# One command, `physeme synth --audio A.wav --text "..."`.
app.add_typer(synth.app)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"physeme {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_version_callback,
            is_eager=True,
            help="Print the version and exit.",
        ),
    ] = False,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="Log debug details on stderr.")
    ] = (False),
) -> None:
    """Physeme command line."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )


def main() -> None:
    """Runs the CLI; a PhysemeError becomes one line on stderr and its exit code."""
    try:
        app()
    except PhysemeError as err:
        err_console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        sys.exit(err.exit_code)


if __name__ == "__main__":
    main()
