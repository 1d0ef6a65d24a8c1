"""The word list of the generated speech capture: every phone, in several contexts.

Like the phoneme sets of a real capture session, the corpus is short English words,
each a take of its own, chosen so that every one of the 39 phones of the Festival/CMU
set occurs, in initial, medial and final position and next to rounded (``uw``, ``ow``,
...), spread (``iy``, ``ih``, ...) and open (``aa``, ``ae``, ...) vowels; every take
starts and ends in a pause (``pau``). Each word carries the pronunciation espeak-ng's
``en-us`` voice gives it, in Festival codes (a test checks the synthesizer still says
it so); it equals the CMU dictionary's for every word listed.

Two sizes:

* ``"demo"``: :data:`DEMO_WORDS`, 38 words in which every phone occurs in at least two
  different words, spoken :data:`DEMO_REPETITIONS` times: 76 takes, every phone at
  least 4 times, about 67 s of audio;
* ``"full"``: :data:`DEMO_WORDS` + :data:`EXTRA_WORDS` (144 words), spoken
  :data:`FULL_REPETITIONS` times: 432 takes, every phone at least 12 times.

:data:`HELDOUT_WORDS` are not in either: the synthesis demo animates them from their
own audio and timings and compares with their ground truth.

Everything here is static and deterministic; :func:`speech_corpus` lists the takes.
"""

from __future__ import annotations

import dataclasses
import enum
from collections import Counter
from collections.abc import Sequence
from typing import Final, Literal

from physeme.align.phones import Phone

CorpusSize = Literal["demo", "full"]

DEMO_REPETITIONS: Final = 2
"""How often each word is spoken in the demo corpus."""

FULL_REPETITIONS: Final = 3
"""How often each word is spoken in the full corpus."""


@dataclasses.dataclass(frozen=True)
class CorpusWord:
    """A word and its pronunciation.

    Attributes:
        text: The word as spoken and written in the transcript, lowercase.
        phones: Its phones in Festival codes (no pauses), as espeak-ng ``en-us`` says it.
    """

    text: str
    phones: tuple[Phone, ...]


def _word(text: str, phones: str) -> CorpusWord:
    return CorpusWord(text, tuple(Phone(code) for code in phones.split()))


DEMO_WORDS: Final[tuple[CorpusWord, ...]] = tuple(
    _word(text, phones)
    for text, phones in (
        # bilabials next to spread, rounded and open vowels
        ("peep", "p iy p"),
        ("pool", "p uw l"),
        ("sheep", "sh iy p"),
        ("moon", "m uw n"),
        ("boy", "b oy"),
        ("book", "b uh k"),
        ("time", "t ay m"),
        ("my", "m ay"),
        ("mother", "m ah dh er"),
        # labiodentals
        ("food", "f uw d"),
        ("father", "f aa dh er"),
        ("vote", "v ow t"),
        ("love", "l ah v"),
        # rounded
        ("watch", "w aa ch"),
        ("wheat", "w iy t"),
        ("shoe", "sh uw"),
        ("root", "r uw t"),
        ("red", "r eh d"),
        ("you", "y uw"),
        ("go", "g ow"),
        ("saw", "s ao"),
        ("long", "l ao ng"),
        ("good", "g uh d"),
        # post-alveolar
        ("measure", "m eh zh er"),
        ("beige", "b ey zh"),
        ("cheese", "ch iy z"),
        ("judge", "jh ah jh"),
        ("juice", "jh uw s"),
        # spread and the rest
        ("yes", "y eh s"),
        ("day", "d ey"),
        ("sing", "s ih ng"),
        ("thin", "th ih n"),
        ("tooth", "t uw th"),
        ("noise", "n oy z"),
        ("house", "hh aw s"),
        ("cow", "k aw"),
        ("hat", "hh ae t"),
        ("cat", "k ae t"),
    )
)
"""The demo corpus's words (see the module docs)."""

