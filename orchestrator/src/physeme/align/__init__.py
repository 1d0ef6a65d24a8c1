"""Phones in time: the phone set, phone timelines, label files and forced alignment.

* :mod:`~physeme.align.phones`: :class:`Phone` (Festival radio codes), :func:`to_phone`,
  :class:`PhoneInterval`, :class:`PhoneTimeline` — the one definition of a phone
  timeline that capture import, physeme extraction and synthesis share;
* label files: Praat TextGrid (:func:`read_textgrid`, :func:`write_textgrid`),
  Festival/HTK ``.lab`` (:func:`read_lab`), pocketsphinx JSON
  (:func:`read_pocketsphinx_json`), Physeme JSON, and :func:`read_timeline` choosing by
  suffix;
* :func:`align`: pocketsphinx forced alignment of audio to its transcript;
* :func:`boundary_agreement`: how closely two timelines of the same audio agree.
"""

from physeme.align.audio import load_audio, to_pcm16
from physeme.align.errors import AlignmentError, LabelError, OutOfVocabularyError, UnknownPhoneError
from physeme.align.evaluate import BoundaryAgreement, boundary_agreement
from physeme.align.files import read_timeline, read_timeline_json, write_timeline_json
from physeme.align.forced import align, transcript_words
from physeme.align.lab import read_lab, read_lab_labels
from physeme.align.phones import Label, Phone, PhoneInterval, PhoneTimeline, to_phone
from physeme.align.pocketsphinx_json import read_pocketsphinx_json, read_pocketsphinx_json_labels
from physeme.align.textgrid import (
    format_textgrid,
    read_textgrid,
    read_textgrid_labels,
    write_textgrid,
)

__all__ = [
    "AlignmentError",
    "BoundaryAgreement",
    "Label",
    "LabelError",
    "OutOfVocabularyError",
    "Phone",
    "PhoneInterval",
    "PhoneTimeline",
    "UnknownPhoneError",
    "align",
    "boundary_agreement",
    "format_textgrid",
    "load_audio",
    "read_lab",
    "read_lab_labels",
    "read_pocketsphinx_json",
    "read_pocketsphinx_json_labels",
    "read_textgrid",
    "read_textgrid_labels",
    "read_timeline",
    "read_timeline_json",
    "to_pcm16",
    "to_phone",
    "transcript_words",
    "write_textgrid",
    "write_timeline_json",
]
