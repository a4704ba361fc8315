"""Where the learned vehicle loses to the ``seen`` mode, map by map: merged topics, and what its topic
mixtures can tell apart.

``seen`` has the true topics at the visited cells and the learned vehicle's spatial model, planner and
selectors, so on the same world and trial seed learned/seen is what seeing through the camera costs
(issue 16). This benchmark runs both, trial 0 of each map, calibrated regime, underwater camera, the
vehicle's reward settings (``--paper-reward``: the paper's), as ``corobot experiment`` runs a rollout,
and prints per map:

* reward (interesting cells per step) in each mode, and learned/seen;
* the step of the first "yes" label in each mode (the reward model knows nothing of what is
  interesting before it);
* *merged*, twice: for the learned rollout's own perception, and for the same perception fed the
  images of the ``seen`` rollout's path (a path perception did not steer). Of the images on pure cells
  (true dominant topic above 0.8) whose learned topic is the one the interesting texture's pure cells
  mostly get, the share that show another true topic: 0 when perception gives the interesting texture
  a topic of its own, NaN when the path crossed it on fewer than 3 pure cells. The summary groups the
  maps by each. Either grouping leans on an outcome (a path that missed the texture did badly), so it
  shows where the loss sits, not what causes it;
* the vehicle's own reward map, scored against the truth at the visited cells (ROC AUC), and two
  supervised yardsticks on the images of the seen rollout's path, 5-fold cross-validated logistic regression
  (scikit-learn) taught the truth: from the learned mixtures z, and from the images' word histograms
  (what the mixtures summarise). The first tells how much of the reward model's loss is learning
  from a few labels; the second how much the topics lose of what the words hold.

    python benchmarks/learned_loss.py [--seed 5] [--maps 0-15] [--selector uniform] [--period 5]
        [--paper-reward] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from explore_weight import map_range  # noqa: E402  (benchmarks/, this script's folder)
from study_worlds import vehicle_reward, voronoi_study  # noqa: E402

from corobot.shared.cli_support import positive_int  # noqa: E402
from corobot.shared.errors import ConfigError  # noqa: E402
from corobot.sim.study.experiment import (  # noqa: E402
    StudyConfig,
    build_world,
    mission_config,
    trial_seed,
    unit_camera,
)
from corobot.sim.study.rollout import MissionRun, observation_model  # noqa: E402

MODES = ("seen", "learned")
PURE_ABOVE = 0.8  # a cell whose true dominant topic is above this share is "pure"
MERGED_FROM = 0.3  # a map is "merged" when at least this share of the interesting topic's learned topic is other


def _auc(y: np.ndarray, score: np.ndarray) -> float:
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(y, score)) if 0 < y.sum() < len(y) else float("nan")


def _cv_auc(x: np.ndarray, y: np.ndarray) -> float:
    """Out-of-fold ROC AUC of a logistic regression taught the truth (5 stratified folds, seeded)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import StratifiedKFold, cross_val_predict

    if min(y.sum(), len(y) - y.sum()) < 5:
        return float("nan")
    folds = StratifiedKFold(5, shuffle=True, random_state=0)
    p = cross_val_predict(LogisticRegression(max_iter=5000), x, y, cv=folds, method="predict_proba")[:, 1]
    return _auc(y, p)


def _run(config: StudyConfig, m: int, observation: str, topic_map, world, tiles):
    """One rollout as the study runs it, and the (cell, heading) of every image it took."""
    seed = trial_seed(config, "voronoi", m, 0)
    run = MissionRun(
        topic_map.z,
        world.interest,
        mission_config(config, config.selectors[0], config.periods[0], None, observation),
        trial_seed=seed,
        camera=tiles() if observation == "learned" else None,
    )
    views = []
    while not run.done:
        views.append((run.next_cell(), run.vehicle.state().heading_rad))
        run.end_step(*run.begin_step())
    return run, views


def _perception_along(config: StudyConfig, m: int, topic_map, tiles, views):
    """The learned vehicle's perception, fed the images of a path it did not choose (the seen rollout's)."""
    mission = mission_config(config, config.selectors[0], config.periods[0], None, "learned")
    model = observation_model(mission, topic_map.z, seed=trial_seed(config, "voronoi", m, 0))
    camera, speed = tiles(), mission.camera_speed_mps
    for cell, heading in views:  # posed as MissionRun poses them (a still camera: heading 0)
        pose = {} if speed is None else {"heading_rad": heading, "speed_mps": speed}
        model.observe(cell, camera.render(*cell, **pose))
    return model.perception


def _visited_auc(run, interest: np.ndarray) -> float:
    ny = interest.shape[1]
    flat = np.unique(run.path[:, 0] * ny + run.path[:, 1])
    return _auc(interest.reshape(-1)[flat].astype(int), run.executive.reward_map[flat])


def _first_yes(run) -> float:
    yes = [image_id for image_id, y in run.executive.labels.items() if y]  # image id = the step it was taken
    return float(min(yes)) if yes else float("nan")


def _merged_share(perception, topic_map, world) -> float:
    """Of ``perception``'s images on pure cells whose learned topic is the one the interesting texture's pure
    cells mostly get, the share showing another true topic; NaN if it saw that texture on < 3 pure cells."""
    cells = list(perception._cells)
    learned_topic = perception.topics.z_many(list(perception._keys)).argmax(1)
    truth = topic_map.z
    true_topic = np.array([truth[c].argmax() for c in cells])
    pure = np.array([truth[c].max() > PURE_ABOVE for c in cells])
    mine = pure & (true_topic == int(np.argmax(world.profile)))
    if mine.sum() < 3:
        return float("nan")
    shared = pure & (learned_topic == np.bincount(learned_topic[mine]).argmax())
    return float((shared & ~mine).sum() / shared.sum())


