"""The image judge (topside/judge.py) and ``--operator image``: labels from the received picture alone."""

from __future__ import annotations

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.messages import LabelRequest, Refinement
from corobot.sim.world.camera import PRESETS, Camera
from corobot.sim.world.examples import texture_examples
from corobot.sim.world.maps import TopicMap
from corobot.topside.judge import TextureJudge
from corobot.topside.operators import ImageOperator, OperatorSpec, build_operator, parse_operator_kinds
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement

D, PX, SEED = 4, 64, 3
PROFILE = np.array([1.0, 0.0, 1.0, 0.0])  # topics 0 and 2 interesting


@pytest.fixture(scope="module")
def examples():
    return texture_examples(D, camera_seed=SEED, camera_config=PRESETS["photo"], tile_px=PX, n_per_topic=8, seed=1)


@pytest.fixture(scope="module")
def judge(examples):
    return TextureJudge(*examples, PROFILE)


@pytest.fixture(scope="module")
def world_camera():
    """A 'world' of pure cells the examples never saw (other cells, other headings): topic k in row k."""
    z = np.zeros((D, 6, D))
    for k in range(D):
        z[k, :, k] = 1.0
    return Camera(TopicMap(z), seed=SEED, tile_px=PX, config=PRESETS["photo"])


def request(image_id, data):
    return LabelRequest(
        mission_id="t",
        image_id=image_id,
        stamp_s=0.0,
        north_m=0.0,
        east_m=0.0,
        cell_ix=0,
        cell_iy=0,
        jpeg=data,
        selector="regret",
    )


def test_the_judge_tells_the_textures_apart_at_full_resolution(judge, world_camera):
    right = 0
    for k in range(D):
        for iy in range(6):
            shares = judge.topic_shares(world_camera.render(k, iy, heading_rad=0.7 * iy + 0.3))
            right += int(np.argmax(shares) == k)
    assert right >= 0.8 * D * 6, right


def test_the_operator_labels_from_the_thumbnail_it_receives(judge, world_camera):
    op = ImageOperator(judge)
    truth = {}
    for k in range(D):
        img = world_camera.render(k, 2, heading_rad=1.1)
        op.ask(request(k, fit_best_thumbnail(img, max_bytes=1500).data), now=0.0)
        truth[k] = bool(PROFILE[k])
    answers = dict(op.poll(0.0))
    assert set(answers) == set(truth)
    assert sum(answers[k] == truth[k] for k in truth) >= D - 1, (answers, truth)
    assert op.poll(1.0) == []  # each answered once


def test_an_unsure_operator_asks_for_more_detail_and_answers_from_the_refined_picture(judge, world_camera):
    op = ImageOperator(judge, refine_margin=1.0, refine_wait_s=50.0)  # always unsure: always asks
    img = world_camera.render(0, 4, heading_rad=2.0)
    base = fit_best_thumbnail(img, max_bytes=300)
    op.ask(request(9, base.data), now=0.0)
    assert op.detail_wanted() == [9] and op.detail_wanted() == []
    assert op.poll(1.0) == []  # waits for the layer
    layer = fit_refinement(img, [base.data], max_bytes=1000)
    op.observe(
        Refinement(
            mission_id="t",
            image_id=9,
            layer=1,
            stamp_s=2.0,
            width_px=layer.width_px,
            height_px=layer.height_px,
            layer_data=layer.data,
        ),
        2.0,
    )
    [(iid, verdict)] = op.poll(2.0)
    assert iid == 9 and isinstance(verdict, bool)


def test_an_unsure_operator_that_gets_no_layer_answers_after_its_wait(judge, world_camera):
    op = ImageOperator(judge, refine_margin=1.0, refine_wait_s=50.0)
    op.ask(request(3, fit_best_thumbnail(world_camera.render(1, 1), max_bytes=300).data), now=0.0)
    assert op.poll(49.0) == [] and len(op.poll(50.0)) == 1


def test_a_picture_it_cannot_decode_is_answered_not_raised(judge):
    op = ImageOperator(judge)
    op.ask(request(1, b"\xff\xd8\xff\xd9"), now=0.0)
    assert op.poll(0.0) == [(1, False)] and op.undecodable == 1


def test_built_from_an_examples_file_and_never_combined(tmp_path, examples):
    path = tmp_path / "examples.npz"
    np.savez(path, images=examples[0], topics=examples[1], profile=PROFILE)
    op = build_operator(OperatorSpec(kinds=("image",), examples=str(path)))
    assert isinstance(op, ImageOperator) and op.name == "image-judge"
    with pytest.raises(ConfigError) as info:
        build_operator(OperatorSpec(kinds=("image",)))
    assert info.value.field == "examples"
    with pytest.raises(ConfigError) as info:
        build_operator(OperatorSpec(kinds=("image",), examples=str(tmp_path / "missing.npz")))
    assert info.value.field == "examples"
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not an examples"):
        build_operator(OperatorSpec(kinds=("image",), examples=str(tmp_path / "bad.npz")))
    with pytest.raises(ConfigError):
        parse_operator_kinds("image+slow")