EXTRA_WORDS: Final[tuple[CorpusWord, ...]] = tuple(
    _word(text, phones)
    for text, phones in (
        ("apple", "ae p ah l"),
        ("happy", "hh ae p iy"),
        ("beet", "b iy t"),
        ("boot", "b uw t"),
        ("baby", "b ey b iy"),
        ("rubber", "r ah b er"),
        ("meet", "m iy t"),
        ("mama", "m aa m ah"),
        ("summer", "s ah m er"),
        ("beam", "b iy m"),
        ("bomb", "b aa m"),
        ("feet", "f iy t"),
        ("leaf", "l iy f"),
        ("veal", "v iy l"),
        ("seven", "s eh v ah n"),
        ("move", "m uw v"),
        ("woo", "w uw"),
        ("away", "ah w ey"),
        ("weep", "w iy p"),
        ("fishing", "f ih sh ih ng"),
        ("wish", "w ih sh"),
        ("vision", "v ih zh ah n"),
        ("azure", "ae zh er"),
        ("choose", "ch uw z"),
        ("teacher", "t iy ch er"),
        ("jeep", "jh iy p"),
        ("magic", "m ae jh ih k"),
        ("see", "s iy"),
        ("soup", "s uw p"),
        ("messy", "m eh s iy"),
        ("kiss", "k ih s"),
        ("zoo", "z uw"),
        ("easy", "iy z iy"),
        ("buzz", "b ah z"),
        ("zip", "z ih p"),
        ("tea", "t iy"),
        ("two", "t uw"),
        ("seat", "s iy t"),
        ("deep", "d iy p"),
        ("do", "d uw"),
        ("ready", "r eh d iy"),
        ("bead", "b iy d"),
        ("knee", "n iy"),
        ("noon", "n uw n"),
        ("dinner", "d ih n er"),
        ("seen", "s iy n"),
        ("loop", "l uw p"),
        ("yellow", "y eh l ow"),
        ("feel", "f iy l"),
        ("key", "k iy"),
        ("cool", "k uw l"),
        ("backup", "b ae k ah p"),
        ("seek", "s iy k"),
        ("geese", "g iy s"),
        ("goose", "g uw s"),
        ("bigger", "b ih g er"),
        ("egg", "eh g"),
        ("hoop", "hh uw p"),
        ("behind", "b ih hh ay n d"),
        ("nothing", "n ah th ih ng"),
        ("bath", "b ae th"),
        ("these", "dh iy z"),
        ("then", "dh eh n"),
        ("breathe", "b r iy dh"),
        ("song", "s ao ng"),
        ("singer", "s ih ng er"),
        ("use", "y uw s"),
        ("bird", "b er d"),
        ("her", "hh er"),
        ("nurse", "n er s"),
        ("fur", "f er"),
        ("bed", "b eh d"),
        ("pen", "p eh n"),
        ("head", "hh eh d"),
        ("eat", "iy t"),
        ("sit", "s ih t"),
        ("bit", "b ih t"),
        ("ate", "ey t"),
        ("pay", "p ey"),
        ("say", "s ey"),
        ("hot", "hh aa t"),
        ("calm", "k aa m"),
        ("spa", "s p aa"),
        ("bat", "b ae t"),
        ("sad", "s ae d"),
        ("back", "b ae k"),
        ("cup", "k ah p"),
        ("but", "b ah t"),
        ("hut", "hh ah t"),
        ("loud", "l aw d"),
        ("out", "aw t"),
        ("buy", "b ay"),
        ("eye", "ay"),
        ("boat", "b ow t"),
        ("show", "sh ow"),
        ("no", "n ow"),
        ("law", "l ao"),
        ("all", "ao l"),
        ("toy", "t oy"),
        ("point", "p oy n t"),
        ("put", "p uh t"),
        ("foot", "f uh t"),
        ("far", "f aa r"),
        ("odd", "aa d"),
        ("eyes", "ay z"),
        ("ouch", "aw ch"),
    )
)
"""Words the full corpus adds to :data:`DEMO_WORDS`."""

HELDOUT_WORDS: Final[tuple[str, ...]] = (
    "algorithm",
    "mobile",
    "physics",
    "telephone",
    "beautiful",
    "window",
    "orange",
    "garden",
    "umbrella",
    "chocolate",
)
"""Words in no corpus, for the synthesis demo (each gets its own audio and timings)."""

_ROUNDED: Final = frozenset({Phone.UW, Phone.UH, Phone.OW, Phone.AO, Phone.OY})
_SPREAD: Final = frozenset({Phone.IY, Phone.IH, Phone.EY, Phone.EH})
_OPEN: Final = frozenset({Phone.AA, Phone.AE, Phone.AH, Phone.AW, Phone.AY, Phone.ER})
VOWELS: Final = _ROUNDED | _SPREAD | _OPEN
"""The vowels of the phone set (``er`` counted as one)."""


class Position(enum.StrEnum):
    """Where a phone occurs in its word."""

    INITIAL = "initial"
    MEDIAL = "medial"
    FINAL = "final"
    ALONE = "alone"  # the word is this one phone


class VowelContext(enum.StrEnum):
    """The kind of vowel next to a phone (the nearer one; the following one on a tie)."""

    ROUNDED = "rounded"
    SPREAD = "spread"
    OPEN = "open"
    NONE = "none"  # no vowel in the word besides the phone itself


def _vowel_kind(phone: Phone) -> VowelContext:
    if phone in _ROUNDED:
        return VowelContext.ROUNDED
    if phone in _SPREAD:
        return VowelContext.SPREAD
    return VowelContext.OPEN


def phone_contexts(word: CorpusWord) -> list[tuple[Phone, Position, VowelContext]]:
    """Each phone of a word with its position and neighbouring vowel kind.

    Args:
        word: The word.

    Returns:
        One ``(phone, position, vowel context)`` per phone, in order. The vowel context
        of a vowel is that of its nearest other vowel (or ``none``).
    """
    out = []
    count = len(word.phones)
    for index, phone in enumerate(word.phones):
        if count == 1:
            position = Position.ALONE
        elif index == 0:
            position = Position.INITIAL
        elif index == count - 1:
            position = Position.FINAL
        else:
            position = Position.MEDIAL
        context = VowelContext.NONE
        for distance in range(1, count):
            after, before = index + distance, index - distance
            if after < count and word.phones[after] in VOWELS:
                context = _vowel_kind(word.phones[after])
                break
            if before >= 0 and word.phones[before] in VOWELS:
                context = _vowel_kind(word.phones[before])
                break
        out.append((phone, position, context))
    return out


