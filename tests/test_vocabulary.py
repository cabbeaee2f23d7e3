"""One vocabulary: the tabular algorithm's hyperparameters carry lexi_deep.LexiSafeConfig's
names and defaults wherever the two share one, and the old tabular names say what they
became."""

from __future__ import annotations

import dataclasses

import pytest

from lexi_deep import LexiSafeConfig
from lexi_tabular import garnet, uniform_policy
from lexi_tabular.algorithms.lexisafe import TabularLexiSafeConfig, lexisafe_tabular


def mismatched_defaults(tabular_cls, deep_cls) -> list[str]:
    """Fields both configs have whose defaults differ."""
    deep = {f.name: f.default for f in dataclasses.fields(deep_cls)}
    return [
        f.name
        for f in dataclasses.fields(tabular_cls)
        if f.name in deep and f.default != deep[f.name]
    ]


def test_shared_hyperparameters_have_one_name_and_one_default():
    shared = {f.name for f in dataclasses.fields(TabularLexiSafeConfig)} & set(
        LexiSafeConfig.field_names()
    )
    assert {
        "xi_reward",
        "xi_cost",
        "beta_r",
        "beta_c",
        "lambda_lr",
        "lambda_init",
        "alpha",
        "variant",
    } <= shared
    assert mismatched_defaults(TabularLexiSafeConfig, LexiSafeConfig) == []


def test_control_a_different_default_is_found():
    @dataclasses.dataclass(frozen=True)
    class Old:
        alpha: float = 1.0
        xi_reward: float = 0.7

    assert mismatched_defaults(Old, LexiSafeConfig) == ["alpha"]


@pytest.mark.parametrize(
    "old, new",
    [
        ("nu_lam", "lambda_lr"),
        ("lam0", "lambda_init"),
        ("xi_c", "xi_cost"),
        ("lr_c", "actor_step_cost"),
        ("xi", "xi_reward"),
    ],
)
def test_old_names_are_refused_with_the_new_name(old, new):
    m = garnet(5, 2, 2, K=1, gamma=0.5, rng=0).with_thresholds([9.0])
    with pytest.raises(TypeError, match=new):
        lexisafe_tabular(m, uniform_policy(m), n_iter=1, **{old: 0.1})


def test_a_config_and_overrides_give_the_same_run():
    m = garnet(5, 2, 2, K=2, gamma=0.5, rng=0).with_thresholds([1.0, 1.0])
    pi_b = uniform_policy(m)
    cfg = TabularLexiSafeConfig(lambda_lr=0.3, alpha=0.5, n_iter=5, cost_estimate="policy_exact")
    a = lexisafe_tabular(m, pi_b, config=cfg)
    b = lexisafe_tabular(m, pi_b, lambda_lr=0.3, alpha=0.5, n_iter=5, cost_estimate="policy_exact")
    assert (a.policy == b.policy).all() and a.config == b.config
    c = lexisafe_tabular(m, pi_b, config=cfg, alpha=1.0)
    assert not (c.policy == a.policy).all()  # the override reached the run
