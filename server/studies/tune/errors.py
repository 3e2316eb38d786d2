"""The tuner's one error, :class:`TuneError`: bad input to ``petc tune`` or to the dashboard's study.

Every module of :mod:`server.studies.tune` raises it. ``petc tune`` prints its
message and exits 2; ``/api/tune`` answers it as 422 (409 while a study runs,
404 for a trial that is not in the study).
"""

from __future__ import annotations


class TuneError(ValueError):
    """Bad tuning input (a space file, an objective, a scenario, a Ray address, a storage); the message names it."""
