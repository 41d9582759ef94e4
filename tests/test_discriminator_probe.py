"""The discriminator probe's grading: what it reports for a score that is, or is not, L2."""

import numpy as np

from experiments.discriminator_probe import MIN_CHANGE, grading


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


def test_a_reversed_or_saturated_score_is_caught():
    rel = _episodes()
    reversed_ = grading(rel, rel)
    assert reversed_["episode_spearman"] < -0.999 and reversed_["step_agreement"] == 0.0
    saturated = grading(np.full_like(rel, -3.0), rel)
    assert saturated["fake_past_margin"] == 1.0
