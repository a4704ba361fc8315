"""Unit tests for sim.study.summary (map-clustered statistics, summary table) and sim.study.plots (figures).

All data is synthetic and tiny; no study is run.
"""

import csv
import io
import json
import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from corobot.sim.study import plots as P
from corobot.sim.study import summary as S
from corobot.sim.study.report import plot_study


def rollout(sel, period, map_, trial, rr, ce=0.5, exp="voronoi"):
    return dict(
        kind="rollout",
        experiment=exp,
        map=map_,
        trial=trial,
        selector=sel,
        period=float(period),
        reward_rate=rr,
        interesting_visited=int(rr * 100),
        cross_entropy=ce,
        n_queries=3,
        n_labels=2,
        seconds=0.01,
    )


def lawn(map_, path, rr, exp="voronoi"):
    return dict(kind="lawnmower", experiment=exp, map=map_, path=path, reward_rate=rr)


# ---------------------------------------------------------------- t quantile


@pytest.mark.parametrize(
    "df, expected",
    [
        (1, 12.706205),
        (2, 4.302653),
        (3, 3.182446),
        (5, 2.570582),
        (10, 2.228139),
        (29, 2.045230),
        (100, 1.983972),
        (10000, 1.960201),
    ],
)
def test_t_quantile_975_matches_tables(df, expected):
    assert S.t_quantile(0.975, df) == pytest.approx(expected, abs=1e-3)
    assert S.t_quantile(0.025, df) == pytest.approx(-expected, abs=1e-3)


def test_t_quantile_other_levels_and_degenerate_df():
    assert S.t_quantile(0.95, 4) == pytest.approx(2.131847, abs=1e-3)
    assert S.t_quantile(0.995, 1) == pytest.approx(63.656741, abs=1e-3)
    assert S.t_quantile(0.5, 7) == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(S.t_quantile(0.975, 0))
    with pytest.raises(ValueError):
        S.t_quantile(1.0, 3)


# ---------------------------------------------------------------- clustering


def test_clustered_averages_each_map_first():
    # per-map means 2, 4, 6 (a pooled mean would be 4.333)
    e = S.clustered({0: [1.0, 3.0], 1: [4.0], 2: [6.0, 6.0, 6.0]})
    assert e.mean == pytest.approx(4.0)
    assert e.se == pytest.approx(2.0 / math.sqrt(3))
    assert e.ci95 == pytest.approx(4.302653 * 2.0 / math.sqrt(3), abs=1e-5)
    assert (e.n_maps, e.n) == (3, 6)
    assert e.lo == pytest.approx(4.0 - e.ci95) and e.excludes_zero is False  # 4 - 4.968 < 0


def test_clustered_one_map_has_no_ci_and_nonfinite_dropped():
    e = S.clustered({0: [1.0, float("nan"), 3.0]})
    assert e.mean == pytest.approx(2.0) and e.n == 2 and e.n_maps == 1
    assert math.isnan(e.se) and math.isnan(e.ci95) and e.excludes_zero is None
    assert S.clustered({}).n_maps == 0


def test_curve_clusters_by_map_per_period():
    recs = [
        rollout("regret", 10, 0, 0, 0.1),
        rollout("regret", 10, 0, 1, 0.3),
        rollout("regret", 10, 1, 0, 0.4),
        rollout("regret", 1, 0, 0, 0.9),
        rollout("entropy", 10, 0, 0, 0.0),
        rollout("regret", 10, 0, 0, 9.0, exp="image"),
    ]
    c = S.curve(recs, "voronoi", "regret", "reward_rate")
    assert sorted(c) == [1.0, 10.0]
    assert c[10.0].mean == pytest.approx((0.2 + 0.4) / 2)
    assert c[10.0].n == 3 and c[10.0].n_maps == 2
    assert c[1.0].n_maps == 1


# ---------------------------------------------------------------- paired differences