def map_row(job: tuple) -> dict:
    """One map's figures (see the module docstring)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # as a study worker runs
    config, m = job  # the study of one selector and one period
    topic_map, world = build_world(config, "voronoi", m)
    tiles = unit_camera(config, topic_map, trial_seed(config, "voronoi", m, 0), "voronoi")
    runs, views = {}, {}
    for obs in MODES:
        runs[obs], views[obs] = _run(config, m, obs, topic_map, world, tiles)
    # the same perception along the seen rollout's path, which perception did not steer: a grouping of the
    # maps that does not depend on how the learned rollout fared, and the supervised yardsticks' images
    along_seen = _perception_along(config, m, topic_map, tiles, views["seen"])
    topics = along_seen.topics
    keys = list(along_seen._keys)
    y = np.array([world.interest[c] for c in along_seen._cells], dtype=int)
    vocab = int(topics.vocab.sum())
    hist = np.array([np.bincount(w[w >= 0], minlength=vocab) for w in (topics._words[k] for k in keys)], dtype=float)
    hist /= hist.sum(1, keepdims=True)
    return dict(
        map=m,
        reward={obs: r.result().reward_rate for obs, r in runs.items()},
        first_yes={obs: _first_yes(r) for obs, r in runs.items()},
        merged={
            "learned": _merged_share(runs["learned"].executive.observation_model.perception, topic_map, world),
            "seen": _merged_share(along_seen, topic_map, world),
        },
        vehicle_auc={obs: _visited_auc(r, world.interest) for obs, r in runs.items()},
        z_auc=_cv_auc(topics.z_many(keys), y),
        words_auc=_cv_auc(hist, y),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=5, help="study seed (5: the worlds settings are chosen on)")
    p.add_argument("--maps", type=map_range, default=map_range("0-15"), help="map indices, e.g. 0-15 (trial 0)")
    p.add_argument("--selector", default="uniform", help="query selector (random, uniform, entropy, infogain, regret)")
    p.add_argument("--period", type=float, default=5.0, help="labelling period in steps")
    p.add_argument(
        "--paper-reward",
        action="store_true",
        help="the paper's reward rules (one-class constant, C = 1) instead of the vehicle's "
        f"({vehicle_reward()['reward_one_class']} one-class rule, C = {vehicle_reward()['reward_C']:g} when learned)",
    )
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes (a map each)")
    a = p.parse_args(argv)
    reward = {} if a.paper_reward else vehicle_reward()
    flags = argparse.Namespace(periods=(a.period,), seed=a.seed, selectors=(a.selector,), observation=MODES)
    try:  # a bad selector or period is a ConfigError naming it, before any work
        config = voronoi_study(flags, max(a.maps) + 1, **reward)
    except ConfigError as e:
        p.error(str(e))
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(map_row, [(config, m) for m in a.maps]))
    rules = "the paper's" if a.paper_reward else "the vehicle's"
    print(
        f"seed {a.seed}, maps {a.maps[0]}-{a.maps[-1]} ({len(a.maps)}), trial 0, {a.selector} every {a.period:g} "
        f"steps, calibrated regime, underwater camera, {rules} reward rules"
    )
    print(
        "| map | seen | learned | learned/seen | first yes: seen | learned | merged: learned path | seen path | "
        "reward map AUC: seen | learned | supervised AUC: z | words |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        s, v = r["reward"]["seen"], r["reward"]["learned"]
        print(
            f"| {r['map']} | {s:.3f} | {v:.3f} | {v / s if s else float('nan'):.2f} | {r['first_yes']['seen']:.0f} | "
            f"{r['first_yes']['learned']:.0f} | {r['merged']['learned']:.2f} | {r['merged']['seen']:.2f} | "
            f"{r['vehicle_auc']['seen']:.3f} | {r['vehicle_auc']['learned']:.3f} | {r['z_auc']:.3f} | "
            f"{r['words_auc']:.3f} |"
        )
    seen = np.array([r["reward"]["seen"] for r in rows])
    learned = np.array([r["reward"]["learned"] for r in rows])
    for path in ("learned", "seen"):
        share = np.array([r["merged"][path] for r in rows])
        unseen = np.isnan(share)  # that path crossed the interesting texture on fewer than 3 pure cells
        merged = ~unseen & (np.nan_to_num(share) >= MERGED_FROM)
        print(f"maps grouped by the perception along the {path} rollout's path:")
        groups = (
            (f"merged (share >= {MERGED_FROM:g})", merged),
            ("its own topic", ~unseen & ~merged),
            ("interesting texture on < 3 pure cells of the path", unseen),
        )
        for name, sel in groups:
            if sel.any():
                print(
                    f"  {name}: {sel.sum()} maps, seen {seen[sel].mean():.3f}, learned {learned[sel].mean():.3f}, "
                    f"learned/seen {learned[sel].mean() / seen[sel].mean():.2f}, learned - seen "
                    f"{(learned - seen)[sel].sum() / len(rows):+.3f} cells/step of the all-map mean"
                )
    print(
        f"all {len(rows)} maps: seen {seen.mean():.3f}, learned {learned.mean():.3f}, learned/seen "
        f"{learned.mean() / seen.mean():.2f}"
    )
    for key in ("z_auc", "words_auc"):
        print(f"mean {key}: {np.nanmean([r[key] for r in rows]):.3f}")
    for obs in ("seen", "learned"):
        print(
            f"mean reward map AUC, {obs}: {np.nanmean([r['vehicle_auc'][obs] for r in rows]):.3f}; "
            f"median first yes: {np.nanmedian([r['first_yes'][obs] for r in rows]):.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
