"""A CLIP tokenizer built offline, for tiny configs (no hub access on our machines).

Real runs load the SD1.5 tokenizer from a local folder; tiny configs call
`build_offline_clip_tokenizer()`, which makes a byte-level BPE CLIP tokenizer whose merges
spell out a small English/smoke vocabulary as whole-word tokens (every other string still
tokenizes, byte by byte). Save it with the pipeline (`save_pretrained`) and it reloads like
any CLIP tokenizer.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

from tokenizers import Tokenizer, models, pre_tokenizers, trainers
from transformers import CLIPTokenizer


# Words the generated dataset prompts and typical user prompts use; each becomes one token.
DEFAULT_WORDS: tuple[str, ...] = (
    "a", "an", "the", "of", "and", "with", "on", "in", "to", "over", "from", "smoke", "smoky", "plume", "puff",
    "wisp", "wisps", "cloud", "fog", "mist", "steam", "vapor", "thick", "thin", "soft", "dense", "faint", "bright",
    "dark", "light", "white", "black", "gray", "grey", "red", "orange", "yellow", "green", "blue", "purple", "pink",
    "cyan", "magenta", "brown", "gold", "golden", "background", "rising", "drifting", "swirling", "curling",
    "flowing", "turbulent", "gentle", "strong", "wind", "blowing", "left", "right", "up", "upward", "down",
    "rightward", "leftward", "diagonal", "vortex", "vortices", "rotating", "spiral", "calm", "chaotic", "video",
    "frame", "style", "painting", "ink", "watercolor", "artistic",
)  # fmt: skip


def build_offline_clip_tokenizer(words: Iterable[str] = DEFAULT_WORDS, model_max_length: int = 77) -> CLIPTokenizer:
    """Train a byte-level BPE (Sennrich et al. 2016) on `words` so each becomes one token; wrap it as CLIP's tokenizer."""
    words = list(words)
    for word in words:
        if not word.isascii() or not word.isalpha() or word != word.lower():
            raise ValueError(f"build_offline_clip_tokenizer: expected lowercase ASCII words, got {word!r}")
    specials = ["<|startoftext|>", "<|endoftext|>"]
    bpe = Tokenizer(models.BPE(end_of_word_suffix="</w>"))
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    alphabet = pre_tokenizers.ByteLevel.alphabet()
    trainer = trainers.BpeTrainer(
        vocab_size=len(specials) + 2 * len(alphabet) + sum(len(w) for w in words),  # room for every merge
        min_frequency=1,
        special_tokens=specials,
        initial_alphabet=alphabet,
        end_of_word_suffix="</w>",
        show_progress=False,
    )
    bpe.train_from_iterator(words, trainer=trainer)
    model = json.loads(bpe.to_str())["model"]
    vocab: dict[str, int] = dict(model["vocab"])
    for char in alphabet:  # word-final bytes, so any unseen word still tokenizes
        vocab.setdefault(char + "</w>", len(vocab))
    merges = [tuple(m.split(" ")) if isinstance(m, str) else tuple(m) for m in model["merges"]]
    return CLIPTokenizer(vocab=vocab, merges=merges, model_max_length=model_max_length)
