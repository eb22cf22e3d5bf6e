"""The KNN action-replay baseline (agent/policy/knn.py) on small images the tests build."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from agent.episodes import Episode
from agent.errors import ConfigError, DataError
from agent.policy.knn import (
    ClipImageEmbedder,
    DownsampledEmbedder,
    KNNConfig,
    KNNPolicy,
    StepFrames,
    StepIndex,
    make_embedder,
    nearest,
    normalise_rows,
    vote,
)
from agent.types import PrimitiveType

pytestmark = pytest.mark.unit

U, R, OP = PrimitiveType.UNLOCK, PrimitiveType.ROTATE, PrimitiveType.OPEN


def _image(seed: int, size: int = 32) -> np.ndarray:
    """A blocky random picture (what a downsampled embedding can tell apart)."""
    blocks = np.random.default_rng(seed).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    return np.kron(blocks, np.ones((size // 4, size // 4, 1), dtype=np.uint8))


def _demo(seed: int, types: tuple[PrimitiveType, ...], object_id: str = "obj") -> Episode:
    params = tuple(float(np.clip(0.1 * (seed + 1) * (-1) ** i, -1, 1)) for i in range(len(types)))
    return Episode(
        image_rgb=_image(seed),
        image_depth_m=None,
        grasp_offset=(0.1 * (seed % 5), 0.0, -0.1),
        types=types,
        params=params,
        object_id=object_id,
        source="test",
        stamp_ns=time.time_ns(),
    )


def test_nearest_ranks_by_cosine_and_breaks_ties_by_index() -> None:
    keys = normalise_rows(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.7, 0.7]]))
    query = normalise_rows(np.array([[1.0, 0.1]]))[0]
    assert list(nearest(query, keys, 3)) == [0, 2, 3]
    assert list(nearest(query, keys, 10)) == [0, 2, 3, 1]


def test_nearest_refuses_empty_or_mismatched_keys() -> None:
    with pytest.raises(DataError):
        nearest(np.ones(2, dtype=np.float32), np.zeros((0, 2), dtype=np.float32), 1)
    with pytest.raises(DataError):
        nearest(np.ones(3, dtype=np.float32), np.ones((2, 2), dtype=np.float32), 1)


def test_vote_replays_the_nearest_member_of_the_most_common_label() -> None:
    labels = ["door", "drawer", "drawer", "door", "door"]
    assert vote([1, 0, 2], labels) == 1  # drawer x2 beats door x1; 1 is the nearest drawer
    assert vote([0, 1], labels) == 0  # a tie goes to the label of the nearer neighbour
    assert vote([4, 3, 1], labels) == 4


def test_downsampled_embedding_ignores_brightness_and_contrast() -> None:
    embedder = DownsampledEmbedder(8)
    image = _image(3)
    dimmer = (image.astype(np.float64) * 0.5 + 20).astype(np.uint8)
    a, b, c = embedder.embed([image, dimmer, _image(4)])
    assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-5)
    assert float(a @ b) > 0.99
    assert float(a @ c) < 0.9


def test_open_loop_replays_the_whole_action_of_the_nearest_demo() -> None:
    demos = [_demo(0, (U, OP)), _demo(1, (R, OP)), _demo(2, (OP, OP))]
    policy = KNNPolicy(demos, DownsampledEmbedder(8))
    query = np.clip(_image(1).astype(np.int16) + 6, 0, 255).astype(np.uint8)  # demo 1, a little brighter
    action = policy.act_greedy(query, None)
    assert action.types == (R, OP)
    assert action.params == demos[1].params
    assert action.grasp_offset == demos[1].grasp_offset
    assert (action.log_prob_types, action.policy_version) == (0.0, 0)
    assert policy.sample(query, None, np.random.default_rng(0)) == action
    assert policy.matches == [1, 1]


def test_open_loop_with_k_neighbours_replays_the_majority_sequence() -> None:
    base = _image(7).astype(np.int16)
    near = [np.clip(base + d, 0, 255).astype(np.uint8) for d in (1, 3, 5)]
    demos = [_demo(j, types) for j, types in enumerate([(U, OP), (R, OP), (R, OP)])]
    demos = [Episode(**{**d.__dict__, "image_rgb": im}) for d, im in zip(demos, near, strict=True)]
    demos.append(_demo(9, (OP, OP)))
    assert KNNPolicy(demos, DownsampledEmbedder(8), k=1).act_greedy(_image(7), None).types == (U, OP)
    assert KNNPolicy(demos, DownsampledEmbedder(8), k=3).act_greedy(_image(7), None).types == (R, OP)


def test_step_index_matches_only_demos_that_have_that_step() -> None:
    long_demo = StepFrames(episode=_demo(0, (U, R, OP)), frames=(_image(10), _image(11), _image(12)))
    short = StepFrames(episode=_demo(1, (OP,)), frames=(_image(20),))
    index = StepIndex([long_demo, short], DownsampledEmbedder(8))
    assert index.steps == 3
    assert index.match(0, _image(20)) == 1
    assert index.match(0, _image(10)) == 0
    assert index.match(2, _image(20)) == 0  # the only demo with a third step


def test_step_frames_must_match_the_demo_length() -> None:
    with pytest.raises(DataError, match="2 step frames"):
        StepFrames(episode=_demo(0, (U, R, OP)), frames=(_image(1), _image(2)))


def test_config_is_checked_on_construction() -> None:
    with pytest.raises(ValueError, match="clip_model_path"):
        KNNConfig(embedding="clip")
    with pytest.raises(ValueError, match="k = 0"):
        KNNConfig(k=0)
    with pytest.raises(ValueError, match="image_size"):
        KNNConfig(image_size=1)
    assert isinstance(make_embedder(KNNConfig()), DownsampledEmbedder)


def test_clip_embedding_loads_a_local_model_folder(tmp_path: Path) -> None:
    """A tiny randomly initialised CLIP written with save_pretrained: the real loading path, offline."""
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel

    config = CLIPConfig(
        text_config={"hidden_size": 16, "intermediate_size": 32, "num_hidden_layers": 1,
                     "num_attention_heads": 2, "vocab_size": 64},
        vision_config={"hidden_size": 16, "intermediate_size": 32, "num_hidden_layers": 1,
                       "num_attention_heads": 2, "image_size": 32, "patch_size": 8},
        projection_dim=8,
    )  # fmt: skip
    CLIPModel(config).save_pretrained(tmp_path)
    CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}).save_pretrained(
        tmp_path
    )
    embedder = make_embedder(KNNConfig(embedding="clip", clip_model_path=tmp_path))
    assert isinstance(embedder, ClipImageEmbedder)
    vectors = embedder.embed([_image(1), _image(2), _image(1)])
    assert vectors.shape == (3, 8)
    assert np.allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    assert float(vectors[0] @ vectors[2]) == pytest.approx(1.0, abs=1e-5)


def test_clip_embedding_without_a_folder_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        ClipImageEmbedder(tmp_path / "none")