@dataclasses.dataclass(frozen=True)
class CorpusTake:
    """One take to record: a word, spoken once.

    Attributes:
        name: Unique take name, e.g. ``"007_cheese_r1"`` (index, word, repetition).
        word: The word; ``phones`` is empty for held-out words (no expectation).
        repetition: 0-based repetition index of this word.
        split: ``"corpus"`` (for the physeme store) or ``"heldout"`` (for synthesis).
    """

    name: str
    word: CorpusWord
    repetition: int
    split: Literal["corpus", "heldout"]

    @property
    def transcript(self) -> str:
        """What is said."""
        return self.word.text


@dataclasses.dataclass(frozen=True)
class Corpus:
    """The takes of a corpus, in recording order (all words once, then again ...).

    Attributes:
        size: ``"demo"`` or ``"full"``.
        repetitions: How often each word is spoken.
        takes: Corpus takes, then held-out takes.
    """

    size: CorpusSize
    repetitions: int
    takes: tuple[CorpusTake, ...]

    @property
    def corpus_takes(self) -> tuple[CorpusTake, ...]:
        """The takes for the physeme store."""
        return tuple(t for t in self.takes if t.split == "corpus")

    @property
    def heldout_takes(self) -> tuple[CorpusTake, ...]:
        """The held-out takes."""
        return tuple(t for t in self.takes if t.split == "heldout")

    @property
    def words(self) -> tuple[CorpusWord, ...]:
        """The distinct corpus words, in order."""
        return tuple(dict.fromkeys(t.word for t in self.corpus_takes))

    def phone_counts(self) -> dict[Phone, int]:
        """Occurrences of each phone over the corpus takes, pauses included (one
        before and one after each word), every phone of the set listed."""
        counts: Counter[Phone] = Counter()
        for take in self.corpus_takes:
            counts.update(take.word.phones)
            counts[Phone.PAU] += 2
        return {phone: counts[phone] for phone in Phone}

    def context_counts(self) -> dict[Phone, dict[str, int]]:
        """Per phone: occurrences per position and per neighbouring vowel kind, and the
        number of distinct words it occurs in (key ``"words"``)."""
        out: dict[Phone, Counter[str]] = {phone: Counter() for phone in Phone if not phone.is_pause}
        for take in self.corpus_takes:
            for phone, position, context in phone_contexts(take.word):
                out[phone][position.value] += 1
                out[phone][f"next to {context.value}"] += 1
        for word in self.words:
            for phone in set(word.phones):
                out[phone]["words"] += 1
        return {phone: dict(counter) for phone, counter in out.items()}


def corpus_words(size: CorpusSize) -> tuple[CorpusWord, ...]:
    """The distinct words of a corpus size."""
    if size == "demo":
        return DEMO_WORDS
    if size == "full":
        return DEMO_WORDS + EXTRA_WORDS
    raise ValueError(f"corpus size must be 'demo' or 'full', got {size!r}")


def speech_corpus(
    size: CorpusSize = "demo",
    *,
    repetitions: int | None = None,
    heldout: Sequence[str] = HELDOUT_WORDS,
) -> Corpus:
    """Lists the takes of the generated speech capture.

    Args:
        size: ``"demo"`` (38 words) or ``"full"`` (144 words).
        repetitions: How often each word is spoken; default :data:`DEMO_REPETITIONS`
            or :data:`FULL_REPETITIONS`.
        heldout: Held-out words, each spoken once, after the corpus takes.

    Returns:
        The corpus; take names are unique and numbered in recording order.

    Raises:
        ValueError: Unknown size, repetitions < 1, or a held-out word in the corpus.
    """
    words = corpus_words(size)
    reps = (
        repetitions
        if repetitions is not None
        else (DEMO_REPETITIONS if size == "demo" else FULL_REPETITIONS)
    )
    if reps < 1:
        raise ValueError(f"repetitions must be >= 1, got {reps}")
    texts = {w.text for w in words}
    clash = sorted(set(heldout) & texts)
    if clash:
        raise ValueError(f"held-out words must not be in the corpus: {clash}")
    takes: list[CorpusTake] = []
    for repetition in range(reps):
        for word in words:
            name = f"{len(takes):03d}_{word.text}_r{repetition}"
            takes.append(CorpusTake(name, word, repetition, "corpus"))
    for text in heldout:
        name = f"{len(takes):03d}_{text}_heldout"
        takes.append(CorpusTake(name, CorpusWord(text, ()), 0, "heldout"))
    return Corpus(size=size, repetitions=reps, takes=tuple(takes))
