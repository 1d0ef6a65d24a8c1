"""The speech side of a generated capture: corpus → audio, transcript, phones, activations.

:func:`generate_speech_takes` makes, for every take of a
:func:`~physeme.capture.speech.corpus.speech_corpus`:

1. the audio: espeak-ng speaks the word (:func:`~physeme.capture.speech.espeak.synthesize`)
   at a rate and pitch drawn per take around 140 wpm and 50 (a speaker never says a word
   twice alike), with :data:`LEAD_SILENCE_S` of silence added before and
   :data:`TAIL_SILENCE_S` after, so a take starts and ends on the neutral face;
2. the phone timeline from espeak-ng's own phoneme events
   (:func:`~physeme.capture.speech.phonemes.timeline_from_events`), over exactly the
   audio's length;
3. the ground-truth signals at :data:`~physeme.capture.speech.coarticulation.FRAME_RATE_HZ`:
   muscle activations (#frames × 39) and jaw (#frames × 3) by Cohen–Massaro
   coarticulation of the phone targets, with seeded per-take variation.

Files, per take, in ``out_dir/<split>/`` (``corpus`` or ``heldout``), all named after the
take (e.g. ``003_moon_r0``): ``.wav`` (16-bit mono, espeak's 22 050 Hz), ``.txt``
(transcript), ``.TextGrid`` (tier ``phones``), ``.phones.json`` (Physeme timeline JSON;
both read by :func:`physeme.align.read_timeline`) and ``.signals.npz``: ``activations``
(#frames × #muscles float64, in [0, 1]), ``jaw`` (#frames × 3 float64: opening deg, left
and right condyle slide mm), ``muscle_names``, ``jaw_channels``, ``rate_hz``,
``times_s``. ``out_dir/manifest.json`` lists the takes, the corpus's phone counts and the
generation's timings; :func:`load_speech_takes` reads it all back.

The forward simulation of the signals into marker trajectories (and the C3D files) is a
separate step: it needs only :attr:`SpeechTake.activations`, :attr:`SpeechTake.jaw` and
:attr:`SpeechTake.rate_hz`; the markers' frame k is at time k / rate_hz, audio time 0.

Deterministic: the same corpus and seed give the same audio, transcripts and label files
byte for byte, and the same arrays (the .npz archive's entries carry a write time).
"""

from __future__ import annotations

import dataclasses
import json
import time
import zlib
from collections.abc import Callable, Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
import soundfile  # type: ignore[import-untyped]

from physeme.align.files import read_timeline_json, write_timeline_json
from physeme.align.phones import PhoneTimeline
from physeme.align.textgrid import write_textgrid
from physeme.capture.speech.coarticulation import (
    DEFAULT_VARIATION,
    FRAME_RATE_HZ,
    Articulation,
    Variation,
    coarticulate,
    frame_times,
)
from physeme.capture.speech.corpus import CorpusSize, CorpusTake, speech_corpus
from physeme.capture.speech.errors import SpeechSynthesisError
from physeme.capture.speech.espeak import DEFAULT_PITCH, DEFAULT_RATE_WPM, Synthesis, synthesize
from physeme.capture.speech.phonemes import timeline_from_events
from physeme.capture.speech.targets import JAW_CHANNELS, target_arrays

LEAD_SILENCE_S: Final = 0.2
"""Silence before each word, seconds."""

TAIL_SILENCE_S: Final = 0.2
"""Silence after each word (after espeak's own short end pause), seconds."""

RATE_JITTER_WPM: Final = 12
"""Per-take speaking rate: DEFAULT_RATE_WPM ± this (uniform, rounded), words per minute."""

PITCH_JITTER: Final = 6
"""Per-take pitch: DEFAULT_PITCH ± this (uniform, rounded), espeak's 0–100 scale."""

MANIFEST: Final = "manifest.json"
"""Name of the manifest in the output folder."""

PREVIEW: Final = "preview.png"
"""Name of the plotted take in the output folder."""

_SPLIT_CODES: Final = {"corpus": 0, "heldout": 1}


