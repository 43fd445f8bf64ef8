"""The offline CLIP tokenizer for tiny configs."""

import pytest
from transformers import CLIPTokenizer

from smoke_video.text import build_offline_clip_tokenizer


def test_tokenizer_whole_words_and_byte_fallback(tmp_path):
    tok = build_offline_clip_tokenizer()
    ids = tok("Thick white smoke, black background").input_ids
    assert ids[0] == tok.bos_token_id and ids[-1] == tok.eos_token_id
    assert len(ids) == 2 + 6  # five known words, one comma
    # unknown words still tokenize (bytes), and differ from known ones
    assert len(tok("zqx").input_ids) > 3
    assert tok("red smoke").input_ids != tok("blue smoke").input_ids
    padded = tok("white smoke", padding="max_length", max_length=16, truncation=True, return_tensors="pt")
    assert padded.input_ids.shape == (1, 16)
    tok.save_pretrained(tmp_path)
    again = CLIPTokenizer.from_pretrained(tmp_path)
    assert again("thick white smoke").input_ids == tok("thick white smoke").input_ids


def test_tokenizer_rejects_bad_words():
    with pytest.raises(ValueError, match="lowercase ASCII"):
        build_offline_clip_tokenizer(["Smoke"])


def test_tokenizer_build_is_deterministic():
    a, b = build_offline_clip_tokenizer(), build_offline_clip_tokenizer()
    assert a.get_vocab() == b.get_vocab()


def test_every_vocabulary_word_is_one_token():
    from smoke_video.text import DEFAULT_WORDS

    tok = build_offline_clip_tokenizer()
    for word in DEFAULT_WORDS:
        assert len(tok(word).input_ids) == 3, word
