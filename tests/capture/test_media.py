"""Audio, transcript and phone labels attached to a take."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile  # type: ignore[import-untyped]
from physeme.capture import (
    CaptureError,
    MarkerTake,
    attach_media,
    read_audio,
    read_phone_labels,
    read_transcript,
)

CLIP = "speech/librivox/sense_and_sensibility_01_austen_64kb-0870"


def test_librivox_clip_attaches(shared_data: Path) -> None:
    stem = shared_data / CLIP
    audio = read_audio(f"{stem}.wav", expected_rate_hz=16000)
    assert audio.sample_rate_hz == 16000 and audio.channels == 1
    frames = int(np.ceil(audio.duration_s * 120))
    take = MarkerTake(positions=np.zeros((frames, 1, 3)), marker_names=("a",), rate_hz=120.0)
    full = attach_media(
        take, audio=f"{stem}.wav", transcript=f"{stem}.txt", phones=f"{stem}.phone.json"
    )
    assert full.audio == audio
    assert full.transcript is not None and full.transcript.startswith("and mister john dashwood")
    assert full.phones is not None and len(full.phones) > 20
    assert full.phones.end_s <= audio.duration_s + 0.05


def test_audio_checks(tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(CaptureError, match="is sampled at 16000 Hz, expected 48000 Hz"):
        read_audio(shared_data / f"{CLIP}.wav", expected_rate_hz=48000)
    garbage = tmp_path / "noise.wav"
    garbage.write_bytes(b"RIFF\x00\x00not really a wave file")
    with pytest.raises(CaptureError, match=r"noise\.wav: is not readable audio"):
        read_audio(garbage)
    flac = tmp_path / "clip.flac"
    soundfile.write(flac, np.zeros(1600), 16000)
    with pytest.raises(CaptureError, match="is FLAC audio; a WAV file is required"):
        read_audio(flac)
    with pytest.raises(CaptureError, match="absent.wav: no such file"):
        read_audio(tmp_path / "absent.wav")


def test_transcript_checks(tmp_path: Path) -> None:
    path = tmp_path / "t.txt"
    path.write_text("  go\tforward \n ten meters\n")
    assert read_transcript(path) == "go forward ten meters"
    path.write_text(" \n")
    with pytest.raises(CaptureError, match="is an empty transcript"):
        read_transcript(path)


def test_labels_past_the_end_of_the_markers_are_rejected(
    shared_data: Path, small_take: MarkerTake
) -> None:
    labels = shared_data / f"{CLIP}.phone.json"
    assert read_phone_labels(labels).end_s > 5.0
    with pytest.raises(CaptureError, match=r"labels end at \d+\.\d+ s, after the markers end"):
        attach_media(small_take, phones=labels)


def test_bad_label_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "labels.lab"
    path.write_text("0.1 0.2 zzz-not-a-phone\n")
    with pytest.raises(CaptureError) as info:
        read_phone_labels(path)
    assert str(path) in str(info.value)
