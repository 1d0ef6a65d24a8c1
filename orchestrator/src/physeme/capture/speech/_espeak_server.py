"""espeak-ng synthesis server; started and used by :mod:`physeme.capture.speech.espeak`.

Standard library only. It loads libespeak-ng, initializes it, and then, for every
request line read from stdin, forks: the forked process synthesizes and writes the result,
the server waits for it and reads the next request. So every synthesis starts from the
same state (initialized, nothing synthesized yet) — libespeak-ng keeps state across
utterances in static variables — and costs no process start or initialization.

A request is one JSON line ``{"text": "cheese", "voice": "en-us", "rate": 140,
"pitch": 50}``. The answer is one JSON line ``{"rate_hz": 22050, "events": [[name,
sample, text_position], ...], "audio_bytes": n}`` followed by ``n`` bytes of int16
native-endian mono samples, or one line ``{"error": "..."}``. The server exits at the
end of stdin; if libespeak-ng cannot be loaded or initialized, its first answer (to
every request) is the error.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import sys
from typing import Any

_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_PARAM_RATE = 1
_PARAM_PITCH = 3
_EE_OK = 0
_LIBRARY_NAMES = ("libespeak-ng.so.1", "libespeak-ng.so")


class _EventId(ctypes.Union):
    _fields_ = [
        ("number", ctypes.c_int),
        ("name", ctypes.c_char_p),
        ("string", ctypes.c_char * 8),
    ]


class _Event(ctypes.Structure):
    """``espeak_EVENT`` of ``speak_lib.h`` (unchanged from eSpeak 1.46 to espeak-ng 1.52)."""

    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


_Callback = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)


def _candidates() -> list[str]:
    found = ctypes.util.find_library("espeak-ng")
    return ([found] if found else []) + list(_LIBRARY_NAMES)


def _load() -> ctypes.CDLL | None:
    for name in _candidates():
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def _answer(out: Any, header: dict[str, Any], audio: bytes = b"") -> None:
    out.write(json.dumps(header).encode() + b"\n")
    out.write(audio)
    out.flush()


class _Synthesizer:
    """The initialized library and the buffers its callback fills."""

    def __init__(self) -> None:
        self.error = ""
        self.rate_hz = 0
        self.audio = bytearray()
        self.events: list[list[Any]] = []
        self._callback = _Callback(self._on_synth)
        self.lib = _load()
        if self.lib is None:
            self.error = (
                "libespeak-ng is not installed (apt-get install espeak-ng); tried "
                + ", ".join(_candidates())
            )
            return
        lib = self.lib
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_Callback]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_Synth.argtypes = [
            ctypes.c_char_p,
            ctypes.c_size_t,
            ctypes.c_uint,
            ctypes.c_int,
            ctypes.c_uint,
            ctypes.c_uint,
            ctypes.c_void_p,
            ctypes.c_void_p,
        ]
        self.rate_hz = lib.espeak_Initialize(
            _AUDIO_OUTPUT_SYNCHRONOUS, 0, None, _INITIALIZE_PHONEME_EVENTS | _INITIALIZE_DONT_EXIT
        )
        if self.rate_hz <= 0:
            self.error = (
                f"espeak_Initialize failed (returned {self.rate_hz}): is espeak-ng-data installed?"
            )
            return
        lib.espeak_SetSynthCallback(self._callback)

    def _on_synth(
        self, wav: ctypes._Pointer[ctypes.c_short], count: int, event: ctypes._Pointer[_Event]
    ) -> int:
        if count > 0 and wav:
            self.audio.extend(ctypes.string_at(wav, 2 * count))
        if event:
            index = 0
            while event[index].type != _EVENT_LIST_TERMINATED:
                item = event[index]
                if item.type == _EVENT_PHONEME:
                    name = bytes(item.id.string).split(b"\0", 1)[0].decode("utf-8", "replace")
                    self.events.append([name, item.sample, item.text_position])
                index += 1
        return 0  # go on

    def synthesize(self, request: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        """One synthesis; ``({"error": ...}, b"")`` on failure."""
        if self.error or self.lib is None:
            return {"error": self.error}, b""
        lib = self.lib
        voice = str(request["voice"])
        if lib.espeak_SetVoiceByName(voice.encode()) != _EE_OK:
            return {"error": f"espeak-ng has no voice {voice!r} (list: espeak-ng --voices)"}, b""
        for parameter, value in ((_PARAM_RATE, request["rate"]), (_PARAM_PITCH, request["pitch"])):
            if lib.espeak_SetParameter(parameter, int(value), 0) != _EE_OK:
                return {"error": f"espeak-ng refused parameter {parameter} = {value}"}, b""
        data = str(request["text"]).encode("utf-8")
        status = lib.espeak_Synth(
            data, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None
        )
        lib.espeak_Synchronize()
        if status != _EE_OK:
            return {"error": f"espeak-ng failed on {request['text']!r} (status {status})"}, b""
        header = {"rate_hz": self.rate_hz, "events": self.events, "audio_bytes": len(self.audio)}
        return header, bytes(self.audio)


def main() -> None:
    """Serves requests from stdin until it ends (see the module docs)."""
    out = sys.stdout.buffer
    synthesizer = _Synthesizer()
    for line in sys.stdin.buffer:
        if not line.strip():
            continue
        try:
            request: dict[str, Any] = json.loads(line)
        except ValueError as err:
            _answer(out, {"error": f"bad request: {err}"})
            continue
        pid = os.fork()
        if pid == 0:  # the forked synthesis: answer, then leave without cleanup
            code = 0
            try:
                _answer(out, *synthesizer.synthesize(request))
            except BaseException as err:  # noqa: BLE001 - must answer whatever happened
                _answer(out, {"error": f"synthesis crashed: {err!r}"})
                code = 1
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        if os.waitstatus_to_exitcode(status) not in (0, 1):
            _answer(out, {"error": f"synthesis process died ({os.waitstatus_to_exitcode(status)})"})


if __name__ == "__main__":
    main()
