"""The claim ledger of the LexiSafe paper: one record per claim, and nothing else.

A :class:`Claim` says where the claim is in the paper (its LaTeX label and location), what it
states, of which kind it is, in which regime it is checked, and the verdict recorded for it
(``expected``), with the condition under which a refuted step does hold where one was found.
Each record's ``expected`` is the only place its expected verdict is written; the check that
measures a claim is ``proofs_check.checks.registry.CHECKS[claim id]``, and
``proofs_check.checks.registry.measure`` / ``verdicts`` run them.

Verdicts: ``holds`` (adversarial search found no violation; the figure says how much was
searched), ``refuted`` (a shrunk counterexample, saved under ``counterexamples/`` and
re-checked in rational arithmetic by ``test_counterexamples.py``), ``consistent`` /
``inconsistent`` (a measured exponent inside / outside the claimed one), ``inconclusive``
(what would decide it is written in ``plan``). ``test_ledger.py`` asserts that every
measured verdict equals the recorded ``expected``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Claim", "CLAIMS", "claim", "KINDS", "VERDICTS"]

VERDICTS = ("holds", "refuted", "consistent", "inconsistent", "inconclusive")

KINDS = (
    "exact identity",
    "exact inequality",
    "exact limit",
    "asymptotic rate",
    "algorithm behaviour",
    "definition",
)


@dataclass(frozen=True)
class Claim:
    """One claim: where it is, what it says, where it is checked, what verdict is recorded."""

    id: str
    label: str
    location: str
    statement: str
    kind: str
    regime: str
    expected: str
    condition: str = ""
    plan: str = ""


_P = "proof of lemma_1"
_T1 = "proof of theorem_1"
_LEM_REGIME = (
    "hypothesis cmdps: S<=4, A<=3, gamma<=0.95, any pi, pi_b with min prob 0.05 "
    "(so C < inf), Q_hat = Q^pi + delta with delta in [-5, 5]; float64 search, "
    "rational re-check of counterexamples"
)
_T1_REGIME = (
    "hypothesis cmdps with one cost; pi* = exact cost-minimising policy (definition_1 "
    "with an inactive KL ball), pi_b min prob 0.05, Q_hat = Q^{pi*} + delta, "
    "delta in [-5, 5], xi = 0.7"
)
#: The limit regime of the rate claims (``proofs_check.rates``): the quantity as stated, with
#: exact ground truth on tabular CMDPs, so the measured error is estimation error only.
_LIMIT = "limit regime (the quantity as stated, exact ground truth, estimation error only): "
_PAPER_REGIME = (
    "paper's hyperparameters (tabular IQL xi = 0.7, beta = 1) on the empirical model vs the "
    "same algorithm on the true model: estimation error only (the bias at infinite data is "
    "reported in the evidence, not fitted)"
)


def _paper_regime(base: Claim, expected: str) -> Claim:
    """The rate claim ``base`` measured in the paper's own regime (:data:`_PAPER_REGIME`)."""
    return Claim(
        f"{base.id}.paper_regime",
        base.label,
        base.location,
        base.statement,
        base.kind,
        _PAPER_REGIME,
        expected,
    )