def paired_records():
    """entropy is below regret by 0.1, 0.15, 0.2 on maps 0, 1, 2 (every trial), at period 10."""
    recs = []
    for m, gap in enumerate((0.1, 0.15, 0.2)):
        for t in range(2):
            base = 0.5 + 0.1 * m + 0.01 * t  # large map-to-map spread, cancelled by pairing
            recs.append(rollout("regret", 10, m, t, base, ce=0.6))
            recs.append(rollout("entropy", 10, m, t, base - gap, ce=0.7))
    recs.append(rollout("entropy", 10, 0, 5, 99.0))  # no regret partner: must be ignored
    return recs


def test_paired_difference_sign_and_ci():
    d = S.paired(paired_records(), "voronoi", "entropy", "regret")[10.0]
    assert d.mean == pytest.approx(-0.15)
    assert d.se == pytest.approx(0.05 / math.sqrt(3))
    assert d.ci95 == pytest.approx(4.302653 * 0.05 / math.sqrt(3), abs=1e-5)  # 0.1242 < 0.15
    assert d.n == 6 and d.excludes_zero is True
    flipped = S.paired(paired_records(), "voronoi", "regret", "entropy")[10.0]
    assert flipped.mean == pytest.approx(+0.15)
    ce = S.paired(paired_records(), "voronoi", "entropy", "regret", "cross_entropy")[10.0]
    assert ce.mean == pytest.approx(0.1)
    assert "entropy lower (worse) than regret" in S.verdict(d, "entropy", "regret")


def test_versus_lawnmower_pairs_by_map():
    recs = [
        rollout("regret", 1, 0, 0, 0.5),
        rollout("regret", 1, 0, 1, 0.7),
        rollout("regret", 1, 1, 0, 0.4),
        lawn(0, 0, 0.2),
        lawn(0, 1, 0.4),
        lawn(1, 0, 0.3),
        lawn(1, 1, 0.3),
    ]
    e = S.versus_lawnmower(recs, "voronoi", "regret", 1)
    assert e.mean == pytest.approx(((0.6 - 0.3) + (0.4 - 0.3)) / 2)
    assert e.n_maps == 2
    assert S.lawnmower(recs, "voronoi").mean == pytest.approx(0.3)


def test_verdict_wording():
    inc = S.Estimate(0.012, 0.01, 0.020, 5, 50)
    assert "includes 0: no ordering can be read" in S.verdict(inc, "regret", "entropy")
    one = S.Estimate(0.3, math.nan, math.nan, 1, 3)
    assert "one map only" in S.verdict(one, "regret", "entropy")
    same = S.Estimate(0.0, 0.0, 0.0, 4, 8)
    assert "identical" in S.verdict(same, "regret", "entropy")
    assert "higher (better)" in S.verdict(S.Estimate(0.1, 0.01, 0.02, 5, 5), "regret", "lawnmower")


# ---------------------------------------------------------------- summary


def test_summary_table_and_sentences_are_computed():
    recs = paired_records() + [lawn(m, k, 0.3) for m in range(3) for k in range(2)]
    md = S.summary_markdown(recs, {"n_maps": 3, "n_trials": 2, "seed": 4}, ["voronoi"], P.SELECTOR_ORDER)
    half = 4.302653 * 0.05 / math.sqrt(3)
    assert f"-0.1500 ± {half:.4f}" in md  # entropy − regret in the table
    assert f"regret − entropy at period 10: +0.1500 ± {half:.4f}" in md
    assert "95% CI excludes 0: regret higher (better) than entropy" in md
    assert "lawnmower" in md and "seed: 4" in md and "per-map means" in md
    rows = list(csv.DictReader(io.StringIO(S.summary_csv(S.summary_rows(recs, ["voronoi"], P.SELECTOR_ORDER)))))
    ent = [r for r in rows if r["selector"] == "entropy"][0]
    assert float(ent["d_reward_vs_ref_mean"]) == pytest.approx(-0.15)
    assert ent["d_reward_ci_excludes_0"] == "yes" and ent["n_maps"] == "3" and ent["n_rollouts"] == "7"
    reg = [r for r in rows if r["selector"] == "regret"][0]
    assert reg["d_reward_vs_ref_mean"] == ""
    assert [r for r in rows if r["selector"] == "lawnmower"][0]["period"] == ""