@dataclasses.dataclass(frozen=True, eq=False)
class SpeechTake:
    """One generated take: audio, transcript, phones and the ground-truth signals.

    Attributes:
        name: Unique take name, e.g. ``"003_moon_r0"``; the stem of its files.
        split: ``"corpus"`` (physeme store) or ``"heldout"`` (synthesis demo).
        transcript: What is said.
        repetition: 0-based repetition of the word.
        timeline: Phones over ``[0, duration_s]``, from the TTS's events.
        activations: #frames × #muscles float64, in [0, 1].
        jaw: #frames × 3 float64: opening (deg), left and right condyle slide (mm).
        muscle_names: Column names of ``activations`` (the generated face's muscles).
        rate_hz: Frames per second of ``activations`` and ``jaw``.
        audio_rate_hz: Sampling rate of the audio, Hz.
        audio_samples: Samples in the audio.
        rate_wpm: espeak-ng's speaking rate for this take.
        pitch: espeak-ng's base pitch for this take.
        audio_path: The .wav file.
        transcript_path: The .txt file.
        textgrid_path: The .TextGrid file.
        timeline_path: The .phones.json file.
        signals_path: The .signals.npz file.
    """

    name: str
    split: Literal["corpus", "heldout"]
    transcript: str
    repetition: int
    timeline: PhoneTimeline
    activations: npt.NDArray[np.float64]
    jaw: npt.NDArray[np.float64]
    muscle_names: tuple[str, ...]
    rate_hz: float
    audio_rate_hz: int
    audio_samples: int
    rate_wpm: int
    pitch: int
    audio_path: Path
    transcript_path: Path
    textgrid_path: Path
    timeline_path: Path
    signals_path: Path

    @property
    def duration_s(self) -> float:
        """Length of the audio (= the timeline's end), seconds."""
        return self.audio_samples / self.audio_rate_hz

    @property
    def n_frames(self) -> int:
        """Number of signal frames."""
        return int(self.activations.shape[0])

    def times_s(self) -> npt.NDArray[np.float64]:
        """#frames frame times ``k / rate_hz``, seconds."""
        return np.arange(self.n_frames, dtype=np.float64) / self.rate_hz


def _seed_sequence(seed: int, take: CorpusTake) -> np.random.SeedSequence:
    """The take's own random stream: a function of the seed, the word and the repetition."""
    word = zlib.crc32(take.word.text.encode("utf-8"))
    return np.random.SeedSequence([seed, word, take.repetition, _SPLIT_CODES[take.split]])


def _speak(take: CorpusTake, seed: int) -> Synthesis:
    rng = np.random.default_rng(_seed_sequence(seed, take).spawn(2)[0])
    rate = DEFAULT_RATE_WPM + round(rng.uniform(-RATE_JITTER_WPM, RATE_JITTER_WPM))
    pitch = DEFAULT_PITCH + round(rng.uniform(-PITCH_JITTER, PITCH_JITTER))
    return synthesize(take.transcript, rate_wpm=rate, pitch=pitch)


def take_signals(
    take: CorpusTake,
    timeline: PhoneTimeline,
    seed: int,
    times_s: npt.ArrayLike,
    *,
    variation: Variation = DEFAULT_VARIATION,
) -> Articulation:
    """A take's ground-truth signals at any times, exactly as generated at its frames.

    Args:
        take: The corpus take (its word, repetition and split choose its random stream).
        timeline: The take's phone timeline.
        seed: The generation's seed.
        times_s: Times to evaluate, seconds.
        variation: The generation's variation.

    Returns:
        The signals, with the segment targets used (after variation).
    """
    rng = np.random.default_rng(_seed_sequence(seed, take).spawn(2)[1])
    return coarticulate(timeline, times_s, targets=target_arrays(), rng=rng, variation=variation)


def _write_take(
    take: CorpusTake, synthesis: Synthesis, seed: int, folder: Path, variation: Variation
) -> SpeechTake:
    rate = synthesis.rate_hz
    lead, tail = round(LEAD_SILENCE_S * rate), round(TAIL_SILENCE_S * rate)
    audio = np.concatenate([np.zeros(lead, np.int16), synthesis.samples, np.zeros(tail, np.int16)])
    timeline = timeline_from_events(
        synthesis.events, len(synthesis.samples), rate, lead_samples=lead, tail_samples=tail
    )
    times = frame_times(timeline.end_s, FRAME_RATE_HZ)
    signals = take_signals(take, timeline, seed, times, variation=variation)
    paths = {
        key: folder / f"{take.name}{suffix}"
        for key, suffix in (
            ("audio", ".wav"),
            ("transcript", ".txt"),
            ("textgrid", ".TextGrid"),
            ("timeline", ".phones.json"),
            ("signals", ".signals.npz"),
        )
    }
    try:
        soundfile.write(str(paths["audio"]), audio, rate, subtype="PCM_16", format="WAV")
        paths["transcript"].write_text(take.transcript + "\n", encoding="utf-8")
    except (OSError, RuntimeError) as err:
        raise SpeechSynthesisError(f"cannot write take {take.name} in {folder}: {err}") from None
    write_textgrid(paths["textgrid"], timeline)
    write_timeline_json(paths["timeline"], timeline)
    np.savez_compressed(
        paths["signals"],
        activations=signals.activations,
        jaw=signals.jaw,
        muscle_names=np.array(signals.muscle_names),
        jaw_channels=np.array(JAW_CHANNELS),
        rate_hz=np.float64(FRAME_RATE_HZ),
        times_s=times,
    )
    return SpeechTake(
        name=take.name,
        split=take.split,
        transcript=take.transcript,
        repetition=take.repetition,
        timeline=timeline,
        activations=signals.activations,
        jaw=signals.jaw,
        muscle_names=signals.muscle_names,
        rate_hz=FRAME_RATE_HZ,
        audio_rate_hz=rate,
        audio_samples=len(audio),
        rate_wpm=synthesis.rate_wpm,
        pitch=synthesis.pitch,
        audio_path=paths["audio"],
        transcript_path=paths["transcript"],
        textgrid_path=paths["textgrid"],
        timeline_path=paths["timeline"],
        signals_path=paths["signals"],
    )


