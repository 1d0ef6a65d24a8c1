"""Capture import: marker takes from C3D, TRC and CSV files, with audio and labels.

* :class:`MarkerTake`: positions (frames × markers × 3, float64, mm, model axes, NaN =
  missing), names, rate, source, audio, transcript, phone timeline;
* readers :func:`read_markers` (by suffix), :func:`read_c3d`, :func:`read_trc`,
  :func:`read_csv`; writers :func:`write_trc`, :func:`write_csv`; every failure is a
  :class:`CaptureError` naming the file;
* :class:`AxisMap` and :func:`to_model_axes` (axis conventions), :func:`mm_per_unit`;
* :class:`MarkerMap`, :func:`load_marker_map`, :func:`map_markers`: file marker names
  to a model's marker layout;
* :func:`read_audio`, :func:`read_transcript`, :func:`read_phone_labels`,
  :func:`attach_media`;
* :func:`stabilize_head` (Kabsch per frame) → :class:`HeadStabilization`;
* :func:`write_take_arrays` / :func:`read_take_arrays`: content-addressed .npz for the
  capture store; :func:`summarize` and :func:`physeme.capture.plot.plot_take` (not
  imported here: matplotlib takes a while to load) for ``physeme capture info``.
"""

from physeme.capture.arrays import StoredArrays, read_take_arrays, write_take_arrays
from physeme.capture.axes import AxisMap, mm_per_unit, to_model_axes
from physeme.capture.c3d import read_c3d
from physeme.capture.csv_io import read_csv, write_csv
from physeme.capture.errors import CaptureError
from physeme.capture.head import HeadStabilization, rigid_fit, stabilize_head
from physeme.capture.mapping import MarkerMap, load_marker_map, map_markers
from physeme.capture.media import attach_media, read_audio, read_phone_labels, read_transcript
from physeme.capture.readers import read_markers
from physeme.capture.summary import MarkerSummary, TakeSummary, summarize
from physeme.capture.take import AudioTrack, MarkerTake
from physeme.capture.trc import read_trc, write_trc

__all__ = [
    "AudioTrack",
    "AxisMap",
    "CaptureError",
    "HeadStabilization",
    "MarkerMap",
    "MarkerSummary",
    "MarkerTake",
    "StoredArrays",
    "TakeSummary",
    "attach_media",
    "load_marker_map",
    "map_markers",
    "mm_per_unit",
    "read_audio",
    "read_c3d",
    "read_csv",
    "read_markers",
    "read_phone_labels",
    "read_take_arrays",
    "read_transcript",
    "read_trc",
    "rigid_fit",
    "stabilize_head",
    "summarize",
    "to_model_axes",
    "write_csv",
    "write_take_arrays",
    "write_trc",
]
