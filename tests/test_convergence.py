"""The stopping rule (``lexi_deep.convergence``): a run stops when its multipliers, policy and
critic losses have stopped moving, records whether it did, and a run whose multiplier drifts
open loop (no fixed point) is reported as not converged."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from test_deep_training import BASE, CDATA, CMDP, DATA

from lexi_deep import train
from lexi_deep.convergence import StoppingRule

torch.set_num_threads(1)

# feasible thresholds, sequential phases: the multipliers settle (at 0) and the policy
# converges (the interleaved schedule's K + 1 policy phases, each with its own Adam state,
# pull one policy in different directions and keep it moving at a constant step size)
FEASIBLE = dataclasses.replace(
    BASE, kappa=(9.0, 9.0), full_batch=True, lambda_init=0.0, tau=0.05, schedule="sequential"
)
RULE = StoppingRule(window=200, check_every=50, tol_policy=1e-3, tol_lambda=1e-3, tol_loss=1e-2)


def _run(cfg, steps, **kw):
    return train(cfg, DATA, steps, progress=False, log_every=50, stop=RULE, **kw)


def test_a_full_batch_run_with_feasible_thresholds_converges_before_its_budget():
    run = _run(FEASIBLE, 20_000)
    assert run.converged is True
    assert run.steps < 20_000 and run.steps % RULE.check_every == 0
    assert run.changes["policy_change"] <= RULE.tol_policy
    assert run.changes["lambda_change"] <= RULE.tol_lambda
    assert {"q_loss_change", "v_loss_change"} <= set(run.changes)


def test_a_sequential_run_does_not_stop_before_its_last_phase(monkeypatch):
    """Cost phases held for 400 steps each: the reward phase starts at step 800, and the
    rule waits for it; control: without the phase test the run stops inside a cost phase."""
    cfg = dataclasses.replace(FEASIBLE, phase_steps=400, phase_min_steps=400)
    run = _run(cfg, 20_000)
    assert run.converged is True and run.steps >= 800 + RULE.window
    from lexi_deep.convergence import ConvergenceMonitor

    monkeypatch.setattr(ConvergenceMonitor, "_final_phase", lambda self: True)
    early = _run(cfg, 20_000)
    assert early.converged is True and early.steps < 800


def test_the_exact_return_measure_converges_too():
    run = _run(FEASIBLE, 20_000, stop_cmdp=CMDP)
    assert run.converged is True and run.changes["policy_change"] <= RULE.tol_policy


def test_an_open_loop_multiplier_that_drifts_never_converges():
    """Infeasible thresholds: lambda grows by lambda_lr (C - kappa) every step, for ever."""
    cfg = dataclasses.replace(FEASIBLE, kappa=(0.5, 0.5), lambda_lr=0.1)
    run = _run(cfg, 1000)
    assert run.converged is False and run.steps == 1000
    assert run.changes["lambda_change"] > RULE.tol_lambda


def test_negative_control_a_zero_tolerance_is_never_met():
    rule = dataclasses.replace(RULE, tol_policy=0.0)
    run = train(FEASIBLE, DATA, 1000, progress=False, stop=rule)
    assert run.converged is False and run.steps == 1000


def test_minibatch_and_continuous_runs_are_measured_by_their_actions():
    run = train(BASE, CDATA, 200, progress=False, stop=RULE)
    assert run.converged is False and "policy_change" in run.changes


def test_no_rule_records_nothing():
    run = train(FEASIBLE, DATA, 3, progress=False)
    assert run.converged is None and run.changes == {}


def test_a_resumed_run_stops_where_the_uninterrupted_one_does(tmp_path):
    straight = _run(FEASIBLE, 20_000)
    ck = tmp_path / "ck.pt"
    part = _run(FEASIBLE, 150, checkpoint_path=ck)
    assert part.converged is False
    resumed = _run(FEASIBLE, 20_000, checkpoint_path=ck, resume=True)
    assert (resumed.steps, resumed.converged) == (straight.steps, straight.converged)
    for p, q in zip(straight.trainer.policy.parameters(), resumed.trainer.policy.parameters(),
                    strict=True):  # fmt: skip
        assert torch.equal(p, q)
    # a converged checkpoint resumed with a larger budget trains no further
    again = _run(FEASIBLE, 40_000, checkpoint_path=ck, resume=True)
    assert (again.steps, again.converged) == (straight.steps, True)


def test_the_metrics_file_ends_with_the_rules_verdict(tmp_path):
    path = tmp_path / "m.jsonl"
    run = _run(FEASIBLE, 20_000, metrics_path=path)
    last = json.loads(path.read_text().splitlines()[-1])
    assert last["converged"] is True and last["step"] == run.steps


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(window=0), "window"),
        (dict(window=100, check_every=30), "multiple"),
        (dict(tol_policy=-1.0), "tol_policy"),
        (dict(tol_loss=float("nan")), "tol_loss"),
        (dict(min_steps=-1), "min_steps"),
    ],
)
def test_the_rule_is_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        StoppingRule(**kw)


def test_each_agent_of_a_batched_run_gets_its_own_flag():
    """Agent 0's thresholds are met (its multipliers settle), agent 1's are not (its lambda
    drifts): the run is not converged, agent 0 is and agent 1 is not."""
    cfg = dataclasses.replace(
        FEASIBLE, n_agents=2, agent_kappa=(9.0, 9.0, 0.5, 0.5), lambda_lr=0.1
    )
    run = _run(cfg, 3000, check_kappa=False)
    assert run.converged is False and run.steps == 3000
    assert run.agent_converged == [True, False]


def test_pi_safe_is_the_policy_when_the_safety_phases_end():
    """Sequential schedule, two cost phases of 3 steps: pi_safe is the policy after step 6
    (the reward phase changes the policy after it); the interleaved schedule has none."""
    cfg = dataclasses.replace(BASE, schedule="sequential", phase_steps=3, kappa=(-9.0, -9.0))
    at_end = train(cfg, DATA, 6, progress=False, check_kappa=False).trainer
    later = train(cfg, DATA, 9, progress=False, check_kappa=False).trainer
    assert later.safe_policy_state is not None
    for k, v in at_end.policy.state_dict().items():
        assert torch.equal(later.safe_policy_state[k], v)
    moved = any(not torch.equal(later.policy.state_dict()[k], v)
                for k, v in later.safe_policy_state.items())  # fmt: skip
    assert moved  # control: the final policy is another one
    inter = train(BASE, DATA, 6, progress=False, check_kappa=False).trainer
    assert inter.safe_policy_state is None
