"""The discriminator probe's grading: what it reports for a score that is, or is not, L2."""

import numpy as np

from experiments.discriminator_probe import MIN_CHANGE, grading, table


def _episodes(seed=0):
    rng = np.random.default_rng(seed)  # rel-L2 falling along each of 6 episodes of 11 canvases
    steps = rng.uniform(2 * MIN_CHANGE, 0.05, (6, 10)) * rng.choice([1, 1, 1, -1], (6, 10))
    return 1.0 - np.concatenate([np.zeros((6, 1)), np.cumsum(steps, axis=1)], axis=1)


def test_a_score_that_is_one_minus_rel_l2_grades_perfectly():
    rel = _episodes()
    measures = grading(1.0 - rel, rel)
    assert measures["episode_spearman"] > 0.999
    assert measures["step_agreement"] == 1.0
    assert measures["final_spearman"] > 0.999
    assert measures["fake_past_margin"] == 0.0
    assert abs(measures["step_scale"] - 1.0) < 1e-9 and measures["step_correlation"] > 0.999
    tenfold = grading(10.0 * (1.0 - rel), rel)
    assert abs(tenfold["step_scale"] - 10.0) < 1e-6 and tenfold["step_agreement"] == 1.0


def test_a_reversed_or_saturated_score_is_caught():
    rel = _episodes()
    reversed_ = grading(rel, rel)
    assert reversed_["episode_spearman"] < -0.999 and reversed_["step_agreement"] == 0.0
    saturated = grading(np.full_like(rel, -3.0), rel)
    assert saturated["fake_past_margin"] == 1.0
    assert saturated["step_scale"] == 0.0 and saturated["step_correlation"] == 0.0
    assert reversed_["step_correlation"] < -0.999


def test_the_table_has_a_line_per_loss_and_measurement():
    rel = _episodes()
    row = {"updates": 0, **grading(1.0 - rel, rel), "real_past_margin": 0.0,
           "real_score": 0.5, "fake_score": 0.1}
    meta = {"command": "c", "device": "cpu:cpu", "commit": "abc", "ckpt": "pretrained",
            "noise": [0.0], "train_targets": 1, "valid_targets": 1}
    lines = table({"meta": meta, "losses": {"hinge": [row, {**row, "updates": 10}],
                                            "wgan": [row]}}).splitlines()
    assert [line.split(" | ")[:2] for line in lines[-3:]] == [
        ["| hinge", "0"], ["| hinge", "10"], ["| wgan", "0"]]
