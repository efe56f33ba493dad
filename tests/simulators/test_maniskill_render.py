"""Re-rendering recorded ManiSkill simulator states (needs ManiSkill and .vendor/vulkan.env)."""

from __future__ import annotations

import numpy as np
import pytest

from recouple_core.simulators.maniskill import ScriptedOracle, make_env, render_states, rollout
from recouple_core.simulators.maniskill.oracles import Episode
from recouple_core.simulators.maniskill.render import ENV_IDS

# ManiSkill 3.0.1 calls np.isnan on torch tensors every step (NumPy 2 deprecation, not ours).
pytestmark = [
    pytest.mark.sim,
    pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning"),
]


@pytest.fixture(scope="module")
def episode() -> Episode:
    """Five oracle steps of MS-Pick-Larger-v1 with camera frames and simulator states."""
    env = make_env("pick", "larger", obs_mode="image")
    try:
        return rollout(env, ScriptedOracle("pick"), seed=0, steps=5, record_states=True)
    finally:
        env.close()


def test_rerendered_states_match_the_live_camera(episode: Episode) -> None:
    assert episode.states is not None and episode.images is not None
    assert episode.states.shape == (6, 83) and episode.states.dtype == np.float32
    frames = render_states("MS-Pick-Larger-v1", episode.states)
    assert frames.shape == (6, 128, 128, 3) and frames.dtype == np.uint8
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 1.0  # the arm moved
    live_diff = np.abs(frames.astype(int) - episode.images).mean(axis=(1, 2, 3))
    assert (live_diff < 0.5).all(), live_diff


def test_the_ood_variant_restores_its_colours(episode: Episode) -> None:
    assert episode.states is not None
    train = render_states("MS-Pick-Larger-v1", episode.states[:1])[0].astype(int)
    ood = render_states("MS-Pick-Larger-OOD-v1", episode.states[:1])[0].astype(int)

    def pure(frame: np.ndarray, channel: int) -> int:
        """Pixels whose ``channel`` is over three times each other channel (cube faces)."""
        others = np.delete(frame, channel, axis=-1)
        return int((frame[..., channel : channel + 1] > 3 * others).all(axis=-1).sum())

    # The larger cube (more pixels) is red in training and blue in the OOD split.
    assert pure(train, 0) > pure(train, 2) > 0
    assert pure(ood, 2) > pure(ood, 0) > 0


def test_frames_have_the_requested_size(episode: Episode) -> None:
    assert episode.states is not None
    frames = render_states("MS-Pick-Larger-v1", episode.states[:2], size=64)
    assert frames.shape == (2, 64, 64, 3) and frames.dtype == np.uint8


def test_bad_inputs_are_rejected(episode: Episode) -> None:
    assert episode.states is not None
    with pytest.raises(ValueError, match="shape"):
        render_states("MS-Pick-Larger-v1", episode.states[:, :40])
    with pytest.raises(ValueError, match="unknown ManiSkill environment"):
        render_states("PickCube-v1", episode.states)


def test_env_ids_are_the_registered_ones() -> None:
    from recouple_core.simulators.maniskill import TASKS, envs

    registered = {
        envs.env_id(task, target, swap_colors=swap)
        for task in TASKS
        for target in ("larger", "smaller")
        for swap in (False, True)
    }
    assert set(ENV_IDS) == registered and len(ENV_IDS) == 16
