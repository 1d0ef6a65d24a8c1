"""Physemes: phone-sized pieces of captured activation signals, and their versioned store.

* :class:`Physeme`, :func:`extract_physemes` (:class:`TakeSignals`, :class:`ExtractOptions`):
  cut a take's per-frame solution into one physeme per phone, pauses included;
* :mod:`~physeme.physemes.rigid`: SO(3) log/exp and body-frame head velocities;
* :mod:`~physeme.physemes.sources`: a rebuild's inputs, from the store or a folder;
* :func:`rebuild`: the nightly job (extract, build, validate, switch; idempotent);
* :func:`load_current_physemes`, :func:`by_phone`: read the current set for synthesis.

The tables and store functions are in :mod:`physeme.store.physemes`.
"""

from physeme.physemes.errors import PhysemeInputError, RebuildError
from physeme.physemes.extract import ExtractOptions, TakeExtraction, TakeSignals, extract_physemes
from physeme.physemes.library import (
    by_phone,
    load_current_physemes,
    load_set_physemes,
    physeme_from_record,
)
from physeme.physemes.physeme import Physeme
from physeme.physemes.rebuild import (
    RebuildOptions,
    RebuildOutcome,
    extract_all,
    input_hash,
    rebuild,
)
from physeme.physemes.rigid import head_velocities, integrate_velocities, so3_exp, so3_log
from physeme.physemes.sources import (
    Inputs,
    TakeInput,
    inputs_from_directory,
    inputs_from_store,
    read_take_npz,
    write_take_npz,
)

__all__ = [
    "ExtractOptions",
    "Inputs",
    "Physeme",
    "PhysemeInputError",
    "RebuildError",
    "RebuildOptions",
    "RebuildOutcome",
    "TakeExtraction",
    "TakeInput",
    "TakeSignals",
    "by_phone",
    "extract_all",
    "extract_physemes",
    "head_velocities",
    "input_hash",
    "inputs_from_directory",
    "inputs_from_store",
    "integrate_velocities",
    "load_current_physemes",
    "load_set_physemes",
    "physeme_from_record",
    "read_take_npz",
    "rebuild",
    "so3_exp",
    "so3_log",
    "write_take_npz",
]
