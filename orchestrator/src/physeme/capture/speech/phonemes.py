"""espeak-ng phoneme mnemonics → Festival phone codes, and events → a phone timeline.

**The table** (:data:`ESPEAK_TO_FESTIVAL`) covers the mnemonics espeak-ng's American
English voice (``en-us``, ``phsource/ph_english_us``) emits. Most map one to one; a few
espeak phonemes are two Festival phones (an r-coloured vowel, a diphthong + schwa, a
syllabic consonant):

============================  =========================  ================================
espeak                        Festival                   as in
============================  =========================  ================================
``p b t d k g``               same                       *p*ea, *b*ee ...
``t2`` ``t#`` ``?``           ``t``                      *t*ooth, ci*t*y (flap), glottal t
``d#``                        ``d``                      flapped d
``f v s z m n l r w h``       same (``h`` → ``hh``)
``l/`` ``l/2`` ``r-``         ``l`` / ``r``              dark l, r variants
``T D S Z``                   ``th dh sh zh``
``tS dZ N j``                 ``ch jh ng y``
``@L`` ``@l``                 ``ah l``                   app*le*
``n-`` ``m-``                 ``n`` / ``m``              syllabic n, m
``i: i``                      ``iy``                     s*ee*, happ*y*
``I I# I2 i#``                ``ih``                     s*i*t, b*e*hind
``E e``                       ``eh``                     b*e*d
``eI``                        ``ey``                     d*ay*
``a aa a2``                   ``ae``                     c*a*t, b*a*th
``A: A 0 A#``                 ``aa``                     f*a*ther, h*o*t
``O: O O2``                   ``ao``                     s*aw*, s*o*ng
``oU``                        ``ow``                     g*o*
``U``                         ``uh``                     b*oo*k
``u: u``                      ``uw``                     f*oo*d
``V @ @2 @5 a# 3#``           ``ah``                     c*u*p, *a*bout
``3 3: @r``                   ``er``                     moth*er*, b*ir*d
``aI aU OI``                  ``ay aw oy``               m*y*, c*ow*, b*oy*
``A@ e@ i@3 O@ o@ U@``        ``aa r``, ``eh r``,        c*ar*, h*air*, *ear*, d*oor*,
                              ``iy r``, ``ao r``,        c*ure*
                              ``ao r``, ``uh r``
``i@``                        ``iy ah``                  on*io*n
``aI@ aU@``                   ``ay er`` / ``aw er``      f*ire*, h*our*
``_ _: _! _^_ ||`` (any       ``pau``                    silence
``_``-prefixed)
============================  =========================  ================================

**Times.** A phoneme runs from its event's sample to the next event's sample; the last
one to the end of the audio. Two corrections keep the timeline a partition of the audio
into non-empty intervals:

* espeak renders a liquid or nasal that closes a syllable (``pool``, ``feel``) as the
  end of the vowel's spectral sequence and emits its event where that sequence ends,
  i.e. with zero length; such a phone takes the last :data:`FOLDED_FRACTION` of the
  preceding phone's interval (when no speech phone directly precedes it, the phones
  waiting share the first :data:`FOLDED_FRACTION` of the following speech interval);
* an espeak phoneme that is two Festival phones is split at :data:`SPLIT_FRACTION` of
  its interval.

Every other boundary is an event's sample exactly (divided by the rate, plus the
leading silence the caller adds).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Final

from physeme.align.phones import Label, Phone, PhoneTimeline
from physeme.capture.speech.errors import SpeechSynthesisError
from physeme.capture.speech.espeak import PhonemeEvent

P = Phone

FOLDED_FRACTION: Final = 0.4
"""Share of the preceding interval a zero-length (folded) phoneme takes."""

SPLIT_FRACTION: Final = 0.6
"""Where a two-phone espeak phoneme is split: its first phone's share of the interval."""


def _one(phone: Phone) -> tuple[Phone, ...]:
    return (phone,)


ESPEAK_TO_FESTIVAL: Final[dict[str, tuple[Phone, ...]]] = {
    # consonants
    **{name: _one(P(name)) for name in ("p", "b", "t", "d", "k", "g", "f", "v", "s", "z")},
    **{name: _one(P(name)) for name in ("m", "n", "l", "r", "w")},
    "t2": _one(P.T),
    "t#": _one(P.T),
    "?": _one(P.T),
    "d#": _one(P.D),
    "h": _one(P.HH),
    "l/": _one(P.L),
    "l/2": _one(P.L),
    "r-": _one(P.R),
    "T": _one(P.TH),
    "D": _one(P.DH),
    "S": _one(P.SH),
    "Z": _one(P.ZH),
    "tS": _one(P.CH),
    "dZ": _one(P.JH),
    "N": _one(P.NG),
    "j": _one(P.Y),
    "n-": _one(P.N),
    "m-": _one(P.M),
    "@L": (P.AH, P.L),
    "@l": (P.AH, P.L),
    # vowels
    "i:": _one(P.IY),
    "i": _one(P.IY),
    "I": _one(P.IH),
    "I#": _one(P.IH),
    "I2": _one(P.IH),
    "i#": _one(P.IH),
    "E": _one(P.EH),
    "e": _one(P.EH),
    "eI": _one(P.EY),
    "a": _one(P.AE),
    "aa": _one(P.AE),
    "a2": _one(P.AE),
    "A:": _one(P.AA),
    "A": _one(P.AA),
    "0": _one(P.AA),
    "A#": _one(P.AA),
    "O:": _one(P.AO),
    "O": _one(P.AO),
    "O2": _one(P.AO),
    "oU": _one(P.OW),
    "U": _one(P.UH),
    "u:": _one(P.UW),
    "u": _one(P.UW),
    "V": _one(P.AH),
    "@": _one(P.AH),
    "@2": _one(P.AH),
    "@5": _one(P.AH),
    "a#": _one(P.AH),
    "3#": _one(P.AH),
    "3": _one(P.ER),
    "3:": _one(P.ER),
    "@r": _one(P.ER),
    "aI": _one(P.AY),
    "aU": _one(P.AW),
    "OI": _one(P.OY),
    "A@": (P.AA, P.R),
    "e@": (P.EH, P.R),
    "i@3": (P.IY, P.R),
    "O@": (P.AO, P.R),
    "o@": (P.AO, P.R),
    "U@": (P.UH, P.R),
    "i@": (P.IY, P.AH),
    "aI@": (P.AY, P.ER),
    "aU@": (P.AW, P.ER),
    "||": _one(P.PAU),
}
"""espeak-ng ``en-us`` mnemonic → Festival phones (see the module docs for the table)."""


