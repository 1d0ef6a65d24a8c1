"""Forced alignment with pocketsphinx: accuracy on the LibriVox clips, resampling, errors."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import soundfile
from physeme.align import (
    AlignmentError,
    OutOfVocabularyError,
    Phone,
    PhoneTimeline,
    align,
    boundary_agreement,
    load_audio,
    read_pocketsphinx_json,
    to_pcm16,
    transcript_words,
)
from scipy.signal import resample_poly

CLIPS = ("0870", "0880", "0890", "0920", "0930")
GOFORWARD = "go forward ten meters"
GOFORWARD_CODES = "pau g ow f ao r w er d t eh n m iy t er z pau"
GOFORWARD_PHONES = tuple(Phone(p) for p in GOFORWARD_CODES.split())


@pytest.fixture(scope="module")
def goforward(goforward_raw: Path) -> tuple[npt.NDArray[np.int16], PhoneTimeline]:
    samples, rate = load_audio(goforward_raw, raw_rate=16_000)
    assert samples.dtype == np.int16 and rate == 16_000
    return samples.astype(np.int16), align((samples, rate), GOFORWARD)


@pytest.mark.parametrize("clip", CLIPS)
def test_boundaries_match_the_reference_alignment(
    clip_file: Callable[[str, str], Path], clip: str
) -> None:
    """>= 90 % of phone end times within 30 ms of the shared pocketsphinx .phone.json."""
    text = clip_file(clip, ".txt").read_text()
    timeline = align(clip_file(clip, ".wav"), text)
    reference = read_pocketsphinx_json(clip_file(clip, ".phone.json"))
    agreement = boundary_agreement(timeline, reference, tolerance_s=0.03)
    print(
        f"{clip}: {agreement.matched}/{agreement.total} boundaries within 30 ms "
        f"({100 * agreement.fraction:.1f} %), mean |error| {agreement.mean_abs_error_s * 1e3:.1f} ms"
    )
    assert agreement.total > 20
    assert agreement.fraction >= 0.9
    duration_s = soundfile.info(str(clip_file(clip, ".wav"))).duration
    assert timeline.start_s == 0.0
    assert timeline.end_s == pytest.approx(duration_s, abs=0.011)
    assert timeline.phones[0] is Phone.PAU and timeline.phones[-1] is Phone.PAU


def test_goforward_phones_and_pauses(
    goforward: tuple[npt.NDArray[np.int16], PhoneTimeline],
) -> None:
    samples, timeline = goforward
    assert timeline.phones == GOFORWARD_PHONES
    assert timeline.end_s == pytest.approx(len(samples) / 16_000)
    assert 0.3 < timeline[1].start_s < 0.6  # speech starts after ~0.46 s of silence


@pytest.mark.parametrize(
    ("rate", "up", "down"), [(44_100, 441, 160), (8_000, 1, 2), (48_000, 3, 1)]
)
def test_resampled_input_aligns_the_same(
    goforward: tuple[npt.NDArray[np.int16], PhoneTimeline],
    rate: int,
    up: int,
    down: int,
) -> None:
    samples, at_16k = goforward
    resampled = resample_poly(samples / 32768.0, up, down)  # float in [-1, 1] at `rate`
    timeline = align((resampled, rate), GOFORWARD)
    assert timeline.phones == GOFORWARD_PHONES
    agreement = boundary_agreement(timeline, at_16k, tolerance_s=0.03)
    assert agreement.fraction >= 0.9, agreement


def test_stereo_float_wav_file_at_44k(
    tmp_path: Path, goforward: tuple[npt.NDArray[np.int16], PhoneTimeline]
) -> None:
    samples, at_16k = goforward
    mono = resample_poly(samples / 32768.0, 441, 160)
    path = tmp_path / "stereo.wav"
    soundfile.write(
        str(path), np.stack([mono, 0.5 * mono], axis=1), 44_100, subtype="FLOAT"
    )
    timeline = align(path, "Go forward, ten meters!")
    assert timeline.phones == GOFORWARD_PHONES
    assert boundary_agreement(timeline, at_16k).fraction >= 0.9


def test_unknown_words_are_named_and_can_be_given(
    goforward: tuple[npt.NDArray[np.int16], PhoneTimeline],
) -> None:
    samples, _ = goforward
    with pytest.raises(OutOfVocabularyError, match="'forwardz', 'xqzt'") as info:
        align((samples, 16_000), "go forwardz xqzt meters xqzt")
    assert info.value.words == ("forwardz", "xqzt")
    timeline = align(
        (samples, 16_000),
        "go forwardz ten meters",
        pronunciations={"forwardz": "F AO1 R W ER0 D Z"},
    )
    assert timeline.phones[1:10] == tuple(
        Phone(p) for p in ["g", "ow", "f", "ao", "r", "w", "er", "d", "z"]
    )
    with pytest.raises(AlignmentError, match="in the dictionary already"):
        align((samples, 16_000), GOFORWARD, pronunciations={"ten": "T EH N"})
    with pytest.raises(AlignmentError, match="unknown phone 'Q'"):
        align((samples, 16_000), "go forwardz", pronunciations={"forwardz": "F Q"})
    with pytest.raises(AlignmentError, match="not a speech phone"):
        align((samples, 16_000), "go forwardz", pronunciations={"forwardz": "F SIL"})


def test_unalignable_input_is_an_error(
    goforward: tuple[npt.NDArray[np.int16], PhoneTimeline],
) -> None:
    samples, _ = goforward
    with pytest.raises(AlignmentError, match="no words"):
        align((samples, 16_000), " ,.! ")
    with pytest.raises(AlignmentError, match="at least 100 ms"):
        align((samples[:800], 16_000), GOFORWARD)
    with pytest.raises(AlignmentError, match="found no alignment"):
        align(
            (np.zeros(16_000, np.int16), 16_000), "he was not an ill disposed young man"
        )
    with pytest.raises(
        AlignmentError, match="headerless audio needs its sampling rate"
    ):
        align(Path("/nonexistent/take.raw"), GOFORWARD)
    with pytest.raises(AlignmentError, match="cannot read audio"):
        align(Path("/nonexistent/take.wav"), GOFORWARD)


def test_transcript_words() -> None:
    assert transcript_words("Go forward, ten meters!") == [
        "go",
        "forward",
        "ten",
        "meters",
    ]
    assert transcript_words("Don't stop -- cold-hearted 'quote'") == [
        "don't",
        "stop",
        "cold",
        "hearted",
        "quote'",
    ]


def test_to_pcm16_scales_mixes_and_resamples() -> None:
    ramp = np.linspace(-1.0, 1.0, 1600)
    assert to_pcm16(ramp, 16_000, 16_000)[[0, -1]].tolist() == [-32768, 32767]
    stereo_int32 = np.stack(
        [np.full(160, 2**30, np.int32), np.zeros(160, np.int32)], axis=1
    )
    assert set(to_pcm16(stereo_int32, 16_000, 16_000).tolist()) == {8192}
    assert len(to_pcm16(np.zeros(44_100), 44_100, 16_000)) == 16_000
    assert len(to_pcm16(np.zeros(8_000, np.int16), 8_000, 16_000)) == 16_000
    for bad in (
        np.zeros(0),
        np.zeros((2, 2, 2)),
        np.zeros(10, np.uint8),
        np.array([np.nan]),
    ):
        with pytest.raises(AlignmentError):
            to_pcm16(bad, 16_000, 16_000)
    with pytest.raises(AlignmentError, match="positive"):
        to_pcm16(np.zeros(10), 0, 16_000)
