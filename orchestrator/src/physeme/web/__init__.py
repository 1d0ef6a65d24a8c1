"""The web dashboard of ``physeme serve``: the page, its live stream and the 3D viewer.

* :data:`router` — ``/`` (redirects to the page) and ``/v1/dashboard/...`` (token
  needed): a job's snapshot and live server-sent events (progress, shards, worker
  health), skin sequences for the viewer, physeme activation curves;
* :func:`static_files` — the page (``static/index.html``, ``style.css`` and the
  bundle in ``static/dist/`` that ``npm run build`` in ``orchestrator/web`` writes),
  mounted at ``/ui``;
* :mod:`physeme.web.sequence` — the skin-sequence folder format the viewer plays, its
  writer (:func:`write_sequence`), a forward simulation into one
  (:func:`simulate_sequence`) and a replay of a solved take (:func:`replay_sequence`).
"""

from fastapi import APIRouter

from physeme.web.routes import UI_PATH, api_router, page_router, static_files
from physeme.web.sequence import (
    PhoneSpan,
    SequenceError,
    SequenceManifest,
    SkinSequence,
    read_manifest,
    read_sequence,
    replay_sequence,
    simulate_sequence,
    write_sequence,
)
from physeme.web.settings import WebSettings

router = APIRouter()
router.include_router(page_router)
router.include_router(api_router)

__all__ = [
    "UI_PATH",
    "PhoneSpan",
    "SequenceError",
    "SequenceManifest",
    "SkinSequence",
    "WebSettings",
    "read_manifest",
    "read_sequence",
    "replay_sequence",
    "router",
    "simulate_sequence",
    "static_files",
    "write_sequence",
]
