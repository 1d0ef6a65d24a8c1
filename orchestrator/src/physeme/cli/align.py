"""``physeme align AUDIO --text "..."``: forced alignment of audio to its transcript."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from physeme.align import AlignmentError, align, load_audio, write_textgrid
from physeme.cli.common import OutputFormat, console, err_console, print_json

app = typer.Typer()
"""Holds the one command ``align``; the root app merges it with ``app.add_typer(align.app)``."""


@app.command("align", no_args_is_help=True)
def align_command(
    audio: Annotated[
        Path,
        typer.Argument(
            help=(
                "Audio file: WAV or anything libsndfile reads, any rate and channel count; "
                "or headerless s16le mono PCM (.raw, .pcm) with --rate."
            ),
            exists=True,
            dir_okay=False,
            readable=True,
        ),
    ],
    text: Annotated[
        str, typer.Option("--text", "-t", help="What is said (numbers spelled out as words).")
    ],
    pronounce: Annotated[
        list[str] | None,
        typer.Option(
            "--pronounce",
            metavar="WORD=PHONES",
            help="Pronunciation of a word the dictionary lacks, e.g. 'physeme=F IH Z IY M' "
            "(repeatable).",
        ),
    ] = None,
    rate: Annotated[
        int | None,
        typer.Option(min=1, help="Sampling rate of headerless PCM input, Hz (required for it)."),
    ] = None,
    textgrid: Annotated[
        Path | None,
        typer.Option(
            "--textgrid",
            help="Also write the phones as a Praat TextGrid (tier 'phones') to this file.",
            dir_okay=False,
        ),
    ] = None,
    output: Annotated[
        OutputFormat,
        typer.Option(help="table for people; json: a list of {phone, start_s, end_s}."),
    ] = OutputFormat.table,
) -> None:
    """Align a transcript to its audio: which phone is spoken when, pauses included.

    Phones are Festival radio codes (lowercase ARPAbet, pau for silence); times in seconds.
    """
    pronunciations = dict(parse_pronunciation(entry) for entry in pronounce or [])
    samples, sample_rate = load_audio(audio, raw_rate=rate)
    with err_console.status(f"Aligning {audio.name} ..."):
        timeline = align((samples, sample_rate), text, pronunciations=pronunciations)
    if textgrid is not None:
        write_textgrid(textgrid, timeline)
    if output is OutputFormat.json:
        print_json(timeline.model_dump(mode="json"))
        return
    table = Table("#", "phone", "start (s)", "end (s)", "duration (ms)")
    for index, interval in enumerate(timeline.intervals, start=1):
        table.add_row(
            str(index),
            interval.phone.value,
            f"{interval.start_s:.3f}",
            f"{interval.end_s:.3f}",
            f"{interval.duration_s * 1e3:.0f}",
        )
    console.print(table)
    speech = sum(1 for interval in timeline.intervals if not interval.phone.is_pause)
    console.print(
        f"{speech} phones and {len(timeline) - speech} pauses over {timeline.duration_s:.2f} s"
        + (f"; TextGrid written to {textgrid}" if textgrid is not None else "")
    )


def parse_pronunciation(entry: str) -> tuple[str, str]:
    """Splits a ``--pronounce`` value ``WORD=PHONES``."""
    word, sep, phones = entry.partition("=")
    if not sep or not word.strip() or not phones.strip():
        raise AlignmentError(
            f"--pronounce wants WORD=PHONES, e.g. 'physeme=F IH Z IY M'; got {entry!r}"
        )
    return word.strip(), phones.strip()
