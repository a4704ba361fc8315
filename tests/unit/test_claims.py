"""Unit tests for sim.study.claims: Holm by hand and from a published example, the t-test against scipy, and
each claim's verdict on synthetic studies built to hold, to be contradicted, or to be undecidable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corobot.sim.study import claims as K
from corobot.sim.study import summary as S

# ---------------------------------------------------------------- Holm


def test_holm_by_hand():
    # sorted .001 .007 .014 .031 .042 times 5 4 3 2 1 = .005 .028 .042 .062 .042, then a running max
    adjusted = K.holm([0.042, 0.001, 0.031, 0.014, 0.007])
    assert adjusted == pytest.approx([0.062, 0.005, 0.062, 0.042, 0.028])


def test_holm_published_example():
    # Wikipedia, "Holm-Bonferroni method", example: p = 0.01, 0.04, 0.03, 0.005 at alpha 0.05 rejects H1 and H4
    # only (0.005 < 0.05/4, 0.01 < 0.05/3, then 0.03 > 0.05/2 stops)
    adjusted = K.holm([0.01, 0.04, 0.03, 0.005])
    assert [a <= 0.05 for a in adjusted] == [True, False, False, True]
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02])


def test_holm_caps_at_one_keeps_order_and_handles_edges():
    assert K.holm([]) == []
    assert K.holm([0.3]) == [0.3]
    assert K.holm([0.5, 0.6, 0.9]) == [1.0, 1.0, 1.0]
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.2, 30)
    a = np.array(K.holm(list(p)))
    assert np.all(a >= p) and np.all(a <= 1)
    order = np.argsort(p)
    assert np.all(np.diff(a[order]) >= 0)  # the step-down adjusted p-values are monotone in p
    assert np.all(a <= np.minimum(1, 30 * p) + 1e-15)  # never more conservative than Bonferroni


def test_t_test_p_matches_scipy_on_the_per_map_means():
    from scipy.stats import ttest_1samp

    rng = np.random.default_rng(1)
    by_map = {m: list(rng.normal(0.02, 0.05, 3)) for m in range(12)}
    est = S.clustered(by_map)
    means = [np.mean(v) for v in by_map.values()]
    assert K.t_test_p(est) == pytest.approx(ttest_1samp(means, 0.0).pvalue, rel=1e-9)
    assert math.isnan(K.t_test_p(S.clustered({0: [1.0]})))


# ---------------------------------------------------------------- synthetic studies


def study(
    effects,
    periods=(1, 10, 100),
    n_maps=12,
    n_trials=2,
    noise=0.01,
    lawn=0.2,
    ce_effects=None,
    seed=0,
    identical_at=(1,),
):
    """Records: reward = 0.3 + map offset + effects[selector][period] + noise (none at identical_at)."""
    rng = np.random.default_rng(seed)
    recs = []
    for m in range(n_maps):
        offset = rng.uniform(-0.05, 0.05)  # map-to-map spread: pairing must cancel it
        for t in range(n_trials):
            for p in periods:
                for s, eff in effects.items():
                    same = p in identical_at
                    rr = 0.3 + offset + (0 if same else eff.get(p, 0) + rng.normal(0, noise))
                    ce = 0.6 + (0 if same or not ce_effects else ce_effects.get(s, 0) + rng.normal(0, noise))
                    recs.append(
                        dict(
                            kind="rollout",
                            experiment="voronoi",
                            map=m,
                            trial=t,
                            selector=s,
                            period=float(p),
                            reward_rate=rr,
                            cross_entropy=ce,
                        )
                    )
        recs += [
            dict(kind="lawnmower", experiment="voronoi", map=m, path=k, reward_rate=lawn + offset / 3) for k in range(8)
        ]
    return recs


def test_regret_best_holds_when_it_never_loses_and_wins_somewhere():
    recs = study({"regret": {10: 0.05, 100: 0.0}, "uniform": {}, "entropy": {}})
    c = K.claim_regret_best(recs, "voronoi")
    assert c.verdict == K.HOLDS
    assert "better in 2, worse in 0, indistinguishable in 2 of 4" in c.measured  # period 1 identical: left out


def test_regret_best_is_contradicted_by_one_significant_loss():
    recs = study({"regret": {}, "uniform": {}, "infogain": {100: 0.03}})
    c = K.claim_regret_best(recs, "voronoi")
    assert c.verdict == K.CONTRADICTED and "worse than: infogain at 100" in c.measured


def test_regret_best_is_not_supported_when_nothing_can_be_told_apart():
    recs = study({"regret": {}, "uniform": {}}, noise=0.05)
    assert K.claim_regret_best(recs, "voronoi").verdict == K.NOT_SUPPORTED


def test_holm_correction_changes_a_verdict():
    # many null comparisons and one borderline loss: uncorrected it would count, Holm-corrected it does not
    effects = {"regret": {}, **{f"s{i}": {} for i in range(6)}}
    effects["s0"] = {100: 0.015}
    recs = study(effects, periods=(1, 10, 100, 300), noise=0.02, seed=3)
    cs = K.comparisons(recs, "voronoi", "regret", "reward_rate")
    loss = [c for c in cs if c.other == "s0" and c.period == 100][0]
    assert loss.p < 0.05 <= loss.p_holm and loss.outcome == "indistinguishable"


def test_next_best_holds_at_20_percent_and_is_contradicted_at_1_percent():
    base = 0.3  # regret +20% of the others' 0.3 at period 10
    holds = K.claim_next_best(study({"regret": {10: 0.2 * base}, "uniform": {}, "entropy": {10: -0.02}}), "voronoi")
    assert holds.verdict == K.HOLDS and "vs uniform at period 10" in holds.measured
    small = K.claim_next_best(study({"regret": {10: 0.003, 100: 0.003}, "uniform": {}}, noise=0.002), "voronoi")
    assert small.verdict == K.CONTRADICTED  # +1% with a tight CI: 17% ruled out at every period


@pytest.mark.parametrize("ratio, verdict, where", [(3.3, K.HOLDS, "covers"), (1.25, K.CONTRADICTED, "above")])
def test_lawnmower_gain_at_high_bandwidth(ratio, verdict, where):
    # period 1 is identical for all selectors: regret = 0.3 + offset there; lawnmower 0.3 / ratio
    recs = study({"regret": {}, "uniform": {}}, lawn=0.3 / ratio)
    c = K.claim_lawnmower(recs, "voronoi", "high")
    assert c.verdict == verdict and where in c.measured


def test_lawnmower_gain_measured_matches_the_ratio_of_means():
    recs = study({"regret": {}, "uniform": {}}, lawn=0.1)
    c = K.claim_lawnmower(recs, "voronoi", "high")
    regret = np.mean(
        [r["reward_rate"] for r in recs if r["kind"] == "rollout" and r["selector"] == "regret" and r["period"] == 1.0]
    )
    lawn = np.mean([r["reward_rate"] for r in recs if r["kind"] == "lawnmower"])
    assert f"{100 * (regret / lawn - 1):+.1f}%" in c.measured


def test_infogain_map_claim_uses_cross_entropy_lower_is_better():
    good = study({"infogain": {}, "regret": {}, "uniform": {}}, ce_effects={"infogain": -0.05})
    assert K.claim_infogain_map(good, "voronoi")[0].verdict == K.HOLDS
    bad = study({"infogain": {}, "regret": {}, "uniform": {}}, ce_effects={"infogain": +0.05})
    assert K.claim_infogain_map(bad, "voronoi")[0].verdict == K.CONTRADICTED


def test_no_data_is_said_not_invented():
    recs = study({"uniform": {}, "entropy": {}})
    verdicts = [c.verdict for c in K.evaluate(recs, "voronoi")]
    assert verdicts == [K.NO_DATA] * 5


def test_claims_files_and_the_plot_command(tmp_path, capsys):
    import argparse
    import json

    from corobot.sim.study import plot_cli

    recs = study({"regret": {10: 0.05}, "uniform": {}, "infogain": {}}, ce_effects={"infogain": -0.05})
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    (tmp_path / "study.json").write_text(json.dumps({"experiments": ["voronoi"], "interest": "khot:2"}))
    p = argparse.ArgumentParser()
    plot_cli.add_arguments(p)
    assert plot_cli.run(p.parse_args([str(tmp_path), "--claims"])) == 0
    out = capsys.readouterr().out
    assert "world regime: 2 interesting topics" in out and "**holds**" in out
    data = json.loads((tmp_path / "claims.json").read_text())
    assert [c["verdict"] for c in data["experiments"][0]["claims"]][:1] == [K.HOLDS]
    assert not (tmp_path / "figures").exists()  # --claims draws nothing


# ---------------------------------------------------------------- the low-bandwidth period


def _with_labels(recs, labels):
    return [dict(r, n_labels=labels[r["period"]]) if r["kind"] == "rollout" else r for r in recs]


def test_low_bandwidth_claim_is_tested_where_two_labels_arrive():
    """At 160 one label arrives and at 320 none: every selector gives the same rollout; the claim takes 80."""
    periods = (1, 80, 160, 320)
    recs = study({"regret": {80: 0.1, 160: 0.5, 320: 0.9}, "uniform": {}}, periods=periods, identical_at=(1, 320))
    recs = _with_labels(recs, {1.0: 299, 80.0: 3, 160.0: 1, 320.0: 0})
    assert K.low_bandwidth_period(recs, "voronoi") == 80.0
    c = K.claim_lawnmower(recs, "voronoi", "low")
    assert "regret at period 80:" in c.measured and "at 160, 320 fewer do" in c.measured
    assert "at least 2 labels arrive" in c.claim
    # one rollout at 80 that received a single label (a link that lost one) disqualifies the period
    recs[[i for i, r in enumerate(recs) if r["kind"] == "rollout" and r["period"] == 80.0][0]]["n_labels"] = 1
    assert K.low_bandwidth_period(recs, "voronoi") == 1.0


def test_low_bandwidth_period_without_label_counts_follows_the_channel():
    recs = study({"regret": {}, "uniform": {}}, periods=(1, 80, 160, 320))  # no n_labels: older records
    assert K.low_bandwidth_period(recs, "voronoi") == 80.0  # 300 steps: (300 - 1) // 80 = 3 labels
    assert K.low_bandwidth_period(recs, "voronoi", n_steps=321) == 160.0
    assert K.low_bandwidth_period(recs, "voronoi", n_steps=100) == 1.0
    none = study({"regret": {}}, periods=(160, 320))
    assert K.claim_lawnmower(none, "voronoi", "low").verdict == K.NO_DATA


def test_the_summary_also_reads_the_lawnmower_at_the_longest_labelled_period():
    recs = _with_labels(
        study({"regret": {80: 0.1}, "uniform": {}}, periods=(1, 80, 160, 320), identical_at=(1, 320)),
        {1.0: 299, 80.0: 3, 160.0: 1, 320.0: 0},
    )
    md = S.summary_markdown(recs, {}, ["voronoi"])
    assert "lawnmower at the longest period where at least 2 labels arrive, period 80" in md
    assert "lawnmower at the highest period (lowest bandwidth), period 320" in md  # still said, beside it
