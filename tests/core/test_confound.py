"""The fast confound suite: layout, the confound itself, and EC above BT-Multi OOD."""

from __future__ import annotations

import numpy as np
import pytest

from recouple_core.config import TrainConfig
from recouple_core.encoders.language import load_language_encoder
from recouple_core.synthetic.confound import LARGE, OBS_DIM, make_confound_suite, make_pairs
from recouple_core.training.evaluation import mean_accuracy
from recouple_core.training.fit import evaluate, fit


def _held_object(obs: np.ndarray) -> np.ndarray:
    """(N, T, 8) features of the object whose in-gripper flag is set (or slot 0 before)."""
    objs = obs[..., 7:23].reshape(*obs.shape[:2], 2, 8)
    slot = np.argmax(objs[..., 7], axis=-1)
    return np.take_along_axis(objs, slot[..., None, None], axis=2)[:, :, 0]


def test_colour_follows_size_in_training_and_is_swapped_ood(rng: np.random.Generator) -> None:
    train = make_pairs(200, rng, size_noise=0.0, steps=50)
    ood = make_pairs(200, rng, size_noise=0.0, steps=50, swap_colours=True)
    assert train.obs_shape == (OBS_DIM,)
    for data, red_larger_in_pick in ((train, True), (ood, False)):
        pick = data.task_id == 0
        preferred = np.where(data.label[:, None, None] == 1, data.obs_a, data.obs_b)[pick]
        held = _held_object(preferred)[:, -1]  # last step: the object is held
        np.testing.assert_allclose(held[:, 3], LARGE)  # the preferred segment moves the larger
        assert np.all((held[:, 4] == 1.0) == red_larger_in_pick)  # red channel
    assert not train.obs_a[..., :3].any()  # goal slots are zeroed


def test_object_order_is_shuffled(rng: np.random.Generator) -> None:
    data = make_pairs(400, rng, size_noise=0.0)
    first_slot_size = data.obs_a[:, 0, 10]
    share = np.mean(np.isclose(first_slot_size, LARGE))
    assert 0.4 < share < 0.6


@pytest.mark.slow
def test_ec_beats_bt_multi_out_of_distribution() -> None:
    encoder = load_language_encoder("minilm")
    suite = make_confound_suite(0, n_train=400, n_val=100)
    splits = {"id": suite.val_id, "ood": suite.val_ood}
    ood = {}
    for method in ("bt-multi", "recouple-ec"):
        config = TrainConfig(
            method=method, max_updates=150, eval_every=150, select="final", hidden=(128, 128)
        )
        result = fit(suite.train, {"id": suite.val_id}, config, encoder, progress=False)
        accs = evaluate(result, splits, encoder)
        assert mean_accuracy(accs["id"]) > 0.75, (method, accs)
        ood[method] = mean_accuracy(accs["ood"])
    assert ood["recouple-ec"] > ood["bt-multi"] + 0.15, ood