def festival_phones(name: str) -> tuple[Phone, ...]:
    """The Festival phones of one espeak phoneme mnemonic.

    Args:
        name: The mnemonic, e.g. ``"tS"``; every name starting with ``_`` is a pause.

    Returns:
        One or two phones.

    Raises:
        SpeechSynthesisError: The mnemonic is not in :data:`ESPEAK_TO_FESTIVAL`.
    """
    if name.startswith("_"):
        return (Phone.PAU,)
    try:
        return ESPEAK_TO_FESTIVAL[name]
    except KeyError:
        raise SpeechSynthesisError(
            f"espeak-ng phoneme {name!r} has no Festival code in ESPEAK_TO_FESTIVAL"
        ) from None


def timeline_from_events(
    events: Sequence[PhonemeEvent],
    n_samples: int,
    rate_hz: int,
    *,
    lead_samples: int = 0,
    tail_samples: int = 0,
) -> PhoneTimeline:
    """The phone timeline of a synthesis, from its phoneme events (see the module docs).

    Args:
        events: espeak's phoneme events, in output order.
        n_samples: Length of the synthesized audio, samples.
        rate_hz: Its sampling rate, Hz.
        lead_samples: Silence the caller puts before the audio, samples: every time is
            shifted by it and ``[0, lead)`` is a pause.
        tail_samples: Silence the caller puts after the audio, samples (a pause).

    Returns:
        The timeline over ``[0, (lead + n_samples + tail) / rate_hz]``, Festival codes.

    Raises:
        SpeechSynthesisError: An unknown mnemonic, events out of order or beyond the
            audio, or no speech phoneme at all.
    """
    starts = [event.sample for event in events]
    if any(b < a for a, b in itertools.pairwise(starts)) or any(
        not 0 <= s <= n_samples for s in starts
    ):
        raise SpeechSynthesisError(
            f"espeak-ng phoneme events out of order or beyond {n_samples} samples: {starts}"
        )
    # Each segment: (phones, start sample, end sample); zero-length speech is folded next.
    segments: list[tuple[tuple[Phone, ...], float, float]] = []
    if starts and starts[0] > 0:
        segments.append(((Phone.PAU,), 0.0, float(starts[0])))
    pending: list[Phone] = []  # zero-length phones with nothing speech before them
    for index, event in enumerate(events):
        phones = festival_phones(event.name)
        start = float(event.sample)
        end = float(starts[index + 1] if index + 1 < len(events) else n_samples)
        if end > start:
            if pending and not phones[0].is_pause:
                # the folded phones share the first part of this interval equally
                step = FOLDED_FRACTION * (end - start) / len(pending)
                for k, phone in enumerate(pending):
                    segments.append(((phone,), start + k * step, start + (k + 1) * step))
                start, pending = start + len(pending) * step, []
            segments.append((phones, start, end))
        elif not phones[0].is_pause:
            previous = next(
                (i for i in range(len(segments) - 1, -1, -1) if not segments[i][0][0].is_pause),
                None,
            )
            if previous is None or previous < len(segments) - 1:
                pending.extend(phones)  # nothing speech directly before: fold forward
                continue
            prev_phones, prev_start, prev_end = segments[previous]
            cut = prev_end - FOLDED_FRACTION * (prev_end - prev_start)
            segments[previous] = (prev_phones, prev_start, cut)
            segments.append((phones, cut, prev_end))
    if pending:
        raise SpeechSynthesisError(
            f"espeak-ng phonemes {[p.value for p in pending]} have no audio to fold into"
        )
    labels: list[Label] = []
    if lead_samples > 0:
        labels.append(Label(Phone.PAU.value, 0.0, lead_samples / rate_hz))
    for phones, start, end in segments:
        bounds = [start]
        if len(phones) == 2:
            bounds.append(start + SPLIT_FRACTION * (end - start))
        bounds.append(end)
        for phone, (a, b) in zip(phones, itertools.pairwise(bounds), strict=True):
            labels.append(
                Label(phone.value, (lead_samples + a) / rate_hz, (lead_samples + b) / rate_hz)
            )
    total = lead_samples + n_samples + tail_samples
    if tail_samples > 0:
        labels.append(Label(Phone.PAU.value, (lead_samples + n_samples) / rate_hz, total / rate_hz))
    if all(Phone(label.text).is_pause for label in labels):
        raise SpeechSynthesisError("espeak-ng produced no speech phonemes")
    return PhoneTimeline.from_labels(labels, where="espeak-ng phoneme events")