def test_summary_single_map_and_missing_reference():
    recs = [rollout("regret", 1, 0, 0, 0.5), rollout("entropy", 1, 0, 0, 0.4), lawn(0, 0, 0.2)]
    md = S.summary_markdown(recs, {}, ["voronoi", "image"], P.SELECTOR_ORDER)
    assert "no CI" in md and "one map only" in md and "No records for this experiment" in md
    md2 = S.summary_markdown([rollout("entropy", 1, 0, 0, 0.4)], {}, ["voronoi"])
    assert "has no rollouts" in md2 and "No lawnmower records" in md2


# ---------------------------------------------------------------- figures


def write_study(tmp_path, n_maps=2, selectors=("random", "entropy", "regret"), examples=True):
    periods = (1, 10, 100)
    protocol = dict(
        experiments=["voronoi"],
        n_maps=n_maps,
        n_trials=2,
        periods=list(periods),
        selectors=list(selectors),
        n_steps=20,
        n_topics=3,
        map_size=12,
        seed=3,
    )
    (tmp_path / "study.json").write_text(json.dumps(protocol))
    rng = np.random.default_rng(0)
    recs = []
    for m in range(n_maps):
        for t in range(2):
            for p in periods:
                for s in selectors:
                    recs.append(rollout(s, p, m, t, float(rng.uniform(0.2, 0.6)), float(rng.uniform(0.4, 0.8))))
        recs += [lawn(m, k, float(rng.uniform(0.2, 0.4))) for k in range(8)]
    lines = "".join(json.dumps(r) + "\n" for r in recs) + '{"kind": "roll'  # torn last line
    (tmp_path / "results.jsonl").write_text(lines)
    if examples:
        z = rng.dirichlet(np.ones(3), size=(12, 12))
        arrays = {"period": np.array(10.0), "voronoi/topic_z": z, "voronoi/interest": z[..., 0] > 0.4}
        for s in selectors:
            path = np.stack([np.arange(20) % 12, np.full(20, 6)], axis=1)
            arrays[f"voronoi/{s}/path"] = path
            arrays[f"voronoi/{s}/reward_map"] = rng.uniform(0, 1, (12, 12))
            arrays[f"voronoi/{s}/reward_rate"] = np.array(0.25)
        np.savez_compressed(tmp_path / "examples.npz", **arrays)
    return recs, protocol


def test_plot_study_writes_every_file(tmp_path):
    write_study(tmp_path)
    written = plot_study(tmp_path)
    names = sorted(p.name for p in written)
    assert names == sorted(
        [
            "voronoi_reward_cross_entropy.png",
            "voronoi_paired_vs_regret.png",
            "voronoi_trajectories.png",
            "voronoi_maps.png",
            "summary.md",
            "summary.csv",
            "claims.md",
            "claims.json",
        ]
    )
    for p in written:
        assert p.exists() and p.stat().st_size > 0
    assert all(p.parent == tmp_path / "figures" for p in written if p.suffix == ".png")
    assert (tmp_path / "figures" / "voronoi_maps.png").read_bytes()[:4] == b"\x89PNG"
    assert "2 maps × 2 trials" in P.protocol_text(json.loads((tmp_path / "study.json").read_text()), "voronoi")


def test_plot_study_single_map_missing_selector_no_examples(tmp_path):
    write_study(tmp_path, n_maps=1, selectors=("entropy",), examples=False)
    names = sorted(p.name for p in plot_study(tmp_path))
    assert names == sorted(
        [
            "voronoi_reward_cross_entropy.png",
            "voronoi_paired_vs_regret.png",
            "summary.md",
            "summary.csv",
            "claims.md",
            "claims.json",
        ]
    )
    assert "no CI" in (tmp_path / "summary.md").read_text()


def test_selector_colours_consistent_across_figures(tmp_path):
    recs, protocol = write_study(tmp_path, examples=False)
    fig = P.fig_reward_and_cross_entropy(recs, "voronoi", protocol)
    by_label = {ln.get_label(): ln.get_color() for ln in fig.axes[0].get_lines()}
    assert by_label["regret"] == P.SELECTOR_COLORS["regret"]
    assert by_label["entropy"] == P.SELECTOR_COLORS["entropy"]
    assert by_label["lawnmower"] == P.SELECTOR_COLORS["lawnmower"]
    fig2 = P.fig_paired_differences(recs, "voronoi", protocol)
    labels = fig2.axes[0].get_legend_handles_labels()[1]
    assert labels == ["random − regret", "entropy − regret"]
    matplotlib.pyplot.close("all")


