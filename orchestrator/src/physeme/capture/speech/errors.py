"""The error type of the generated speech capture."""

from __future__ import annotations

from physeme.capture.errors import CaptureError


class SpeechSynthesisError(CaptureError):
    """The speech side of a generated capture cannot be made.

    Raised when libespeak-ng cannot be loaded or initialized, when it refuses a text or
    voice, or when it reports a phoneme the espeak → Festival table does not know. The
    message is one line saying what failed and how to fix it.
    """
