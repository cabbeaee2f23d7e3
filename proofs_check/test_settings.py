"""One profile for everything: ``LEXISAFE_PROFILE`` chooses the hypothesis settings and the
sweep sizes together (``proofs_check.settings``)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

from proofs_check import search
from proofs_check.rates import network, sweeps
from proofs_check.rates.drawn import BUDGET
from proofs_check.settings import (
    ENV_VAR,
    PROFILE_NAMES,
    hypothesis_settings,
    load_hypothesis_profile,
    profile_name,
)


def test_ci_profile_is_the_documented_one():
    ci = hypothesis_settings("ci")
    assert ci.derandomize and ci.database is None and ci.deadline is None and ci.print_blob
    assert ci.max_examples == 60
    assert set(ci.suppress_health_check) == {HealthCheck.too_slow, HealthCheck.data_too_large}
    th = hypothesis_settings("thorough")
    assert not th.derandomize and th.deadline is None and th.max_examples == 2000


def test_the_conftest_loaded_the_chosen_profile():
    assert settings.default.max_examples == hypothesis_settings().max_examples
    assert settings.default.derandomize == hypothesis_settings().derandomize


def test_one_variable_chooses_hypothesis_and_sweep_profiles(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("HYPOTHESIS_PROFILE", "thorough")  # not read
    assert profile_name() == "ci"
    assert search.search_budget() == 60
    monkeypatch.setenv(ENV_VAR, "thorough")
    assert profile_name() == "thorough"
    assert hypothesis_settings().max_examples == 2000 == search.search_budget()
    assert network._profile(None) == "thorough"
    assert profile_name("ci") == "ci"  # an explicit profile wins


def test_unknown_profile_is_an_error(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "default")
    with pytest.raises(ValueError, match=ENV_VAR):
        profile_name()
    with pytest.raises(ValueError):
        load_hypothesis_profile()


def test_every_profile_table_has_every_profile():
    for table in (sweeps.PROFILES, network.NETWORK_PROFILES, BUDGET):
        assert set(table) == set(PROFILE_NAMES)