def test_topic_image_brightness_tracks_concentration():
    z = np.zeros((1, 2, 4))
    z[0, 0] = [1, 0, 0, 0]  # pure topic 0: full brightness
    z[0, 1] = [0.25] * 4  # uniform mix: dimmest
    rgb, colours = P.topic_image(z)
    assert np.allclose(rgb[0, 0], colours[0])
    assert np.allclose(rgb[0, 1], 0.25 * np.asarray(colours[0]))


def test_link_mode_figures_name_their_presets():
    from corobot.sim.study.plots import protocol_text

    records = [
        dict(
            kind="rollout",
            experiment="voronoi+link",
            map=0,
            trial=0,
            selector="regret",
            period=p,
            preset=name,
            reward_rate=0.5,
            cross_entropy=0.7,
        )
        for p, name in ((8.0, "whoi-psk5"), (96.0, "whoi-fsk0"))
    ]
    text = protocol_text(
        {"n_maps": 1, "n_trials": 1, "n_steps": 300, "periods": [1], "seed": 0}, "voronoi+link", records
    )
    assert "link presets whoi-psk5 (8), whoi-fsk0 (96)" in text and "periods" not in text


# ---------------------------------------------------------------- observation modes


def mode_records(modes=("oracle", "learned", "learned+prior")):
    """Per (map, trial): oracle reward = base, learned = base/2, learned+prior = 3 base/4; lawnmower 0.1 + map."""
    scale = {"oracle": 1.0, "learned": 0.5, "learned+prior": 0.75}
    recs = []
    for m in range(3):
        for t in range(2):
            for p in (1, 10):
                for s in ("entropy", "regret"):
                    base = 0.4 + 0.1 * m + 0.02 * t + (0.05 if s == "regret" else 0.0)
                    for mode in modes:
                        r = rollout(s, p, m, t, base * scale[mode])
                        if mode == "oracle" and m == 0:
                            pass  # an old-style record: no observation field reads as oracle
                        else:
                            r["observation"] = mode
                        if mode != "oracle":
                            r.update(ami_visited=0.2 + 0.1 * m, ami_map=0.1 * m)
                        recs.append(r)
        recs += [lawn(m, k, 0.1 + 0.1 * m) for k in range(8)]
    return recs


def test_observation_rows_compare_modes_without_pooling_them():
    from corobot.sim.study import observation_summary as O

    recs = mode_records()
    assert O.modes_in(recs) == ["oracle", "learned", "learned+prior"]
    rows = {(r["selector"], r["period"], r["observation"]): r for r in O.comparison_rows(recs, "voronoi")}
    assert len(rows) == 2 * 2 * 3
    # regret at period 10, per-map means over trials: base_m = 0.46 + 0.1 m
    base = np.array([0.46, 0.56, 0.66])
    lawn_m = np.array([0.1, 0.2, 0.3])
    for mode, k in (("learned", 0.5), ("learned+prior", 0.75)):
        r = rows[("regret", 10.0, mode)]
        assert r["reward_rate_mean"] == pytest.approx(k * base.mean())
        assert r["reward_ratio_vs_oracle"] == pytest.approx(k)
        assert r["reward_ratio_vs_oracle_ci95"] == pytest.approx(0.0, abs=1e-12)  # k x oracle on every map
        d = (k - 1) * base
        assert r["d_reward_vs_oracle_mean"] == pytest.approx(d.mean())
        assert r["d_reward_vs_oracle_ci95"] == pytest.approx(4.302653 * d.std(ddof=1) / math.sqrt(3), rel=1e-5)
        dl = k * base - lawn_m
        assert r["d_reward_vs_lawnmower_mean"] == pytest.approx(dl.mean())
        assert r["d_reward_vs_lawnmower_ci95"] == pytest.approx(4.302653 * dl.std(ddof=1) / math.sqrt(3), rel=1e-5)
        assert r["ami_visited_mean"] == pytest.approx(0.3) and r["ami_map_mean"] == pytest.approx(0.1)
    o = rows[("regret", 10.0, "oracle")]
    assert o["reward_rate_mean"] == pytest.approx(base.mean()) and o["n_rollouts"] == 6
    assert math.isnan(o["reward_ratio_vs_oracle"]) and math.isnan(o["ami_map_mean"])


