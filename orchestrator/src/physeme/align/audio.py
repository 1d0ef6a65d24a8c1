"""Audio for the aligner: read a file, mix down to mono, resample, convert to 16-bit PCM."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import soundfile  # type: ignore[import-untyped]

from physeme.align.errors import AlignmentError

RAW_SUFFIXES = frozenset({".raw", ".pcm"})
"""Suffixes of headerless audio: signed 16-bit little-endian mono PCM at a given rate."""


def load_audio(
    path: Path | str, raw_rate: int | None = None
) -> tuple[npt.NDArray[np.generic], int]:
    """Reads an audio file.

    Args:
        path: A file soundfile reads (WAV, FLAC, OGG, ...), or headerless signed 16-bit
            little-endian mono PCM (``.raw``, ``.pcm``; any suffix when ``raw_rate`` is given).
        raw_rate: Sampling rate of headerless PCM, Hz; required for it, ignored otherwise.

    Returns:
        ``(samples, rate)``: samples #frames (mono) or #frames × #channels, int16 for raw
        input and float64 in [-1, 1] otherwise; rate in Hz.

    Raises:
        AlignmentError: The file cannot be read, or is raw without a rate.
    """
    path = Path(path)
    if raw_rate is not None or path.suffix.lower() in RAW_SUFFIXES:
        if raw_rate is None:
            raise AlignmentError(
                f"{path}: headerless audio needs its sampling rate (--rate / raw_rate)"
            )
        if raw_rate <= 0:
            raise AlignmentError(f"{path}: the sampling rate must be positive, got {raw_rate}")
        try:
            data = path.read_bytes()
        except OSError as err:
            raise AlignmentError(f"cannot read audio {path}: {err.strerror or err}") from None
        if len(data) % 2:
            raise AlignmentError(f"{path}: odd byte count; not 16-bit PCM")
        return np.frombuffer(data, dtype="<i2").astype(np.int16), raw_rate
    try:
        samples, rate = soundfile.read(str(path), dtype="float64", always_2d=False)
    except (OSError, RuntimeError, soundfile.LibsndfileError) as err:
        raise AlignmentError(f"cannot read audio {path}: {err}") from None
    return np.asarray(samples), int(rate)


def to_pcm16(samples: npt.ArrayLike, rate: int, target_rate: int) -> npt.NDArray[np.int16]:
    """Mono, ``target_rate``, 16-bit PCM: what pocketsphinx decodes.

    Args:
        samples: #frames (mono) or #frames × #channels. Signed integer samples are read
            at their dtype's full scale (int16 as is); floats as [-1, 1].
        rate: Sampling rate of ``samples``, Hz.
        target_rate: Sampling rate wanted, Hz.

    Returns:
        #frames' int16 samples at ``target_rate`` (channels averaged; polyphase resampling
        with scipy's ``resample_poly``, clipped to the int16 range).

    Raises:
        AlignmentError: No samples, more than two dimensions, unsigned or non-finite
            samples, or a non-positive rate.
    """
    array = np.asarray(samples)
    if array.ndim not in (1, 2) or array.shape[0] == 0 or array.size == 0:
        raise AlignmentError(
            f"audio must be #frames or #frames x #channels with at least one frame, "
            f"got shape {array.shape}"
        )
    if rate <= 0:
        raise AlignmentError(f"the sampling rate must be positive, got {rate}")
    if np.issubdtype(array.dtype, np.signedinteger):
        scale = float(np.iinfo(array.dtype).max) + 1.0
        signal = array.astype(np.float64) * (32768.0 / scale)
    elif np.issubdtype(array.dtype, np.floating):
        signal = array.astype(np.float64) * 32768.0
        if not np.all(np.isfinite(signal)):
            raise AlignmentError("audio samples must be finite (found NaN or infinity)")
    else:
        raise AlignmentError(f"audio samples must be signed integers or floats, got {array.dtype}")
    if signal.ndim == 2:
        signal = signal.mean(axis=1)
    if rate != target_rate:
        common = math.gcd(rate, target_rate)
        # Imported here: scipy.signal takes about a second to import, and label files,
        # which `import physeme.align` is mostly for, never need it.
        from scipy.signal import resample_poly  # type: ignore[import-untyped]

        signal = resample_poly(signal, target_rate // common, rate // common)
    return np.clip(np.rint(signal), -32768, 32767).astype(np.int16)