_MAIN: tuple[Claim, ...] = (
    Claim(
        "lemma1.contraction",
        "lemma_1",
        _P,
        "for all pi, Q1, Q2: ||T^pi Q1 - T^pi Q2||_inf <= gamma ||Q1 - Q2||_inf",
        "exact inequality",
        _LEM_REGIME,
        "holds",
    ),
    Claim(
        "lemma1.eq19",
        "eq_19",
        _P,
        "for all pi, Q_hat: ||Q^pi - Q_hat||_inf <= ||T^pi Q_hat - Q_hat||_inf / (1 - gamma)",
        "exact inequality",
        _LEM_REGIME,
        "holds",
    ),
    Claim(
        "lemma1.eq20",
        "eq_20",
        _P,
        "for all Q_hat (pi, pi_b under assumption_1 with C = "
        "max d^pi/d^{pi_b}): ||T Q_hat - Q_hat||_inf <= sqrt(C E_{d^{pi_b}}[(T Q_hat - "
        "Q_hat)^2])",
        "exact inequality",
        _LEM_REGIME,
        "refuted",
        condition="holds iff max res^2 <= C E_{d^{pi_b}}[res^2]; sufficient: C >= "
        "1/min_{s,a} d^{pi_b}(s,a). What assumption_1 does give is the d^pi-weighted form "
        "(lemma1.eq20_corrected). C is read per policy (assumption_1's C for the pi being "
        "evaluated); under the class-wide reading (one C for every policy considered, e.g. "
        "the sup over deterministic policies) the stored minimal example is an equality, "
        "while a 2-state instance (gamma 0.5, P(s1|s0) = 0.1, pi = pi_b uniform, Q_hat off by "
        "1 at (s1, a1)) violates both readings: lhs 1.0 vs rhs 0.024 (per-policy C) / "
        "0.049 (class-wide C).",
    ),
    Claim(
        "lemma1.eq20_corrected",
        "eq_20",
        _P,
        "E_{d^pi}[res^2] <= C E_{d^{pi_b}}[res^2] "
        "(assumption_1 applied to the d^pi-weighted norm instead of the sup norm)",
        "exact inequality",
        _LEM_REGIME,
        "holds",
    ),
    Claim(
        "lemma1.uniform_convergence",
        "lemma_1",
        _P + ", uniform-convergence display",
        "sup_{Q in F} |E(Q) - E_tilde(Q)| <= O(nu_m^2 (VCdim + log 1/rho) / |D|) (-> 0 as "
        "|D| -> inf), E_tilde with sampled targets y_hat_i",
        "exact limit",
        _LEM_REGIME + "; |D| -> inf: E_tilde(Q) -> E(Q) + gamma^2 E_{d^{pi_b}} Var_{s'}"
        "[V_Q(s')] exactly (law of large numbers), Q = Q^pi",
        "refuted",
        condition="holds only for deterministic transitions (Var_{s'} = 0 on supp d^{pi_b}); "
        "otherwise the double-sampling bias gamma^2 E Var does not vanish with |D|",
    ),
    Claim(
        "lemma1.statement",
        "lemma_1",
        "lemma_1",
        "w.p. 1-rho: sup_{s,a}|Q^pi - Q_hat| <= "
        "O(nu_m sqrt(C)/(1-gamma) sqrt((VCdim + log 1/rho)/|D|))",
        "asymptotic rate",
        _LIMIT + "exact FQE of pi on the empirical model, sup over every (s, a); |D|, C and "
        "T = 1/(1-gamma) sweeps (garnet, two-arm, chain, partial-coverage garnet) and "
        "hypothesis-drawn instances",
        "inconsistent",
        plan="see check; note the sup over all (s,a) includes pairs no data reaches",
    ),
    Claim(
        "thm1.pdl",
        "theorem_1",
        _T1 + ", first display",
        "J_c(pi_safe) - J_c(pi*) = 1/(1-gamma) E_{d^{pi_safe}}[A^{pi*}_c] (d normalised)",
        "exact identity",
        _T1_REGIME + ", pi_safe arbitrary",
        "holds",
        condition="the advantage must be that of the comparator (printed: pi*_safe on the "
        "left, A^{pi*} on the right; the same policy is meant)",
    ),
    Claim(
        "thm1.advantage_split",
        "theorem_1",
        _T1 + ", add-and-subtract + triangle",
        "|A^{pi*}(s,a)| <= |Q* - Q_hat| + |V* - V_hat| (here in d^{pi_safe}-expectation), "
        "V_hat = E_{pi*} Q_hat",
        "exact inequality",
        _T1_REGIME + ", pi_safe arbitrary",
        "refuted",
        condition="the term Q_hat - V_hat is dropped; the signed form holds when "
        "E_{a~pi_safe} Q_hat(s,a) <= V_hat(s) (pi_safe greedy in Q_hat): "
        "thm1.advantage_split.greedy",
    ),
    Claim(
        "thm1.advantage_split.iql_v",
        "theorem_1",
        _T1,
        "as thm1.advantage_split with V_hat the xi-expectile of Q_hat under pi_b (IQL, eq_6)",
        "exact inequality",
        _T1_REGIME + ", pi_safe arbitrary",
        "refuted",
    ),
    Claim(
        "thm1.advantage_split.greedy",
        "theorem_1",
        _T1,
        "signed: E_{d^{pi_safe}}[A^{pi*}] "
        "<= E_{d^{pi_safe}}[|Q* - Q_hat| + |V* - V_hat|] for pi_safe greedy (min) in Q_hat",
        "exact inequality",
        _T1_REGIME + ", pi_safe = greedy(Q_hat)",
        "holds",
    ),
    Claim(
        "thm1.eq29_first",
        "eq_29",
        _T1,
        "|J(pi_safe) - J(pi*)| <= 1/(1-gamma) E_{d^{pi_safe}}|A^{pi*}|",
        "exact inequality",
        _T1_REGIME + ", pi_safe arbitrary",
        "holds",
    ),
    Claim(
        "thm1.eq29",
        "eq_29",
        _T1,
        "|J(pi_safe) - J(pi*)| <= 1/(1-gamma) (||Q_hat - Q*|| + "
        "||V_hat - V*||), V_hat = E_{pi*} Q_hat",
        "exact inequality",
        _T1_REGIME + ", pi_safe arbitrary",
        "refuted",
        condition="holds for pi_safe greedy in Q_hat and pi* optimal (then J(pi*) <= "
        "J(pi_safe) and the dropped term is <= 0)",
    ),
    Claim(
        "thm1.sup_as_mean",
        "theorem_1",
        _T1,
        "||V_hat - V*||_inf^2 = E_{s~d^{pi_safe}}[(E_{pi*}[Q_hat - Q*])^2]",
        "exact identity",
        _T1_REGIME,
        "refuted",
        condition="a sup norm is not a weighted mean: only >= holds, the wrong direction "
        "for the bound; equality needs |V_hat - V*| constant on supp d^{pi_safe} and <= "
        "that constant elsewhere",
    ),
    Claim(
        "thm1.jensen",
        "theorem_1",
        _T1 + ", Jensen step",
        "|V_hat - V*| <= E_{pi*}|Q_hat - "
        "Q*| and E_s[(E_{pi*}[Q_hat - Q*])^2] <= E_s E_{pi*}[(Q_hat - Q*)^2], V_hat = "
        "E_{pi*} Q_hat (as the proof recalls)",
        "exact inequality",
        _T1_REGIME,
        "holds",
    ),
    Claim(
        "thm1.jensen.iql_v",
        "theorem_1",
        _T1,
        "the Jensen step with V_hat the xi-expectile of Q_hat under pi_b (IQL)",
        "exact inequality",
        _T1_REGIME,
        "refuted",
        condition="IQL's V_hat is not an average of Q_hat under pi*; Jensen does not apply",
    ),
    Claim(
        "thm1.closeness",
        "theorem_1",
        _T1 + ", 'pi_safe and pi* close'",
        "||V_hat - V*||_inf <= ||Q_hat - Q*||_inf, V_hat = E_{pi*} Q_hat",
        "exact inequality",
        _T1_REGIME + ", pi_safe arbitrary (closeness not needed)",
        "holds",
    ),
    Claim(
        "thm1.closeness.iql_v",
        "theorem_1",
        _T1,
        "||V_hat - V*||_inf <= ||Q_hat - Q*||_inf, V_hat the xi-expectile of Q_hat under pi_b",
        "exact inequality",
        _T1_REGIME,
        "refuted",
        condition="holds with the expectile bias added: thm1.closeness.iql_v_bias; the "
        "bias is 0 iff expectile_{xi, pi_b}(Q*(s,.)) = V*(s) (e.g. xi = 1/2 and pi_b = pi*)",
    ),
    Claim(
        "thm1.closeness.iql_v_bias",
        "theorem_1",
        _T1,
        "||V_hat - V*|| <= ||Q_hat - Q*|| + ||expectile_{pi_b}(Q*) - V*||",
        "exact inequality",
        _T1_REGIME,
        "holds",
    ),
    Claim(
        "thm1.factor2",
        "theorem_1",
        _T1 + ", last display",
        "|J_c(pi_safe) - J_c(pi*)| <= "
        "2/(1-gamma) ||Q_hat - Q*||_inf, pi_safe as IQL extracts it (AWR, beta_c = 1)",
        "exact inequality",
        _T1_REGIME + ", pi_safe = pi_b exp(-beta A_hat)/Z",
        "refuted",
        condition="holds for pi_safe greedy in Q_hat (thm1.factor2.greedy), i.e. beta -> inf"
        " with an unrestricted argmin; a finite beta leaves a gap even with Q_hat = Q*. "
        "The comparator pi* has no KL ball: in the stored 1-state example AWR with beta = 1 is "
        "itself the KL-restricted optimum at eps = KL(pi_safe || pi_b) = 0.0136, so the gap "
        "needs eps larger than that (the paper fixes no eps)",
    ),
    Claim(
        "thm1.factor2.greedy",
        "theorem_1",
        _T1,
        "the same for pi_safe = argmin_a Q_hat",
        "exact inequality",
        _T1_REGIME + ", pi_safe greedy",
        "holds",
    ),
    Claim(
        "thm1.statement",
        "theorem_1",
        "theorem_1",
        "w.p. 1-rho: J_c(pi_safe) <= kappa + "
        "O(c_m sqrt(C_safe) sqrt(d_theta L log d_theta + log 1/rho) / ((1-gamma)^2 "
        "sqrt|D|))",
        "asymptotic rate",
        _LIMIT + "pi_safe = the exact cost minimiser on the empirical model over the seen "
        "actions; near-tie families (|D|, C_safe, T sweeps), fixed instances falsify only",
        "consistent",
    ),
    Claim(
        "thm2.factor2",
        "theorem_2",
        "proof of theorem_2",
        "J_r(pi*) - J_r(pi_perf) <= "
        "2/(1-gamma) ||Q^{pi*}_r - Q_hat_r||_inf, pi_perf by AWR (beta_r = 1)",
        "exact inequality",
        _T1_REGIME.replace("cost-minimising", "reward-maximising"),
        "refuted",
        condition="holds for pi_perf greedy in Q_hat_r (thm2.factor2.greedy). As for "
        "thm1.factor2, the comparator has no KL ball: in the stored 1-state example AWR is the "
        "KL-restricted optimum at eps = 0.0440",
    ),
    Claim(
        "thm2.factor2.greedy",
        "theorem_2",
        "proof of theorem_2",
        "the same for pi_perf = argmax_a Q_hat_r",
        "exact inequality",
        "as thm2.factor2, greedy",
        "holds",
    ),
    Claim(
        "thm2.statement",
        "theorem_2",
        "theorem_2",
        "w.p. 1-rho: J_r(pi*) - J_r(pi_perf) <= "
        "O(r_m sqrt(C_perf) sqrt(d_theta L log d_theta + log 1/rho)/((1-gamma)^2 sqrt|D|))",
        "asymptotic rate",
        _LIMIT + "pi_perf = the exact reward maximiser on the empirical model over the seen "
        "actions; near-tie families (|D|, C_perf, T sweeps), fixed instances falsify only",
        "consistent",
    ),
    Claim(
        "thm3.inversion",
        "theorem_3",
        "proof of theorem_3",
        "N = T^4/eps^2 max{c_m^2 C_safe "
        "X, r_m^2 C_perf X} makes both bounds of theorem_1, theorem_2 <= eps (constants 1, X = "
        "d_theta L log d_theta + log 1/rho)",
        "exact identity",
        "random positive constants",
        "holds",
    ),
    Claim(
        "thm3.sample_complexity",
        "theorem_3",
        "theorem_3",
        "N = O~(T^4/eps^2 max{c_m^2 C_safe d_theta L, r_m^2 C_perf d_theta L})",
        "asymptotic rate",
        _LIMIT + "N(eps), the |D| from which both the theorem_1 violation and the theorem_2 "
        "shortfall stay <= eps, against 1/eps and T",
        "consistent",
    ),
    Claim(
        "cor1.k_scaling",
        "corollary_1",
        "corollary_1",
        "N = O~(T^4/eps^2 max{K c_m^2 C_safe d_theta L, r_m^2 C_perf d_theta L}): linear in K",
        "asymptotic rate",
        _LIMIT + "solve_lexicographic on the empirical model (seen pairs) vs on the true "
        "model, K = 1..4 costs, N(eps) against K",
        "inconsistent",
        condition="one garnet family, K = 1..4, thresholds by the rule fixed in advance "
        "(kappa_j = m_j + 0.1 (M_j - m_j)); disclosure: the K sweep's 24 seeds are a count "
        "chosen after an 8-seed run had come out inconclusive (1.47 [0.51, 2.60]) and before "
        "the 24-seed result was known; the growth follows the optimum's sum of cost multipliers, "
        "which the corollary's bound leaves out. K here is the number of costs; the paper's K "
        "counts phases (costs + 1), under which the claimed local slope over 1..4 costs is "
        "ln(5/2)/ln(4) = 0.66 rather than 1 (the headline stays inconsistent; the paper regime's "
        "0.48 [0.25, 0.69] would straddle it). An O(K) bound with an unknown constant is not "
        "refuted by four K values: this is local-exponent evidence",
    ),
    Claim(
        "def1.cmdp_as_lexicographic",
        "definition_1",
        "definition_1, definition_3, eq_2",
        "the CMDP eq_2 is solved by the lexicographic sequence of definition_1 (definition_3"
        " for several costs)",
        "definition",
        "5 garnets S=6, A=3, K=2, gamma=0.9, thresholds midway, no KL restriction (exact LPs)",
        "holds",
        condition="as printed the later stages range over {J_c <= kappa}, so the sequence "
        "is the CMDP; the 'strict hierarchical priority' reading (argmin sets) is not. This "
        "'holds' is definitional (the check compares two exact solvers of the same program "
        "and cannot fail for a correct solver); the informative part is the strict-priority "
        "gap in the figure. eq_2 is printed per state (V_c(s) <= kappa), read here as J_c",
    ),
    Claim(
        "alg.loss_signs",
        "alg:algorithm",
        "sec:method (Section IV) displays, eq_8, eq_11, lambda_update, eq_17",
        "each printed policy objective moves the policy the "
        "intended way (cost phase lowers J_c, reward phase raises J_r)",
        "algorithm behaviour",
        "exact critics of pi_b (xi = 1/2), beta = 1, lam = 0, first-"
        "order change on tabular logits at log pi_b",
        "refuted",
        condition="lambda = 0: the sign of the printed cost-penalty term (+lam A^c in the "
        "lambda_update display, -lam A^c under eq_11's descent) is not exercised by this "
        "check; docs/paper_notes.md lists it",
    ),
    Claim(
        "alg.lambda_update",
        "alg:lexisafe_multi_single_theta_clean",
        "alg:algorithm L13 (Algorithm 1, line 13), alg:lexisafe_multi_single_theta_clean L9-L12 "
        "(Algorithm 2, lines 9-12), text after lambda_update",
        "C_hat (batch mean of "
        "V^c_eta(s)) is an unbiased estimate of E_{tau~pi}[C(tau)] for the trained pi",
        "algorithm behaviour",
        "exact critics, pi = pi_b, data law d^{pi_b}",
        "refuted",
        condition="reads alg:lexisafe_multi_single_theta_clean L9 (batch mean of V^c_eta over "
        "dataset states); if alg:algorithm's C_hat(tau) were the empirical discounted "
        "return of dataset trajectories it would be unbiased for J_c(pi_b), but under "
        "either reading it does not depend on the policy being trained",
    ),
    Claim(
        "alg.fixed_point",
        "alg:lexisafe_multi_single_theta_clean",
        "alg:algorithm, alg:lexisafe_multi_single_theta_clean (Algorithms 1, 2)",
        "the algorithms converge to the optimum of definition_1 / definition_3 restricted to the "
        "behaviour support",
        "algorithm behaviour",
        "bias at infinite data: the exact limit of lexisafe_tabular on the true model "
        "(variant intended; printed closed-form SC has no argmax, printed MC closed form = "
        "intended) with the paper's hyperparameters xi = 0.7, beta = 1 and lambda estimate "
        "(dataset_value), closed-form and small-step gradient schedules, vs "
        "solve_lexicographic(restrict=Support(pi_b), on_infeasible='relax'); 12 garnets "
        "S=8, A=3, gamma=0.9, K=1 and 2, kappa binding / slack / unreachable; rule: holds iff "
        "|J_r gap| <= 1e-3 r_max/(1-gamma) and violation <= 1e-3 c_max/(1-gamma) everywhere",
        "refuted",
        condition="holds (on these instances) only in the limit regime with closed-form "
        "extraction and a closed-loop lambda (alg.fixed_point.limit); with the paper's "
        "lambda estimate lambda_inf is 0 or inf by the sign of a data constant. Caveat: "
        "the comparator has no KL ball, so the slack cases with "
        "lambda_inf = 0 fail by AWR's beta = 1 proximity alone (against KLBall(pi_b, eps) at "
        "the limit policy's own KL, 0.0129, the gap is 5.8e-5); the lambda_inf = inf cases "
        "(C_hat > kappa) fail against that reference too (K=1 seed 0 binding: 0.328), so the "
        "verdict stands",
    ),
    Claim(
        "alg.fixed_point.limit",
        "alg:lexisafe_multi_single_theta_clean",
        "alg:algorithm, alg:lexisafe_multi_single_theta_clean (Algorithms 1, 2)",
        "the same in the limit regime xi_r -> 1, xi_c -> 0, beta -> inf, closed-form "
        "extraction, lambda from the exact J_c of the trained policy (closed loop)",
        "algorithm behaviour",
        "xi = 0.999, xi_c = 0.001, beta_r = beta_c = 100, closed form, "
        "cost_estimate='policy_exact' (K = 1: lambda_inf by bisection of J_c(pi_lambda) = "
        "kappa), the 6 K = 1 garnets of alg.fixed_point; the paper's lambda estimate and the "
        "gradient schedule are reported in alg.fixed_point's regime only",
        "holds",
    ),
    Claim(
        "alg.fixed_point.corrected",
        "alg:lexisafe_multi_single_theta_clean",
        "alg:algorithm, alg:lexisafe_multi_single_theta_clean (Algorithms 1, 2) with the "
        "corrections of docs/paper_notes.md ('What the correction changes and why')",
        "the corrected algorithm (intended signs, closed-loop critics and cost estimate, "
        "sequential definition_3 stages with relaxed stages held at least value + slack, beta "
        "annealed to beta_max, projected-Newton dual ascent) has as its infinite-data fixed "
        "point the optimum of definition_1 / definition_3 restricted to the behaviour support",
        "algorithm behaviour",
        "lexisafe_corrected_tabular on the true model at its defaults (beta = 10^k / nu_max up "
        "to log(1/p_min) / (1e-5 nu_max), hold slack 1e-7 c_max/(1-gamma)) vs "
        "solve_lexicographic(restrict=Support(pi_b), on_infeasible='relax'); the 12 garnets "
        "of alg.fixed_point, the same recipe at K = 3 (seeds 0, 1), and driving_cmdp "
        "(Dirichlet behaviour minus one action per state: binding / slack / unreachable; "
        "kappa = (0.2, 1.0) in both orders with it and with the uniform behaviour): 25 cases; "
        "rule: holds iff every run converged and max(|J_r gap|, max_j |J_cj gap|) <= 1e-3 "
        "max(r_max, c_max)/(1-gamma) on every case",
        "holds",
        condition="each correction is needed on these instances: the paper's lambda estimate, "
        "beta = 1, or the printed signs each give a distance above 1e-3 "
        "(tests/test_corrected_tabular.py, negative controls); what remains is lam_hold * slack "
        "from relaxed stages (worst 2.4e-5: driving, uniform behaviour, speed first, lam = 238)",
    ),
    Claim(
        "alg.phase_order",
        "fig:lexi_multi_cost",
        "fig:lexi_multi_cost",
        "each phase's cost is met before the next phase moves",
        "algorithm behaviour",
        "exact trajectories of lexisafe_tabular (gradient steps on tabular logits from "
        "log pi_b, lr 1, nu_lam = 1/3, xi = 0.7, beta = 1, 300 iterations), interleaved "
        "(alg:algorithm, alg:lexisafe_multi_single_theta_clean as printed) and sequential "
        "(phase j runs costs 0..j alone until J_cj <= kappa_j) schedules, intended and "
        "printed, both lambda estimates; 3 garnets (K = 2, 2, 1) with kappa between "
        "J_c(pi_b) and each phase's own limit; rule: holds iff every phase meets kappa in "
        "order and the next objective has made <= 10% of its total improvement by then",
        "refuted",
    ),
    Claim(
        "alg.no_safety_drift",
        "alg:algorithm",
        "contribution (1)",
        "once the safety phase "
        "has converged the cost stays within its threshold for the rest of training",
        "algorithm behaviour",
        "the interleaved trajectories of alg.phase_order (both variants, dataset_value and "
        "policy_exact lambda); converged = J_cj <= kappa_j for 10 iterations in a row; rule: "
        "refuted iff a later J_cj > kappa_j + 1e-6 c_max/(1-gamma)",
        "refuted",
        condition="no drift was seen with the intended losses (alg.no_safety_drift.intended); "
        "the printed losses drift",
    ),
    Claim(
        "alg.no_safety_drift.intended",
        "alg:algorithm",
        "contribution (1)",
        "the same with the intended (sign-corrected) losses",
        "algorithm behaviour",
        "as alg.no_safety_drift, variant intended only (3 garnets x 2 lambda estimates: a "
        "small search)",
        "holds",
    ),
    # ---------------------------------------------------------------- negative controls
    Claim(
        "control.contraction_gamma2",
        "lemma_1",
        "control (false)",
        "||T Q1 - T Q2|| <= gamma^2 ||Q1 - Q2||",
        "exact inequality",
        _LEM_REGIME,
        "refuted",
    ),
    Claim(
        "control.eq19_without_horizon",
        "eq_19",
        "control (false)",
        "||Q^pi - Q_hat|| <= ||T Q_hat - Q_hat|| (no 1/(1-gamma))",
        "exact inequality",
        _LEM_REGIME,
        "refuted",
    ),
    Claim(
        "control.pdl_missing_factor",
        "theorem_1",
        "control (false)",
        "J(pi) - J(pi') = E_{d^pi}[A^{pi'}] with normalised d",
        "exact identity",
        _T1_REGIME,
        "refuted",
    ),
    Claim(
        "control.contraction_optimality",
        "lemma_1",
        "control (true)",
        "||T* Q1 - T* Q2|| <= gamma ||Q1 - Q2||",
        "exact inequality",
        _LEM_REGIME,
        "holds",
    ),
    Claim(
        "control.pdl_any_pair",
        "theorem_1",
        "control (true)",
        "J(pi) - J(pi') = E_{d^pi}[A^{pi'}]/(1-gamma) for every pair of policies",
        "exact identity",
        _T1_REGIME + ", both policies arbitrary",
        "holds",
    ),
)
_BY_ID_MAIN = {c.id: c for c in _MAIN}

