"""How many examples a fuzz test runs: a few hundred in ``make test``, 10,000 in the nightly run.

A fuzz test uses ``@fuzz_settings()`` instead of a fixed ``max_examples`` so that
``HYPOTHESIS_PROFILE=nightly`` (``make fuzz``) scales every one of them up.
"""

from __future__ import annotations

import os
from typing import Any

from hypothesis import HealthCheck, settings

NIGHTLY_EXAMPLES = 10_000


def nightly() -> bool:
    """Whether this is the nightly-size run."""
    return os.environ.get("HYPOTHESIS_PROFILE") == "nightly"


def fuzz_settings(examples: int = 200) -> Any:
    """Settings for a fuzz test: ``examples`` normally, ``NIGHTLY_EXAMPLES`` in the nightly run."""
    return settings(
        max_examples=NIGHTLY_EXAMPLES if nightly() else examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
    )
