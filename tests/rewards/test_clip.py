"""The CLIP reward through the real loading code, on a tiny randomly initialised model built here."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.rewards import RewardError, RewardRequest
from agent.rewards.clip import ClipConfig, ClipRewardSource
from agent.safety import SafetyEvent

pytestmark = pytest.mark.unit

_MERGES = [("o", "o"), ("d", "oo"), ("o", "p"), ("c", "l"), ("cl", "o")]


def _write_tokenizer_files(folder: Path) -> None:
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    for a, b in _MERGES:
        vocab[a + b] = len(vocab)
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n" + "".join(f"{a} {b}\n" for a, b in _MERGES))


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor, CLIPTokenizer

    torch.manual_seed(0)
    tok_dir = tmp_path_factory.mktemp("tokenizer")
    _write_tokenizer_files(tok_dir)
    tokenizer = CLIPTokenizer.from_pretrained(str(tok_dir), local_files_only=True)
    images = CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32})
    config = CLIPConfig(
        text_config={
            "vocab_size": len(tokenizer),
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "max_position_embeddings": 32,
            "bos_token_id": 0,
            "eos_token_id": 1,
            "pad_token_id": 1,
        },
        vision_config={
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": 32,
            "patch_size": 8,
        },
        projection_dim=8,
    )
    model_dir = tmp_path_factory.mktemp("tiny-clip")
    CLIPModel(config).save_pretrained(str(model_dir))
    CLIPProcessor(image_processor=images, tokenizer=tokenizer).save_pretrained(str(model_dir))  # type: ignore[no-untyped-call]
    return model_dir


def _request(**kw: Any) -> RewardRequest:
    rgb = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    return RewardRequest(trial_index=0, object_id="door-a1", final_rgb=rgb, **kw)


def test_tiny_clip_reward_runs_end_to_end_and_gives_a_valid_reward(tiny_clip: Path) -> None:
    with ClipRewardSource(ClipConfig(model_path=tiny_clip)) as source:
        outcome = source.get_reward(_request())
        sim_open, sim_closed = source.similarities(_request().final_rgb)
    assert (outcome.value in {-1, 0, 1}, outcome.source) == (True, "clip")
    assert outcome.value == (1 if sim_open > sim_closed else 0)


def test_tiny_clip_similarities_are_the_cosines_of_image_and_prompt_embeddings(tiny_clip: Path) -> None:
    import torch
    from transformers import CLIPModel, CLIPProcessor

    config = ClipConfig(model_path=tiny_clip)
    rgb = _request().final_rgb
    with ClipRewardSource(config) as source:
        sims = source.similarities(rgb)
    # Computed here from the projection heads, without the normalisation the source relies on.
    model = CLIPModel.from_pretrained(str(tiny_clip), local_files_only=True).eval()
    processor = CLIPProcessor.from_pretrained(str(tiny_clip), local_files_only=True)
    inputs = processor(
        text=[config.open_prompt, config.closed_prompt], images=[rgb], return_tensors="pt", padding=True
    )
    with torch.inference_mode():
        image = model.visual_projection(model.vision_model(pixel_values=inputs["pixel_values"]).pooler_output)
        text = model.text_projection(
            model.text_model(
                input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"]
            ).pooler_output
        )
        expected = torch.nn.functional.cosine_similarity(image, text)  # (1, d) against (2, d)
    assert sims == pytest.approx(tuple(expected.tolist()), abs=1e-5)


def test_tiny_clip_reward_is_minus_one_on_a_safety_trip(tiny_clip: Path) -> None:
    trip = SafetyEvent(1, "joint current over threshold", 1, 8.0, 5.0)
    with ClipRewardSource(ClipConfig(model_path=tiny_clip)) as source:
        assert source.get_reward(_request(safety_events=(trip,))).value == -1


class _FixedSimilarity(ClipRewardSource):
    def __init__(self, sims: tuple[float, float]) -> None:
        super().__init__(ClipConfig(model_path=Path("/unused")))
        self._sims = sims

    def _open(self) -> None:
        pass

    def similarities(self, rgb: Any) -> tuple[float, float]:
        return self._sims


@pytest.mark.parametrize(("sims", "expected"), [((0.3, 0.1), 1), ((0.1, 0.3), 0), ((0.2, 0.2), 0)])
def test_clip_reward_is_one_only_when_nearer_the_open_prompt(
    sims: tuple[float, float], expected: int
) -> None:
    with _FixedSimilarity(sims) as source:
        assert source.get_reward(_request()).value == expected


def test_a_missing_model_folder_is_a_reward_error(tmp_path: Path) -> None:
    with pytest.raises(RewardError, match="does not exist"):
        ClipRewardSource(ClipConfig(model_path=tmp_path / "nope")).open()


def test_clip_without_a_model_path_is_a_reward_error() -> None:
    with pytest.raises(RewardError, match="model_path"):
        ClipRewardSource(ClipConfig())
