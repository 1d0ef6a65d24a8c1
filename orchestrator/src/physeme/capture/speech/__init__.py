"""The speech side of a generated capture: words → audio, phones and activation signals.

The demo needs a speech capture without a speaker: espeak-ng speaks short words that
cover every phone; its own phoneme events give the phone timeline; articulatory targets
per phone (DESIGN §3b), blended by Cohen–Massaro coarticulation, give ground-truth
muscle activations and jaw parameters at 120 Hz. A forward simulation of those signals
(elsewhere) turns them into marker trajectories.

* :mod:`~physeme.capture.speech.corpus`: :func:`speech_corpus`, :data:`DEMO_WORDS`,
  :data:`EXTRA_WORDS`, :data:`HELDOUT_WORDS`;
* :mod:`~physeme.capture.speech.espeak`: :func:`synthesize` (libespeak-ng through ctypes,
  with its phoneme events);
* :mod:`~physeme.capture.speech.phonemes`: :data:`ESPEAK_TO_FESTIVAL`,
  :func:`timeline_from_events`;
* :mod:`~physeme.capture.speech.targets`: :func:`speech_targets`, :func:`target_arrays`,
  :func:`muscle_names`, :data:`JAW_CHANNELS`;
* :mod:`~physeme.capture.speech.coarticulation`: :func:`coarticulate`, :func:`frame_times`;
* :mod:`~physeme.capture.speech.generate`: :func:`generate_speech_takes` →
  :class:`SpeechTake` per take, :func:`load_speech_takes`;
* :func:`physeme.capture.speech.plot.plot_speech_take` (not imported here: matplotlib
  takes a while to load).
"""

from physeme.capture.speech.coarticulation import (
    FRAME_RATE_HZ,
    Articulation,
    Variation,
    coarticulate,
    frame_times,
)
from physeme.capture.speech.corpus import (
    DEMO_WORDS,
    EXTRA_WORDS,
    HELDOUT_WORDS,
    Corpus,
    CorpusSize,
    CorpusTake,
    CorpusWord,
    speech_corpus,
)
from physeme.capture.speech.errors import SpeechSynthesisError
from physeme.capture.speech.espeak import PhonemeEvent, Synthesis, synthesize
from physeme.capture.speech.generate import (
    SpeechTake,
    generate_speech_takes,
    load_speech_takes,
    read_manifest,
    take_signals,
)
from physeme.capture.speech.phonemes import (
    ESPEAK_TO_FESTIVAL,
    festival_phones,
    timeline_from_events,
)
from physeme.capture.speech.targets import (
    JAW_CHANNELS,
    ArticulatoryTarget,
    Dominance,
    JawPose,
    TargetArrays,
    muscle_names,
    speech_targets,
    target_arrays,
)

__all__ = [
    "DEMO_WORDS",
    "ESPEAK_TO_FESTIVAL",
    "EXTRA_WORDS",
    "FRAME_RATE_HZ",
    "HELDOUT_WORDS",
    "JAW_CHANNELS",
    "Articulation",
    "ArticulatoryTarget",
    "Corpus",
    "CorpusSize",
    "CorpusTake",
    "CorpusWord",
    "Dominance",
    "JawPose",
    "PhonemeEvent",
    "SpeechSynthesisError",
    "SpeechTake",
    "Synthesis",
    "TargetArrays",
    "Variation",
    "coarticulate",
    "festival_phones",
    "frame_times",
    "generate_speech_takes",
    "load_speech_takes",
    "muscle_names",
    "read_manifest",
    "speech_corpus",
    "speech_targets",
    "synthesize",
    "take_signals",
    "target_arrays",
    "timeline_from_events",
]
