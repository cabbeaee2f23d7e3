"""The run profiles of the ledger and of every test folder (STYLE.md item 9).

One environment variable, ``LEXISAFE_PROFILE`` (``ci`` when unset), chooses the profile of
everything at once:

* the hypothesis settings: ``ci`` (the default) is derandomized, keeps no example
  database, has no deadline, prints the reproduction blob and runs 60 examples per
  search; ``thorough`` runs 2000 examples, randomized, no deadline;
* the size of the rate sweeps and of the network-size sweep, whose tables
  (``rates.sweeps.PROFILES``, ``rates.network.NETWORK_PROFILES``, ``rates.drawn.BUDGET``)
  are keyed by the same names.

No other variable is read (``HYPOTHESIS_PROFILE`` in particular is not). The root
``conftest.py`` loads the chosen hypothesis profile for pytest (:func:`load_hypothesis_profile`);
``python -m proofs_check`` loads no conftest and reads the same settings from here
(:func:`hypothesis_settings`), so a pytest process and the command line run identical searches.

The profiles are registered with hypothesis under their own names when this module is
imported; that replaces hypothesis's built-in ``ci`` profile with the one above.
"""

from __future__ import annotations

import os
from typing import Any

from hypothesis import HealthCheck, settings

__all__ = [
    "ENV_VAR",
    "DEFAULT_PROFILE",
    "PROFILE_NAMES",
    "HYPOTHESIS_PROFILES",
    "profile_name",
    "hypothesis_settings",
    "load_hypothesis_profile",
]

#: The one environment variable that chooses the profile.
ENV_VAR = "LEXISAFE_PROFILE"
#: The profile when ``LEXISAFE_PROFILE`` is unset or empty.
DEFAULT_PROFILE = "ci"
#: Every profile name; each profile table of ``proofs_check.rates`` has exactly these keys.
PROFILE_NAMES = ("ci", "thorough")

_HEALTH_CHECKS = [HealthCheck.too_slow, HealthCheck.data_too_large]

#: The hypothesis settings of each profile (besides ``suppress_health_check``: too_slow and
#: data_too_large in both).
HYPOTHESIS_PROFILES: dict[str, dict[str, Any]] = {
    "ci": dict(derandomize=True, database=None, deadline=None, print_blob=True, max_examples=60),
    "thorough": dict(derandomize=False, deadline=None, print_blob=True, max_examples=2000),
}

for _name, _values in HYPOTHESIS_PROFILES.items():
    settings.register_profile(_name, suppress_health_check=_HEALTH_CHECKS, **_values)


def profile_name(profile: str | None = None) -> str:
    """``profile`` if given, else ``LEXISAFE_PROFILE``, else ``ci``; one of
    :data:`PROFILE_NAMES` (anything else raises ``ValueError``)."""
    p = profile or os.environ.get(ENV_VAR) or DEFAULT_PROFILE
    if p not in PROFILE_NAMES:
        raise ValueError(f"{ENV_VAR} / profile = {p!r}: expected one of {list(PROFILE_NAMES)}")
    return p


def hypothesis_settings(profile: str | None = None) -> settings:
    """The hypothesis settings of :func:`profile_name` ``(profile)``."""
    return settings.get_profile(profile_name(profile))


def load_hypothesis_profile(profile: str | None = None) -> str:
    """Make :func:`profile_name` ``(profile)`` hypothesis's current profile (what ``@given``
    tests run under); returns its name. The root ``conftest.py`` calls this."""
    name = profile_name(profile)
    settings.load_profile(name)
    return name
