"""Hypothesis profiles for every test folder (STYLE.md item 9).

``ci`` (default): derandomized, no example database, no deadline, print the reproduction
blob: the same examples on every run and every machine. ``thorough``: many more examples,
randomized. Choose with ``LEXISAFE_PROFILE=thorough`` (``HYPOTHESIS_PROFILE`` also works).
"""

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    max_examples=60,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "thorough",
    derandomize=False,
    deadline=None,
    print_blob=True,
    max_examples=2000,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
PROFILE = os.environ.get("LEXISAFE_PROFILE", os.environ.get("HYPOTHESIS_PROFILE", "ci"))
settings.load_profile(PROFILE)