def test_multi_mode_study_writes_per_mode_figures_and_the_comparison(tmp_path):
    protocol = dict(
        experiments=["voronoi"],
        n_maps=3,
        n_trials=2,
        periods=[1, 10],
        selectors=["entropy", "regret"],
        n_steps=20,
        seed=3,
        observations=["oracle", "learned", "learned+prior"],
        camera="underwater",
    )
    (tmp_path / "study.json").write_text(json.dumps(protocol))
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in mode_records()))
    names = sorted(p.name for p in plot_study(tmp_path))
    assert names == sorted(
        ["voronoi_observation.png", "summary.md", "summary.csv", "claims.md", "claims.json"]
        + [
            f"voronoi{m}_{f}.png"
            for m in ("", "_learned", "_learned+prior")
            for f in ("reward_cross_entropy", "paired_vs_regret")
        ]
    )
    md = (tmp_path / "summary.md").read_text()
    assert "| regret | 10 | learned | 3 | " in md and "| 0.500 ± 0.000 |" in md and "camera: underwater" in md
    rows = list(csv.DictReader(io.StringIO((tmp_path / "summary.csv").read_text())))
    assert {r["observation"] for r in rows} == {"oracle", "learned", "learned+prior", ""}


def test_observation_figure_has_a_panel_per_selector_and_a_line_per_mode():
    from corobot.sim.study import observation_plots as OP

    recs = mode_records()
    protocol = dict(n_maps=3, n_trials=2, n_steps=20, periods=[1, 10], seed=3, camera="photo")
    fig = OP.fig_observation(recs, "voronoi", protocol)
    assert len(fig.axes) == 4  # 2 selectors x (reward, AMI)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    assert labels == ["lawnmower", "oracle", "learned", "learned+prior"]
    colours = {
        lb: matplotlib.colors.to_hex(h[0].get_color() if isinstance(h, tuple) else h.get_color())
        for h, lb in zip(handles, labels)
    }
    assert colours["oracle"] == OP.MODE_STYLE["oracle"]["color"].lower()
    assert colours["learned"] == OP.MODE_STYLE["learned"]["color"].lower()
    text = " ".join(t.get_text() for t in fig.texts)
    assert "observation oracle, learned, learned+prior" in text and "camera photo" in text and "95% CI" in text
    matplotlib.pyplot.close("all")


# ---------------------------------------------------------------- world-regime caption


def _all_text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(matplotlib.text.Text))


def test_every_figure_carries_the_world_regime(tmp_path):
    from corobot.sim.study.observation_plots import fig_observation

    recs, protocol = write_study(tmp_path)
    protocol = dict(protocol, interest="khot:2", n_regions=10, smoothing_cells=1.5)
    caption = "world regime: 2 interesting topics (p_k = 1, others 0); 10 Voronoi regions, mixing 1.5 cells, 3 topics"
    with np.load(tmp_path / "examples.npz") as npz:
        examples = {k: npz[k] for k in npz.files}
    learned = [dict(r, observation="learned", ami_map=0.5, ami_visited=0.4) for r in recs if r["kind"] == "rollout"]
    figs = [
        P.fig_reward_and_cross_entropy(recs, "voronoi", protocol),
        P.fig_paired_differences(recs, "voronoi", protocol),
        P.fig_trajectories(examples, "voronoi", protocol),
        P.fig_maps(examples, "voronoi", protocol),
        fig_observation(recs + learned, "voronoi", protocol),
    ]
    for fig in figs:
        assert caption in _all_text(fig)
    # a study.json from before regimes existed is captioned with the default regime
    assert "world regime: interest p_k ~ U(0,1); 30 Voronoi regions" in _all_text(P.fig_maps(examples, "voronoi", {}))
    matplotlib.pyplot.close("all")
