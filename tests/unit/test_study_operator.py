"""The study's operator (sim/study/operator.py): ``--operator image`` labels from the thumbnail the vehicle
would send, through the station's image judge; the default oracle's records are those of before, bit for bit."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.imagelayers import decode_image
from corobot.sim.study.experiment import StudyConfig, run_study
from corobot.sim.study.link_channel import LinkChannel
from corobot.sim.study.operator import ImageJudgeOperator, make_image_operator
from corobot.sim.study.rollout import MissionConfig, run_mission, run_missions
from corobot.sim.world.camera import Camera
from corobot.sim.world.maps import TopicMap, make_world, voronoi_topic_map
from corobot.vehicle.executive import ExecutiveConfig, QueryRequest
from corobot.vehicle.thumbnail import fit_best_thumbnail

GOLDEN = Path(__file__).parents[1] / "data" / "study_oracle_records.json"
# the study GOLDEN was written with, by the code before the operator mode existed (commit 80df2d2)
GOLDEN_CONFIG = StudyConfig(
    experiments=("voronoi",),
    n_maps=1,
    n_trials=2,
    periods=(1, 8),
    selectors=("random", "regret"),
    n_steps=25,
    map_size=20,
    n_topics=4,
    seed=5,
    link_presets=("whoi-psk5",),
)


class Planted:
    """A judge that says ``verdict`` to every picture and keeps what it was shown."""

    def __init__(self, verdict: bool) -> None:
        self.verdict, self.seen = verdict, []

    def judge(self, rgb):
        self.seen.append(np.asarray(rgb))
        return self.verdict


class Bright:
    """A judge whose verdict depends on the picture: brighter than ``level`` on average."""

    def __init__(self, level: float) -> None:
        self.level = level

    def judge(self, rgb):
        return float(np.asarray(rgb).mean()) > self.level


@pytest.fixture(scope="module")
def world():
    topic_map = voronoi_topic_map(11, size=(16, 16), n_topics=3, n_regions=6)
    return topic_map, make_world(topic_map, seed=11)


def _camera(topic_map, px=32):
    return Camera(TopicMap(topic_map.z), seed=4, tile_px=px)


def test_a_planted_judge_that_always_says_interesting_changes_the_labels(world):
    topic_map, w = world
    nothing = np.zeros_like(w.interest)  # the truth: nothing is interesting, so the oracle always says no
    config = MissionConfig(
        n_steps=30, labelling_period_steps=1.0, operator="image", executive=ExecutiveConfig(selector="uniform")
    )
    yes = ImageJudgeOperator(Planted(True), _camera(topic_map), thumbnail_bytes=300)
    judged = run_mission(topic_map.z, nothing, config, trial_seed=2, operator=yes)
    oracle = run_mission(topic_map.z, nothing, dataclasses.replace(config, operator="oracle"), trial_seed=2)
    assert judged.n_labels == oracle.n_labels > 20
    assert oracle.n_labels_true == oracle.n_labels  # the oracle is always right
    assert judged.n_labels_true == 0  # every label said "interesting" where nothing is
    assert judged.n_labels_false_yes == judged.n_labels and oracle.n_labels_false_yes == 0
    assert judged.reward_map.mean() > oracle.reward_map.mean() + 0.3  # the reward model learnt from them
    assert len(yes.judge.seen) >= judged.n_labels - 1  # one verdict per distinct thumbnail asked for


def test_the_judge_sees_the_thumbnail_the_vehicle_would_send(world):
    topic_map, _ = world
    camera = _camera(topic_map, px=128)
    judge = Planted(False)
    op = ImageJudgeOperator(judge, camera, thumbnail_bytes=300)
    assert op.label((3, 5)) is False
    sent = fit_best_thumbnail(camera.render(3, 5), max_bytes=300)
    assert op.thumbnail((3, 5)) == sent.data and len(sent.data) <= 300
    np.testing.assert_array_equal(judge.seen[0], decode_image(sent.data))
    assert judge.seen[0].shape[0] < 128  # a thumbnail, not the full image: what the link let through
    assert op.judge_bytes(b"not an image") is False and op.undecodable == 1  # a bad picture is no crash


def test_the_link_channel_carries_the_thumbnail_and_the_judges_verdict(world):
    topic_map, w = world
    op = ImageJudgeOperator(Planted(True), _camera(topic_map, px=128), thumbnail_bytes=300)
    channel = LinkChannel("lan", interest=np.zeros_like(w.interest), camera=_camera(topic_map), operator=op, seed=1)
    channel.send(
        QueryRequest(
            image_id=7, stamp_s=0.0, cell=(2, 3), z=topic_map.z[2, 3], selector="uniform", utility=0.0, n_candidates=1
        ),
        0.0,
    )
    labels = []
    for step in range(1, 50):
        labels += channel.poll(step)[0]
    assert [(lab.image_id, lab.interesting) for lab in labels] == [(7, True)]
    np.testing.assert_array_equal(op.judge.seen[0], decode_image(op.thumbnail((2, 3))))


def test_the_oracles_link_requests_keep_the_legacy_jpeg(world):
    """The paper reproduction's link timing depends on the request's size: the oracle's stays the legacy JPEG."""
    from corobot.shared.codec import encode
    from corobot.vehicle.node import label_request_message
    from corobot.vehicle.thumbnail import encode_thumbnail

    topic_map, w = world
    camera = _camera(topic_map)
    channel = LinkChannel("lan", interest=w.interest, camera=camera, seed=1)
    request = QueryRequest(
        image_id=7, stamp_s=0.0, cell=(2, 3), z=topic_map.z[2, 3], selector="uniform", utility=0.0, n_candidates=1
    )
    channel.send(request, 0.0)
    legacy = label_request_message(
        request, encode_thumbnail(camera.render(2, 3), max_bytes=300), mission_id="sim", cell_size_m=1.0, stamp_s=0.0
    )
    assert channel.bytes_up == len(encode(legacy))


