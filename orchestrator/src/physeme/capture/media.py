"""A take's audio, transcript and phone labels: check them and attach them to the markers.

Audio time 0 is marker frame 0 (the capture system starts both together); labels are
seconds on that clock.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import soundfile  # type: ignore[import-untyped]

from physeme.capture.errors import CaptureError
from physeme.capture.take import AudioTrack, MarkerTake
from physeme.errors import PhysemeError

if TYPE_CHECKING:
    from physeme.align.phones import PhoneTimeline

#: How far (seconds) labels may run past the end of the audio (or markers) they describe.
LABEL_END_TOLERANCE_S = 0.05


def read_audio(path: Path | str, *, expected_rate_hz: int | None = None) -> AudioTrack:
    """Checks a WAV file (header only; samples are not loaded).

    Args:
        path: The .wav file.
        expected_rate_hz: The sample rate it must have (e.g. 16000 for the aligner).

    Raises:
        CaptureError: The file is missing, not a readable WAV file, empty, or at another
            sample rate than ``expected_rate_hz``.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    try:
        info = soundfile.info(str(path))
    except (RuntimeError, soundfile.LibsndfileError) as err:
        raise CaptureError.in_file(path, f"is not readable audio ({err})") from None
    if info.format not in {"WAV", "WAVEX"}:
        raise CaptureError.in_file(path, f"is {info.format} audio; a WAV file is required")
    if info.frames == 0:
        raise CaptureError.in_file(path, "holds no audio samples")
    if expected_rate_hz is not None and info.samplerate != expected_rate_hz:
        raise CaptureError.in_file(
            path, f"is sampled at {info.samplerate} Hz, expected {expected_rate_hz} Hz"
        )
    return AudioTrack(
        path=path,
        sample_rate_hz=int(info.samplerate),
        samples=int(info.frames),
        channels=int(info.channels),
    )


def read_transcript(path: Path | str) -> str:
    """Reads a transcript (.txt, UTF-8): the words, whitespace collapsed to single spaces.

    Raises:
        CaptureError: The file is missing, not UTF-8 text, or has no words.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    try:
        words = path.read_text(encoding="utf-8").split()
    except UnicodeDecodeError:
        raise CaptureError.in_file(path, "is not a text file (not UTF-8)") from None
    if not words:
        raise CaptureError.in_file(path, "is an empty transcript")
    return " ".join(words)


def read_phone_labels(path: Path | str) -> PhoneTimeline:
    """Reads phone labels (TextGrid, .lab or JSON) through :func:`physeme.align.read_timeline`.

    Raises:
        CaptureError: The file is missing or cannot be read as a phone timeline.
    """
    from physeme.align.files import read_timeline

    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    try:
        return read_timeline(path)
    except PhysemeError as err:
        message = str(err)
        raise CaptureError(message if str(path) in message else f"{path}: {message}") from None


def attach_media(
    take: MarkerTake,
    *,
    audio: Path | str | None = None,
    transcript: Path | str | None = None,
    phones: Path | str | None = None,
    expected_audio_rate_hz: int | None = None,
) -> MarkerTake:
    """Returns the take with its audio, transcript and phone labels checked and attached.

    Args:
        take: The markers.
        audio: A WAV file recorded with the markers.
        transcript: A .txt file of what was said.
        phones: A phone label file (TextGrid, .lab, JSON).
        expected_audio_rate_hz: The sample rate the audio must have.

    Raises:
        CaptureError: A file is unusable, or the labels run past the end of the audio
            (of the markers, without audio) by more than :data:`LABEL_END_TOLERANCE_S`.
    """
    track = read_audio(audio, expected_rate_hz=expected_audio_rate_hz) if audio else take.audio
    text = read_transcript(transcript) if transcript else take.transcript
    timeline = read_phone_labels(phones) if phones else take.phones
    if timeline is not None and phones is not None:
        limit = track.duration_s if track is not None else take.duration_s
        what = "audio" if track is not None else "markers"
        if timeline.end_s > limit + LABEL_END_TOLERANCE_S:
            raise CaptureError.in_file(
                phones,
                f"labels end at {timeline.end_s:.3f} s, after the {what} end at {limit:.3f} s",
            )
    return dataclasses.replace(take, audio=track, transcript=text, phones=timeline)
