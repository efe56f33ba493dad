"""Language encoders: the bundled MiniLM offline, a local T5, hashing, and the caches (§6)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from recouple_core.encoders.language import (
    CachedEncoder,
    HashingEncoder,
    HuggingFaceEncoder,
    load_language_encoder,
    minilm_path,
)


@pytest.fixture(scope="module")
def minilm() -> CachedEncoder:
    return load_language_encoder("minilm")


def test_minilm_loads_offline_and_ranks_a_paraphrase_above_an_unrelated_sentence(
    minilm: CachedEncoder,
) -> None:
    v = minilm.encode(["the cube is larger", "cube is bigger", "the weather is nice today"])
    assert v.shape == (3, 384) and v.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    cos = v @ v.T
    assert cos[0, 1] > cos[0, 2] + 0.3
    assert cos[0, 1] == pytest.approx(0.95, abs=0.01)  # docs/method.md §6's measurement


def test_minilm_matches_sentence_transformers(minilm: CachedEncoder) -> None:
    from sentence_transformers import SentenceTransformer

    texts = ["pick up larger cube to target sphere", "the cube is larger"]
    reference = SentenceTransformer(str(minilm_path()), device="cpu").encode(texts)
    np.testing.assert_allclose(minilm.encode(texts), reference, atol=1e-5)


def test_a_texts_vector_does_not_depend_on_the_texts_encoded_beside_it(
    minilm: CachedEncoder,
) -> None:
    # Batched with padding (a longer batch-mate) or with equal-length ones, MiniLM's output
    # moved by about 1e-7; enough to change a trained model by a pair. Bit for bit here.
    base = minilm.base
    text = "the cube is larger"
    alone = base.encode([text])[0]
    for mates in (["pick up larger cube to target sphere and then place it"], ["the cube is big"]):
        for batch in ([text, *mates], [*mates, text], [*mates * 5, text]):
            np.testing.assert_array_equal(base.encode(batch)[batch.index(text)], alone)


def test_cache_encodes_each_string_once_and_loads_the_model_once(
    minilm: CachedEncoder, tmp_path: Path
) -> None:
    enc = load_language_encoder("minilm", cache_dir=tmp_path)
    texts = [f"rationale number {i % 50}" for i in range(200)]
    first = enc.encode(texts)
    again = enc.encode(texts[::-1])
    assert enc.n_encoded == 50
    assert isinstance(enc.base, HuggingFaceEncoder) and enc.base.n_loads == 1
    np.testing.assert_array_equal(again, first[::-1])
    # A new process reads the disk cache: nothing is re-encoded and no model is loaded.
    fresh = load_language_encoder("minilm", cache_dir=tmp_path)
    np.testing.assert_array_equal(fresh.encode(texts), first)
    assert fresh.n_encoded == 0
    assert isinstance(fresh.base, HuggingFaceEncoder) and fresh.base.n_loads == 0


def test_ten_thousand_distinct_rationales_are_encoded_once_each(tmp_path: Path) -> None:
    class Counting(HashingEncoder):
        calls = 0
        seen: ClassVar[list[str]] = []

        def encode(self, texts):  # type: ignore[no-untyped-def]
            Counting.calls += 1
            Counting.seen += list(texts)
            return super().encode(texts)

    enc = CachedEncoder(Counting(32), cache_dir=tmp_path)
    texts = [f"reason {i}" for i in range(10_000)]
    enc.encode(texts + texts)
    enc.encode(texts[:500])
    assert Counting.calls == 1 and len(Counting.seen) == 10_000 == len(set(Counting.seen))


def test_t5_path_with_a_local_randomly_initialised_model(tmp_path: Path) -> None:
    from transformers import AutoTokenizer, T5Config, T5EncoderModel

    # T5's own tokenizer cannot be downloaded here; MiniLM's stands in (same vocab size).
    tokenizer = AutoTokenizer.from_pretrained(minilm_path())
    config = T5Config(
        vocab_size=tokenizer.vocab_size, d_model=32, d_ff=64, num_layers=2, num_heads=4, d_kv=8
    )
    T5EncoderModel(config).save_pretrained(tmp_path)
    tokenizer.save_pretrained(tmp_path)
    enc = load_language_encoder(f"hf:{tmp_path}")
    assert enc.dim == 32
    v = enc.encode(["the cube is larger", "the cube is larger", "a b"])
    assert v.shape == (3, 32)
    np.testing.assert_allclose(v[0], v[1])
    assert not np.allclose(v[0], v[2])
    assert np.linalg.norm(v[0]) != pytest.approx(1.0)  # T5 path: no L2 normalisation
    base = enc.base
    assert isinstance(base, HuggingFaceEncoder)
    assert not any(p.requires_grad for p in base._model.parameters())  # frozen


def test_hashing_encoder_is_deterministic() -> None:
    a, b = HashingEncoder(16), HashingEncoder(16)
    np.testing.assert_array_equal(a.encode(["push the puck"]), b.encode(["push the puck"]))
    assert not a.encode([""]).any()


@pytest.mark.parametrize("spec", ["t5-small", "hashing:x", "hf:/does/not/exist"])
def test_bad_specs_are_rejected(spec: str) -> None:
    with pytest.raises(ValueError):
        load_language_encoder(spec)