def test_sharing_the_prefix_keeps_the_image_operators_rollouts_equal_to_separate_ones(world):
    topic_map, w = world
    base = MissionConfig(n_steps=40, labelling_period_steps=3.0, operator="image")
    configs = {s: dataclasses.replace(base, executive=ExecutiveConfig(selector=s)) for s in ("random", "regret")}
    op = ImageJudgeOperator(Bright(90.0), _camera(topic_map), thumbnail_bytes=200)
    shared = run_missions(topic_map.z, w.interest, configs, trial_seed=3, operator=op)
    alone = run_missions(topic_map.z, w.interest, configs, trial_seed=3, operator=op, share_prefix=False)
    for s in configs:
        assert shared[s].reward_rate == alone[s].reward_rate and shared[s].n_labels_true == alone[s].n_labels_true
        np.testing.assert_array_equal(shared[s].path, alone[s].path)


def test_image_mode_without_an_operator_object_is_refused(world):
    topic_map, w = world
    with pytest.raises(ValueError, match="operator="):
        run_mission(topic_map.z, w.interest, MissionConfig(n_steps=5, operator="image"), trial_seed=1)
    with pytest.raises(ConfigError, match="operator"):
        MissionConfig(operator="coin").validate()


def _strip(records):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


def test_the_default_studys_records_are_bit_for_bit_those_of_before(tmp_path):
    """GOLDEN holds the records the code wrote before the operator mode (period and link mode, the legacy
    JPEG thumbnails); the oracle study must write the very same values and fields (JSON floats round-trip)."""
    records = run_study(GOLDEN_CONFIG, tmp_path, workers=1, progress=False)
    assert _strip(records) == json.loads(GOLDEN.read_text())
    assert json.loads((tmp_path / "study.json").read_text())["operator"] == "oracle"


def test_an_image_operator_study_records_its_operator_and_label_truth(tmp_path):
    config = dataclasses.replace(
        GOLDEN_CONFIG, n_trials=1, link_presets=(), operator="image", operator_px=48, camera="underwater"
    )
    records = run_study(config, tmp_path, workers=1, progress=False)
    rollouts = [r for r in records if r["kind"] == "rollout"]
    assert rollouts and all(
        r["operator"] == "image"
        and 0 <= r["n_labels_true"] <= r["n_labels"]
        and 0 <= r["n_labels_false_yes"] <= r["n_labels"] - r["n_labels_true"]
        for r in rollouts
    )
    assert json.loads((tmp_path / "study.json").read_text())["operator"] == "image"
    with pytest.raises(ConfigError, match="operator"):  # resuming under the oracle is another protocol
        run_study(dataclasses.replace(config, operator="oracle"), tmp_path, workers=1, progress=False)


def test_the_real_judge_mostly_agrees_with_the_truth_on_pure_cells():
    """make_image_operator wires the rehearsal's judge: fitted on the camera's texture examples, it labels
    pure cells of an interesting and a plain topic from 300 B thumbnails as the profile says."""
    z = np.zeros((2, 8, 2))
    z[0, :, 0] = z[1, :, 1] = 1.0
    op = make_image_operator(z, [1.0, 0.0], camera_seed=9, tile_px=64, thumbnail_bytes=300)
    verdicts = np.array([[op.label((k, j)) for j in range(8)] for k in range(2)])
    assert verdicts[0].mean() >= 0.75 and verdicts[1].mean() <= 0.25


def test_operator_flags_set_the_study_and_bad_ones_name_the_field():
    from corobot.sim.autopilot.server import SimServerConfig
    from corobot.sim.study.experiment_cli import add_arguments, study_config

    assert StudyConfig().operator_px == SimServerConfig().camera_px  # the rehearsal camera's resolution
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = study_config(parser.parse_args(["--operator", "image", "--operator-px", "64"]))
    assert (config.operator, config.operator_px) == ("image", 64)
    assert study_config(parser.parse_args([])).operator == "oracle"
    with pytest.raises(ConfigError, match="operator_px"):
        study_config(parser.parse_args(["--operator", "image", "--operator-px", "999"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--operator", "coin"])
