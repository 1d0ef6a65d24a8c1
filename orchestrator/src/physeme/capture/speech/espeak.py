"""Speech synthesis with espeak-ng through its C library, with the TTS's own phoneme timings.

espeak-ng's library (``libespeak-ng.so.1``, Debian package ``libespeak-ng1``, installed
with ``espeak-ng``) is called through :mod:`ctypes` in synchronous retrieval mode with
phoneme events enabled (``espeakINITIALIZE_PHONEME_EVENTS``): the synthesis callback
receives the audio in blocks and, with them, the events that fall in them. An
``espeakEVENT_PHONEME`` event carries the phoneme's espeak mnemonic (``id.string``, e.g.
``"tS"``, ``"i:"``) and its ``sample`` field, the index of the output sample where the
phoneme starts (``audio_position`` is the same time rounded to milliseconds). These
events are how the synthesizer itself segments its output: no aligner is involved.

Why not the alternatives: ``espeak-ng --pho`` writes phoneme durations only with an
MBROLA voice (``mb-en1``, ``mb-us1``), and neither MBROLA nor its voices are installed
on Debian by default; ``-x`` / ``--ipa`` give phonemes without times; forced alignment
(:func:`physeme.align.align`) would estimate what the events state exactly.

**A fresh synthesizer per text.** libespeak-ng keeps synthesis state in static variables
across utterances (e.g. the pitch-flutter phase in ``wavegen.c``), so in one process the
same text comes out a few pitch periods longer or shorter depending on what was said
before. The library therefore runs in a server process (``_espeak_server.py``, standard
library only) that initializes it once and forks for every text: each synthesis starts
from the same just-initialized state, so samples and events are a function of the
arguments alone, at tens of milliseconds per word. There is one server per concurrent
caller (started on demand, ended at exit); calls may come from parallel threads.
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
import numpy.typing as npt

from physeme.capture.speech.errors import SpeechSynthesisError

DEFAULT_VOICE: Final = "en-us"
"""espeak-ng voice (American English, the dialect of the CMU phone set)."""

DEFAULT_RATE_WPM: Final = 140
"""Speaking rate, words per minute (espeak-ng's default is 175; slower reads clearer)."""

DEFAULT_PITCH: Final = 50
"""Base pitch, espeak-ng's 0–100 scale (its default)."""

RATE_RANGE_WPM: Final = (80, 450)
"""Speaking rates espeak-ng accepts, words per minute."""

_SERVER: Final = Path(__file__).with_name("_espeak_server.py")


@dataclasses.dataclass(frozen=True)
class PhonemeEvent:
    """One ``espeakEVENT_PHONEME``: a phoneme starts at an output sample.

    Attributes:
        name: espeak's phoneme mnemonic, e.g. ``"b"``, ``"i:"``, ``"tS"``, ``"_:"`` (pause).
        sample: Index of the output sample where the phoneme starts (at the output rate).
        text_position: 1-based character position in the text the phoneme belongs to.
    """

    name: str
    sample: int
    text_position: int


@dataclasses.dataclass(frozen=True, eq=False)
class Synthesis:
    """What espeak-ng produced for one text.

    Attributes:
        samples: #samples int16, mono, full scale.
        rate_hz: Sampling rate, Hz.
        events: The phoneme events in output order (samples non-decreasing).
        text: The text spoken.
        voice: The espeak-ng voice name.
        rate_wpm: Speaking rate, words per minute.
        pitch: Base pitch on espeak's 0–100 scale.
    """

    samples: npt.NDArray[np.int16]
    rate_hz: int
    events: tuple[PhonemeEvent, ...]
    text: str
    voice: str
    rate_wpm: int
    pitch: int

    @property
    def duration_s(self) -> float:
        """Length of the audio, seconds."""
        return len(self.samples) / self.rate_hz


def synthesize(
    text: str,
    *,
    voice: str = DEFAULT_VOICE,
    rate_wpm: int = DEFAULT_RATE_WPM,
    pitch: int = DEFAULT_PITCH,
) -> Synthesis:
    """Speaks ``text`` with espeak-ng and returns the audio and its phoneme events.

    The same arguments give the same samples and events on every call (see the module
    docs: each call is a fresh process).

    Args:
        text: Plain UTF-8 text (not SSML), e.g. ``"cheese"``.
        voice: espeak-ng voice name.
        rate_wpm: Speaking rate, words per minute, within :data:`RATE_RANGE_WPM`.
        pitch: Base pitch, 0–100.

    Returns:
        The audio (int16, mono, 22 050 Hz for espeak's own voices) and the phoneme
        events, each with the output sample where its phoneme starts.

    Raises:
        SpeechSynthesisError: The library is missing, the voice is unknown, a parameter
            is out of range, the text is empty, or synthesis failed.
    """
    if not text.strip():
        raise SpeechSynthesisError("nothing to say: the text is empty")
    if not RATE_RANGE_WPM[0] <= rate_wpm <= RATE_RANGE_WPM[1]:
        raise SpeechSynthesisError(
            f"rate_wpm must be in [{RATE_RANGE_WPM[0]}, {RATE_RANGE_WPM[1]}], got {rate_wpm}"
        )
    if not 0 <= pitch <= 100:
        raise SpeechSynthesisError(f"pitch must be in [0, 100], got {pitch}")
    request = {"text": text, "voice": voice, "rate": rate_wpm, "pitch": pitch}
    server = _POOL.take()
    try:
        header, audio = server.ask(request)
    except SpeechSynthesisError:
        server.close()
        raise
    _POOL.give_back(server)
    if "error" in header:
        raise SpeechSynthesisError(f"espeak-ng synthesis of {text!r} failed: {header['error']}")
    events = tuple(PhonemeEvent(str(n), int(s), int(p)) for n, s, p in header["events"])
    samples = np.frombuffer(audio, dtype=np.int16).copy()
    if len(samples) == 0 or not events:
        raise SpeechSynthesisError(f"espeak-ng produced no speech for {text!r}")
    return Synthesis(
        samples=samples,
        rate_hz=int(header["rate_hz"]),
        events=events,
        text=text,
        voice=voice,
        rate_wpm=rate_wpm,
        pitch=pitch,
    )


class _Server:
    """One synthesis server process (see the module docs)."""

    def __init__(self) -> None:
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-I", "-S", str(_SERVER)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
        except OSError as err:
            raise SpeechSynthesisError(f"cannot start the espeak-ng server: {err}") from None

    def ask(self, request: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        stdin, stdout = self._pipes()
        try:
            stdin.write(json.dumps(request).encode() + b"\n")
            stdin.flush()
            line = stdout.readline()
            if not line:
                raise SpeechSynthesisError("the espeak-ng server ended unexpectedly")
            header: dict[str, Any] = json.loads(line)
            audio = stdout.read(int(header.get("audio_bytes", 0)))
        except (OSError, ValueError) as err:
            raise SpeechSynthesisError(f"the espeak-ng server failed: {err}") from None
        if len(audio) != int(header.get("audio_bytes", 0)):
            raise SpeechSynthesisError("the espeak-ng server's answer was cut short")
        return header, audio

    def _pipes(self) -> tuple[IO[bytes], IO[bytes]]:
        stdin, stdout = self._process.stdin, self._process.stdout
        if stdin is None or stdout is None or self._process.poll() is not None:
            raise SpeechSynthesisError("the espeak-ng server is not running")
        return stdin, stdout

    def close(self) -> None:
        if self._process.stdin is not None:
            try:
                self._process.stdin.close()
            except OSError:
                pass
        try:
            self._process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        if self._process.stdout is not None:
            self._process.stdout.close()


class _Pool:
    """Idle servers; a caller takes one (or starts one) and gives it back."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._idle: list[_Server] = []
        self._all: list[_Server] = []

    def take(self) -> _Server:
        with self._lock:
            if self._idle:
                return self._idle.pop()
        server = _Server()
        with self._lock:
            self._all.append(server)
        return server

    def give_back(self, server: _Server) -> None:
        with self._lock:
            self._idle.append(server)

    def close(self) -> None:
        with self._lock:
            servers, self._idle, self._all = self._all, [], []
        for server in servers:
            server.close()


_POOL: Final = _Pool()
atexit.register(_POOL.close)
