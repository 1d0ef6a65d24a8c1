"""Physeme: physics-based speech animation of the human face.

The package is organised by responsibility: ``cli`` (the ``physeme`` command),
``settings`` (configuration from the environment), ``worker`` (talking to the
C++ ``physeme-worker`` processes) and, as they land, ``capture``, ``model``,
``jobs``, ``store``, ``api``, ``align``, ``physemes`` and ``synth``.
``physeme.v1`` holds the protocol classes generated from ``proto/physeme/v1``
by ``make build`` (never edited by hand, never committed).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    # pyproject.toml is the single source of the version (the C++ build reads
    # it too); the installed package metadata carries it.
    __version__ = version("physeme")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
