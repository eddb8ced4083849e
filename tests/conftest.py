"""Hypothesis profiles: the default for ``make test``; ``nightly`` (``make fuzz``) for the long fuzz run.

``tests/fuzz.py`` scales the fuzz tests' example counts with the profile.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "nightly", deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
