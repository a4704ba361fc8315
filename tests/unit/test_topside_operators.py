"""Operator bots: oracle truth, noise rate, delay distributions, absent periods, composition (FakeClock time)."""

import numpy as np
import pytest

from corobot.shared.clock import FakeClock
from corobot.shared.errors import ConfigError
from corobot.shared.messages import LabelRequest
from corobot.topside.operators import (
    IntermittentOperator,
    NoisyOperator,
    OperatorError,
    OperatorSpec,
    OracleOperator,
    SlowOperator,
    TerminalOperator,
    build_operator,
    delay_sampler,
    load_interest_map,
    parse_operator_kinds,
)
from tests.world_files import write_world_file

JPEG = b"\xff\xd8\xff\xd9"


def req(image_id, ix=0, iy=0):
    return LabelRequest(
        mission_id="t",
        image_id=image_id,
        stamp_s=0.0,
        north_m=0.0,
        east_m=0.0,
        cell_ix=ix,
        cell_iy=iy,
        jpeg=JPEG,
        selector="regret",
    )


@pytest.fixture
def interest():
    rng = np.random.default_rng(3)
    return rng.random((7, 5)) < 0.4


def test_oracle_answers_the_true_cell_immediately(interest):
    op = OracleOperator(interest)
    n = 0
    for ix in range(7):
        for iy in range(5):
            op.ask(req(n, ix, iy), 0.0)
            n += 1
    answers = dict(op.poll(0.0))
    assert len(answers) == 35
    for n, (ix, iy) in enumerate((ix, iy) for ix in range(7) for iy in range(5)):
        assert answers[n] == bool(interest[ix, iy])
    assert op.poll(1.0) == []  # each question answered once


def test_oracle_out_of_map_cell_is_a_clear_error(interest):
    op = OracleOperator(interest, source="w.npz")
    with pytest.raises(OperatorError, match=r"cell \(7, 0\) is outside the 7x5 interest map from w.npz"):
        op.ask(req(1, 7, 0), 0.0)
    with pytest.raises(OperatorError, match="outside"):
        op.ask(req(2, 0, 5), 0.0)


def test_load_interest_map_errors(tmp_path, interest):
    with pytest.raises(ConfigError, match="world: .*need --world"):
        load_interest_map(None)
    with pytest.raises(ConfigError, match="world file not found"):
        load_interest_map(tmp_path / "none.npz")
    np.savez(tmp_path / "nokey.npz", topics=np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="missing key 'topic_z'.*found keys \\['topics'\\]"):
        load_interest_map(tmp_path / "nokey.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable .npz"):
        load_interest_map(tmp_path / "junk.npz")
    write_world_file(tmp_path / "w1.npz", interest, replace=dict(interest=np.zeros(4, dtype=bool)))
    with pytest.raises(ConfigError, match="'interest' must be a bool \\(nx, ny\\) array"):
        load_interest_map(tmp_path / "w1.npz")
    write_world_file(tmp_path / "w2.npz", interest, replace=dict(interest=interest.astype(np.uint8)))
    with pytest.raises(ConfigError, match="'interest' must be a bool"):
        load_interest_map(tmp_path / "w2.npz")
    assert (load_interest_map(write_world_file(tmp_path / "w.npz", interest)) == interest).all()


