"""Forced alignment of audio to its transcript with pocketsphinx.

The transcript is normalized (lowercase; words are runs of letters, digits and inner
apostrophes; everything else separates words), each word is looked up in the bundled
CMU dictionary (``cmudict-en-us.dict``; its pronunciation variants are all allowed), and
pocketsphinx's default en-us acoustic model aligns it in two passes, the way
``pocketsphinx -phone_align yes align`` does: a word pass (optional silences between
words allowed, no best-path rescoring) and a phone pass over the same audio. Times are
on pocketsphinx's 10 ms frame grid.

Words the dictionary lacks are an error naming them, unless their pronunciations are
given. Audio of any rate and channel count is mixed down to mono and resampled to the
model's 16 kHz first.

Each call builds its own decoder (about 0.1 s to load the model) and shares no state with
other calls.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy.typing as npt
from pocketsphinx import Decoder  # type: ignore[import-untyped]

from physeme.align.audio import load_audio, to_pcm16
from physeme.align.errors import AlignmentError, OutOfVocabularyError, UnknownPhoneError
from physeme.align.phones import BOUNDARY_TOLERANCE_S, Label, PhoneTimeline, to_phone

MODEL_RATE_HZ = 16_000
"""Sampling rate of the bundled acoustic model; all audio is resampled to it."""

MIN_DURATION_S = 0.1
"""Shortest audio the aligner accepts, seconds."""

_WORD = re.compile(r"[^\W_]+(?:'[^\W_]+)*'?")

AudioInput = Path | str | tuple[npt.ArrayLike, int]
"""A file (see :func:`~physeme.align.audio.load_audio`) or ``(samples, rate_hz)``."""


def transcript_words(text: str) -> list[str]:
    """The words the aligner looks up for a transcript (see the module docs).

    Args:
        text: The transcript, e.g. ``"Go forward, ten meters!"``.

    Returns:
        The normalized words, e.g. ``["go", "forward", "ten", "meters"]``.
    """
    return _WORD.findall(text.lower())


def _arpabet(word: str, phones: str) -> str:
    """Validates a user pronunciation and writes it the way the dictionary does."""
    codes = []
    for label in phones.split():
        try:
            phone = to_phone(label)
        except UnknownPhoneError:
            raise AlignmentError(f"pronunciation of {word!r}: unknown phone {label!r}") from None
        if phone.is_pause:
            raise AlignmentError(f"pronunciation of {word!r}: {label!r} is not a speech phone")
        codes.append(phone.value.upper())
    if not codes:
        raise AlignmentError(f"pronunciation of {word!r} is empty")
    return " ".join(codes)


def _decoder(words: list[str], pronunciations: Mapping[str, str]) -> Decoder:
    decoder = Decoder(lm=None, bestpath=False, loglevel="FATAL")
    for word, phones in pronunciations.items():
        key = word.lower()
        if decoder.lookup_word(key) is not None:
            raise AlignmentError(
                f"{word!r} is in the dictionary already ({decoder.lookup_word(key)}); "
                "pronunciations are for words it lacks"
            )
        try:
            decoder.add_word(key, _arpabet(word, phones), True)
        except RuntimeError as err:
            raise AlignmentError(
                f"pocketsphinx refused the pronunciation of {word!r}: {err}"
            ) from None
    unknown = [w for w in dict.fromkeys(words) if decoder.lookup_word(w) is None]
    if unknown:
        raise OutOfVocabularyError(unknown)
    return decoder


def _decode(decoder: Decoder, pcm: bytes) -> None:
    decoder.start_utt()
    decoder.process_raw(pcm, no_search=False, full_utt=True)
    decoder.end_utt()


def align(
    audio: AudioInput,
    text: str,
    *,
    pronunciations: Mapping[str, str] | None = None,
) -> PhoneTimeline:
    """Aligns a transcript to audio: which phone is spoken when, pauses included.

    Args:
        audio: A file (WAV or anything soundfile reads; headerless PCM needs
            :func:`~physeme.align.audio.load_audio` with its rate first), or
            ``(samples, rate_hz)`` with samples #frames or #frames × #channels, signed
            integers at full scale or floats in [-1, 1]. Any rate; resampled to 16 kHz.
        text: What is said, in order. Punctuation and case do not matter; numbers must be
            spelled out.
        pronunciations: ARPAbet pronunciations of words the dictionary lacks, e.g.
            ``{"physeme": "F IH Z IY M"}`` (stress digits allowed; Festival codes too).

    Returns:
        The timeline over ``[0, duration of the audio]`` (or the last aligned frame, if
        later), in Festival codes; silence before, between and after words is ``pau``.

    Raises:
        OutOfVocabularyError: Words of ``text`` are not in the dictionary (it names them).
        AlignmentError: The audio cannot be read or is too short, the transcript is empty,
            or pocketsphinx finds no alignment (the audio does not say ``text``).
    """
    words = transcript_words(text)
    if not words:
        raise AlignmentError(f"the transcript has no words: {text!r}")
    samples, rate = load_audio(audio) if isinstance(audio, Path | str) else audio
    pcm = to_pcm16(samples, int(rate), MODEL_RATE_HZ)
    duration_s = len(pcm) / MODEL_RATE_HZ
    if duration_s < MIN_DURATION_S:
        raise AlignmentError(
            f"the audio is {duration_s * 1e3:.0f} ms long; at least {MIN_DURATION_S * 1e3:.0f} ms "
            "are needed"
        )
    decoder = _decoder(words, pronunciations or {})
    frame_rate = float(decoder.config["frate"])
    data = pcm.tobytes()
    sentence = " ".join(words)
    try:
        decoder.set_align_text(sentence)
        _decode(decoder, data)
        if decoder.hyp() is None:
            raise AlignmentError(_no_alignment(sentence, duration_s))
        decoder.set_alignment()
        _decode(decoder, data)
        alignment = decoder.get_alignment()
    except RuntimeError as err:
        raise AlignmentError(f"{_no_alignment(sentence, duration_s)} ({err})") from None
    if alignment is None:
        raise AlignmentError(_no_alignment(sentence, duration_s))
    labels = [
        Label(phone.name, phone.start / frame_rate, (phone.start + phone.duration) / frame_rate)
        for phone in alignment.phones()
    ]
    if not labels:
        raise AlignmentError(_no_alignment(sentence, duration_s))
    if labels[0].start_s > BOUNDARY_TOLERANCE_S:
        labels.insert(0, Label("", 0.0, labels[0].start_s))
    if labels[-1].end_s < duration_s - BOUNDARY_TOLERANCE_S:
        labels.append(Label("", labels[-1].end_s, duration_s))
    return PhoneTimeline.from_labels(labels, where="pocketsphinx alignment")


def _no_alignment(sentence: str, duration_s: float) -> str:
    return (
        f"pocketsphinx found no alignment of {sentence!r} to {duration_s:.2f} s of audio "
        "(does the audio say exactly this?)"
    )
