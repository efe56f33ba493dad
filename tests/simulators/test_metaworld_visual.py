"""The Meta-World visual confound variant: real MuJoCo frames, floors, pair assignment, table."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from recouple_core.dataset import PreferenceData
from recouple_core.simulators.metaworld import collect_episode
from recouple_core.simulators.metaworld.visual import (
    FLOOR_RGBA,
    FloorRenderer,
    blue_share,
    default_annotator,
    floors,
    plan_pairs,
    rationale_texts,
    render_pairs,
)
from recouple_core.simulators.metaworld.visual_suite import VisualSuite, build_visual_suite
from tests.simulators.bench_cli import run_paper_table

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def renderer() -> Iterator[FloorRenderer]:
    r = FloorRenderer("push", 48)
    yield r
    r.close()


def test_floor_colour_changes_the_rendered_pixels(renderer: FloorRenderer) -> None:
    states = collect_episode("push", seed=1, record_states=True, max_steps=3).states
    renderer.set_floor("blue")
    assert renderer.model.geom_rgba[renderer.floor].tolist() == list(FLOOR_RGBA["blue"])
    blue = renderer.render(states)
    renderer.set_floor("grey")
    grey = renderer.render(states)
    assert blue.shape == (3, 48, 48, 3) and blue.dtype == np.uint8
    assert blue_share(blue) > 0.15 and blue_share(grey) < 0.01
    # only the floor changed: most pixels (table, arm, puck) are identical
    same = np.all(blue == grey, axis=-1)
    assert 0.4 < same.mean() < 0.9


def test_floor_assignment_and_ood_swap() -> None:
    assert floors("push", "train") == floors("push", "id") == ("blue", "grey")
    assert floors("push-wall", "train") == floors("push-wall", "id") == ("grey", "blue")
    assert floors("push", "ood") == ("grey", "blue")
    assert floors("push-wall", "ood") == ("blue", "grey")
    with pytest.raises(ValueError):
        floors("pick-place", "train")


def test_rationales_are_the_shaped_features() -> None:
    assert list(rationale_texts("push")) == ["G", "T", "G_T", "I_goal_T"]
    assert list(rationale_texts("push-wall")) == ["G", "T", "I_mid_T", "T_PW", "I_goal_T_PW"]


def _preferred_side(data: PreferenceData) -> tuple[np.ndarray, np.ndarray]:
    a = data.label[:, None, None, None, None] == 1.0
    return np.where(a, data.obs_a, data.obs_b), np.where(a, data.obs_b, data.obs_a)


def _per_pair_blue(frames: np.ndarray) -> np.ndarray:
    return np.array([blue_share(f) for f in frames])


def test_preferred_segments_come_from_the_low_noise_expert(renderer: FloorRenderer) -> None:
    preferred = [
        collect_episode("push", noise=0.1, seed=s, record_states=True, max_steps=10) for s in (0, 1)
    ]
    other = [
        collect_episode("push", noise=1.0, seed=s, record_states=True, max_steps=10) for s in (2, 3)
    ]
    rng = np.random.default_rng(0)
    plan = plan_pairs(preferred, other, 12, 4, default_annotator("push"), rng)
    assert set(plan.a_is_preferred.tolist()) == {True, False}
    np.testing.assert_array_equal(plan.label, plan.a_is_preferred.astype(np.float32))
    assert set(plan.rationale) <= set(rationale_texts("push").values())
    data = render_pairs("push", "train", plan, preferred, other, renderer, 4, {})
    for i, ((ep, start), a_pref) in enumerate(
        zip(plan.preferred, plan.a_is_preferred, strict=True)
    ):
        act = data.act_a[i] if a_pref else data.act_b[i]
        np.testing.assert_array_equal(act, preferred[ep].actions[start : start + 4])
    pref, rest = _preferred_side(data)
    assert np.all(_per_pair_blue(pref) > 0.15) and np.all(_per_pair_blue(rest) < 0.01)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, VisualSuite]:
    data_dir = tmp_path_factory.mktemp("data")  # the table caches under DATA_DIR/metaworld-visual
    return data_dir, build_visual_suite(
        data_dir / "metaworld-visual", profile="tiny", progress=False
    )


@pytest.mark.parametrize(
    ("task", "split", "preferred_blue"),
    [
        ("push", "train", True),
        ("push", "id", True),
        ("push", "ood", False),
        ("push-wall", "train", False),
        ("push-wall", "id", False),
        ("push-wall", "ood", True),
    ],
)
def test_tiny_suite_floors(
    tiny: tuple[Path, VisualSuite], task: str, split: str, preferred_blue: bool
) -> None:
    suite = tiny[1]
    data = {
        "train": suite.train.select_tasks([task]),
        "id": suite.val_id[task],
        "ood": suite.val_ood[task],
    }[split]
    assert data.obs_shape == (32, 32, 3) and data.segment_length == 4
    assert set(data.label.tolist()) == {0.0, 1.0}
    pref, other = _preferred_side(data)
    blue_pref, blue_other = _per_pair_blue(pref), _per_pair_blue(other)
    if preferred_blue:
        assert np.all(blue_pref > 0.15) and np.all(blue_other < 0.01)
    else:
        assert np.all(blue_pref < 0.01) and np.all(blue_other > 0.15)


def test_tiny_suite_ood_holds_the_id_pairs_and_is_cached(tiny: tuple[Path, VisualSuite]) -> None:
    data_dir, suite = tiny
    assert suite.train.task_names == ("push", "push-wall") and not suite.reused
    for task in ("push", "push-wall"):
        id_, ood = suite.val_id[task], suite.val_ood[task]
        np.testing.assert_array_equal(id_.label, ood.label)
        np.testing.assert_array_equal(id_.act_a, ood.act_a)
        np.testing.assert_array_equal(id_.rationale, ood.rationale)
        assert not np.array_equal(id_.obs_a, ood.obs_a)
    again = build_visual_suite(data_dir / "metaworld-visual", profile="tiny", progress=False)
    assert again.reused and again.cache_path == suite.cache_path
    np.testing.assert_array_equal(again.train.obs_a, suite.train.obs_a)
    assert suite.manifest["checks"]["push/train"]["blue_share_preferred"] > 0.15


def test_tiny_table_end_to_end(tiny: tuple[Path, VisualSuite], tmp_path: Path) -> None:
    rows = run_paper_table("metaworld-visual", tmp_path, tiny[0], timeout=600)
    assert {r["method"] for r in rows} == {"bt", "bt-multi", "recouple-ec", "recouple-ic"}
    assert {(r["split"], r["task"]) for r in rows} == {
        (s, t) for s in ("id", "ood") for t in ("push", "push-wall")
    }
    assert len(rows) == 16
    md = (tmp_path / "results.md").read_text()
    assert "(0.233)" in md and "(0.900)" in md and "swapped in ood" in md
    assert (tmp_path / "results.png").stat().st_size > 1000