def test_noisy_flip_rate_matches_epsilon_and_is_seeded():
    truth = np.ones((100, 100), dtype=bool)

    def run(seed):
        op = NoisyOperator(OracleOperator(truth), 0.1, np.random.default_rng(seed))
        for i in range(10_000):
            op.ask(req(i, i % 100, i // 100), 0.0)
        return dict(op.poll(0.0))

    a = run(5)
    flips = sum(not v for v in a.values())
    # binomial(10000, 0.1): sd 30; 5 sd either side
    assert 850 <= flips <= 1150
    assert run(5) == a
    assert run(6) != a


def test_noisy_extremes():
    truth = np.array([[True, False]])
    for eps, expect in ((0.0, {0: True, 1: False}), (1.0, {0: False, 1: True})):
        op = NoisyOperator(OracleOperator(truth), eps, np.random.default_rng(0))
        op.ask(req(0, 0, 0), 0.0)
        op.ask(req(1, 0, 1), 0.0)
        assert dict(op.poll(0.0)) == expect


@pytest.mark.parametrize("dist", ["exponential", "lognormal", "fixed"])
def test_delay_distribution_mean(dist):
    sample = delay_sampler(dist, 40.0, np.random.default_rng(1), sigma=0.5)
    x = np.array([sample() for _ in range(20_000)])
    assert (x >= 0).all()
    assert abs(x.mean() - 40.0) < 1.5
    if dist == "fixed":
        assert (x == 40.0).all()
    if dist == "exponential":
        assert abs(np.median(x) - 40.0 * np.log(2)) < 1.5
    if dist == "lognormal":
        assert abs(np.log(x).std() - 0.5) < 0.02


def test_delay_sampler_bad_values():
    with pytest.raises(ConfigError, match="delay_dist"):
        delay_sampler("gamma", 1.0, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="delay_s"):
        delay_sampler("fixed", -1.0, np.random.default_rng(0))


def test_slow_answers_after_its_delay_on_a_fake_clock():
    clock = FakeClock()
    truth = np.array([[True, False, True]])
    op = SlowOperator(OracleOperator(truth), delay_sampler("fixed", 30.0, np.random.default_rng(0)))
    op.ask(req(1, 0, 0), clock.now())
    clock.advance(10)
    op.ask(req(2, 0, 1), clock.now())
    op.ask(req(2, 0, 1), clock.now())  # asking again does not restart the delay
    clock.advance(19.9)
    assert op.poll(clock.now()) == []
    clock.advance(0.1)
    assert op.poll(clock.now()) == [(1, True)]
    clock.advance(9.9)
    assert op.poll(clock.now()) == []
    clock.advance(0.1)
    assert op.poll(clock.now()) == [(2, False)]
    assert op.delays == [30.0, 30.0]


def test_intermittent_questions_wait_while_absent():
    clock = FakeClock()
    truth = np.array([[True]])
    op = IntermittentOperator(OracleOperator(truth), present_s=100.0, absent_s=50.0)
    assert op.present(0.0) and op.present(99.9) and not op.present(100.0) and not op.present(149.9)
    assert op.present(150.0) and not op.present(250.0)
    clock.set(120.0)  # absent
    op.ask(req(1), clock.now())
    for t in (120.0, 130.0, 149.0):
        assert op.poll(t) == []
    assert op.poll(150.0) == [(1, True)]
    op.ask(req(2), 160.0)  # present: answered right away
    assert op.poll(160.0) == [(2, True)]


def test_intermittent_slow_starts_its_delay_when_the_operator_is_back():
    truth = np.array([[False]])
    op = IntermittentOperator(
        SlowOperator(OracleOperator(truth), delay_sampler("fixed", 10.0, None)), present_s=100.0, absent_s=50.0
    )
    op.ask(req(1), 110.0)  # absent until 150
    assert op.poll(150.0) == []  # back: the 10 s of reading start now
    assert op.poll(159.0) == []
    assert op.poll(160.0) == [(1, False)]
    # an answer due while absent waits for the operator's return
    op.ask(req(2), 245.0)  # present until 250; due at 255 (absent)
    assert op.poll(255.0) == [] and op.poll(299.0) == []
    assert op.poll(300.0) == [(2, False)]


def test_build_operator_composes_and_names(interest):
    spec = OperatorSpec(
        kinds=("noisy", "slow", "intermittent"),
        seed=2,
        epsilon=0.5,
        delay_s=5.0,
        delay_dist="fixed",
        present_s=10.0,
        absent_s=10.0,
    )
    op = build_operator(spec, interest)
    assert op.name == "intermittent+slow+noisy+oracle"
    assert build_operator(OperatorSpec(kinds=("oracle",)), interest).name == "oracle"
    op.ask(req(1, 2, 3), 0.0)
    assert op.poll(4.0) == []
    ((iid, _),) = op.poll(5.0)
    assert iid == 1


def test_build_operator_needs_a_world():
    with pytest.raises(ConfigError, match="world"):
        build_operator(OperatorSpec(kinds=("oracle",)))


def test_parse_operator_kinds():
    assert parse_operator_kinds("noisy+slow") == ("noisy", "slow")
    assert parse_operator_kinds("manual") == ("manual",)
    for bad in ("", "human", "manual+noisy", "slow+slow"):
        with pytest.raises(ConfigError, match="operator"):
            parse_operator_kinds(bad)


def test_terminal_operator_reads_answers(tmp_path):
    import io
    import time

    out = io.StringIO()
    op = TerminalOperator(tmp_path, stdin=io.StringIO("maybe\ny\nn\n"), stdout=out)
    op.ask(req(4, 0, 0), 0.0)
    op.ask(req(5, 0, 0), 0.0)
    answers = []
    deadline = time.monotonic() + 5
    while len(answers) < 2 and time.monotonic() < deadline:
        answers += op.poll(0.0)
        time.sleep(0.01)
    assert answers == [(4, True), (5, False)]
    text = out.getvalue()
    assert "4.jpg" in text and "5.jpg" in text and "please answer y or n" in text