def _manifest_entry(take: SpeechTake, out_dir: Path) -> dict[str, Any]:
    return {
        "name": take.name,
        "split": take.split,
        "transcript": take.transcript,
        "repetition": take.repetition,
        "phones": [phone.value for phone in take.timeline.phones],
        "duration_s": take.duration_s,
        "frames": take.n_frames,
        "rate_hz": take.rate_hz,
        "audio_rate_hz": take.audio_rate_hz,
        "audio_samples": take.audio_samples,
        "rate_wpm": take.rate_wpm,
        "pitch": take.pitch,
        "files": {
            "audio": take.audio_path.relative_to(out_dir).as_posix(),
            "transcript": take.transcript_path.relative_to(out_dir).as_posix(),
            "textgrid": take.textgrid_path.relative_to(out_dir).as_posix(),
            "timeline": take.timeline_path.relative_to(out_dir).as_posix(),
            "signals": take.signals_path.relative_to(out_dir).as_posix(),
        },
    }


def generate_speech_takes(
    out_dir: Path | str,
    corpus_size: CorpusSize = "demo",
    seed: int = 0,
    *,
    repetitions: int | None = None,
    include_heldout: bool = True,
    words: Collection[str] | None = None,
    heldout: Sequence[str] | None = None,
    variation: Variation = DEFAULT_VARIATION,
    workers: int = 2,
    plot: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[SpeechTake]:
    """Generates the speech side of the capture: per take audio, transcript, phones, signals.

    Args:
        out_dir: Output folder (created; files of the same names are replaced).
        corpus_size: ``"demo"`` or ``"full"`` (see :mod:`~physeme.capture.speech.corpus`).
        seed: Seeds the per-take speaking rate, pitch and signal variation.
        repetitions: Repetitions of each corpus word; default by size.
        include_heldout: Also make the held-out words' takes (``out_dir/heldout``).
        words: Only the corpus takes of these words (None: every word of the size).
        heldout: Which held-out words (None: all of them, when ``include_heldout``).
        variation: Size of the per-take signal variation.
        workers: Syntheses run in parallel (each is its own process).
        plot: Write ``out_dir/preview.png`` of the corpus take with the most phones.
        progress: Called with (takes done, takes in all) after each take.

    Returns:
        The takes, corpus takes first, in recording order.

    Raises:
        SpeechSynthesisError: espeak-ng is missing or failed, or a file cannot be written.
        ValueError: Unknown corpus size or repetitions < 1.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    chosen_heldout = (
        (tuple(heldout) if heldout is not None else _heldout(True)) if include_heldout else ()
    )
    corpus = speech_corpus(corpus_size, repetitions=repetitions, heldout=chosen_heldout)
    if words is not None:
        unknown = sorted(set(words) - {w.text for w in corpus.words})
        if unknown:
            raise ValueError(f"not words of the {corpus_size} corpus: {unknown}")
        corpus = dataclasses.replace(
            corpus,
            takes=tuple(t for t in corpus.takes if t.split == "heldout" or t.word.text in words),
        )
    for split in {take.split for take in corpus.takes}:
        (out / split).mkdir(parents=True, exist_ok=True)
    target_arrays()  # build the targets (and the face's muscle list) once, up front
    takes: list[SpeechTake] = []
    synthesis_s = 0.0
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        syntheses = pool.map(lambda t: _timed(_speak, t, seed), corpus.takes)
        for take, (synthesis, seconds) in zip(corpus.takes, syntheses, strict=True):
            synthesis_s += seconds
            takes.append(_write_take(take, synthesis, seed, out / take.split, variation))
            if progress is not None:
                progress(len(takes), len(corpus.takes))
    generated_s = time.perf_counter() - started
    preview = None
    if plot:
        from physeme.capture.speech.plot import plot_speech_take

        corpus_takes = [t for t in takes if t.split == "corpus"] or takes
        shown = max(corpus_takes, key=lambda t: len(t.timeline))
        preview = plot_speech_take(shown, out / PREVIEW)
    corpus_only = [t for t in takes if t.split == "corpus"]
    manifest = {
        "format": "physeme-speech-capture",
        "version": 1,
        "corpus_size": corpus.size,
        "repetitions": corpus.repetitions,
        "seed": seed,
        "variation": dataclasses.asdict(variation),
        "frame_rate_hz": FRAME_RATE_HZ,
        "jaw_channels": list(JAW_CHANNELS),
        "muscle_names": list(takes[0].muscle_names),
        "words": [word.text for word in corpus.words],
        "phone_counts": {p.value: n for p, n in corpus.phone_counts().items()},
        "totals": {
            "takes": len(corpus_only),
            "heldout_takes": len(takes) - len(corpus_only),
            "frames": sum(t.n_frames for t in corpus_only),
            "audio_s": sum(t.duration_s for t in corpus_only),
            "speech_s": sum(_speech_s(t) for t in corpus_only),
        },
        "timings_s": {
            "synthesis_cpu_sum": synthesis_s,
            "generation_wall": generated_s,
            "total_wall": time.perf_counter() - started,
        },
        "preview": preview.name if preview is not None else None,
        "takes": [_manifest_entry(t, out) for t in takes],
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return takes


def _heldout(include: bool) -> tuple[str, ...]:
    from physeme.capture.speech.corpus import HELDOUT_WORDS

    return HELDOUT_WORDS if include else ()


def _timed(
    function: Callable[[CorpusTake, int], Synthesis], take: CorpusTake, seed: int
) -> tuple[Synthesis, float]:
    started = time.perf_counter()
    return function(take, seed), time.perf_counter() - started


def _speech_s(take: SpeechTake) -> float:
    """Seconds of a take that are not pause."""
    return sum(i.duration_s for i in take.timeline.intervals if not i.phone.is_pause)


def read_manifest(out_dir: Path | str) -> dict[str, Any]:
    """The manifest of a generated speech capture.

    Raises:
        SpeechSynthesisError: It is missing or not a speech-capture manifest.
    """
    path = Path(out_dir) / MANIFEST
    try:
        manifest: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise SpeechSynthesisError(f"cannot read {path}: {err}") from None
    if manifest.get("format") != "physeme-speech-capture":
        raise SpeechSynthesisError(f"{path} is not a speech-capture manifest")
    return manifest


def load_speech_takes(out_dir: Path | str) -> list[SpeechTake]:
    """Reads back what :func:`generate_speech_takes` wrote.

    Args:
        out_dir: The output folder (with ``manifest.json``).

    Returns:
        The takes in manifest order, signals and timelines loaded.

    Raises:
        SpeechSynthesisError: The manifest or a take's files are missing or unreadable.
        LabelError: A timeline file is malformed.
    """
    out = Path(out_dir)
    takes = []
    for entry in read_manifest(out)["takes"]:
        files = {key: out / value for key, value in entry["files"].items()}
        try:
            with np.load(files["signals"]) as data:
                activations = np.asarray(data["activations"], dtype=np.float64)
                jaw = np.asarray(data["jaw"], dtype=np.float64)
                names = tuple(str(n) for n in data["muscle_names"])
                rate_hz = float(data["rate_hz"])
        except (OSError, KeyError, ValueError) as err:
            raise SpeechSynthesisError(f"cannot read {files['signals']}: {err}") from None
        takes.append(
            SpeechTake(
                name=entry["name"],
                split=entry["split"],
                transcript=entry["transcript"],
                repetition=int(entry["repetition"]),
                timeline=read_timeline_json(files["timeline"]),
                activations=activations,
                jaw=jaw,
                muscle_names=names,
                rate_hz=rate_hz,
                audio_rate_hz=int(entry["audio_rate_hz"]),
                audio_samples=int(entry["audio_samples"]),
                rate_wpm=int(entry["rate_wpm"]),
                pitch=int(entry["pitch"]),
                audio_path=files["audio"],
                transcript_path=files["transcript"],
                textgrid_path=files["textgrid"],
                timeline_path=files["timeline"],
                signals_path=files["signals"],
            )
        )
    return takes