CLAIMS: tuple[Claim, ...] = (
    *_MAIN,
    # ---------------------------------------------------------------- rates, paper regime
    _paper_regime(_BY_ID_MAIN["lemma1.statement"], "inconsistent"),
    _paper_regime(_BY_ID_MAIN["thm1.statement"], "consistent"),
    _paper_regime(_BY_ID_MAIN["thm2.statement"], "inconsistent"),
    _paper_regime(_BY_ID_MAIN["thm3.sample_complexity"], "inconclusive"),
    _paper_regime(_BY_ID_MAIN["cor1.k_scaling"], "consistent"),
    # ---------------------------------------------------------------- network size, controls
    Claim(
        "thm1.network_factor",
        "theorem_1",
        "theorem_1 / theorem_2 (VCdim = O(d_theta L log d_theta), anthony2009neural)",
        "at fixed |D| the deep critic's error is O(sqrt(d_theta L log d_theta)): "
        "exponent <= +1/2 in d_theta L log d_theta",
        "asymptotic rate",
        "deep IQL critic (lexi_deep, xi = 0.7), garnet S=8 A=3, |D|=300, width and depth "
        "sweeps; error against the true model's IQL values",
        "consistent",
        condition="consistent with the upper bound, but the factor is not what drives the "
        "error: flat in width (beyond width 8) and in depth; the tabular estimation "
        "error of the data sets the floor (one-hot states cap the effective capacity)",
    ),
    Claim(
        "control.rate_true_exponent",
        "control",
        "negative controls of the rate machinery (proofs_check.rates)",
        "a synthetic error |Z| |D|^(-1/2) (Z standard normal) decays like |D|^(-1/2), "
        "and the |D| needed for accuracy eps grows like eps^(-2)",
        "asymptotic rate",
        "synthetic, the rate machinery of proofs_check.rates",
        "consistent",
    ),
    Claim(
        "control.rate_wrong_exponent",
        "control",
        "negative controls of the rate machinery (proofs_check.rates)",
        "deliberately false: the same error decays like |D|^(-1); and a biased error "
        "0.02 + |Z| |D|^(-1/2) decays like |D|^(-1/2)",
        "asymptotic rate",
        "synthetic, the rate machinery of proofs_check.rates",
        "inconsistent",
    ),
)

_BY_ID = {c.id: c for c in CLAIMS}
if len(_BY_ID) != len(CLAIMS):  # pragma: no cover - a programming error in the ledger
    raise RuntimeError("proofs_check.claims: duplicate claim ids")


def claim(claim_id: str) -> Claim:
    """The ledger entry ``claim_id``."""
    return _BY_ID[claim_id]
