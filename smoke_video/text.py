"""A CLIP tokenizer built offline, for tiny configs (no hub access on our machines).

Real runs load the SD1.5 tokenizer from a local folder; tiny configs call
`build_offline_clip_tokenizer()`, which makes a byte-level BPE CLIP tokenizer whose merges
spell out a small English/smoke vocabulary as whole-word tokens (every other string still
tokenizes, byte by byte). Save it with the pipeline (`save_pretrained`) and it reloads like
any CLIP tokenizer.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence

from transformers import CLIPTokenizer, PreTrainedTokenizerBase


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


def _bytes_to_unicode() -> list[str]:
    """The 256 printable characters GPT-2/CLIP byte-level BPE uses for bytes (Radford et al. 2019)."""
    bs = (
        list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    )
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return [chr(c) for _, c in sorted(zip(bs, cs))]


def _train_bpe(words: list[str]) -> list[tuple[str, str]]:
    """Byte-pair-encoding merges (Sennrich et al. 2016) until every word is one symbol; ties -> smallest pair."""
    corpus = [[*word[:-1], word[-1] + "</w>"] for word in words]
    merges: list[tuple[str, str]] = []
    while True:
        counts: dict[tuple[str, str], int] = {}
        for symbols in corpus:
            for pair in zip(symbols, symbols[1:]):
                counts[pair] = counts.get(pair, 0) + 1
        if not counts:
            return merges
        best = min(counts, key=lambda pair: (-counts[pair], pair))
        merges.append(best)
        for i, symbols in enumerate(corpus):
            out, j = [], 0
            while j < len(symbols):
                if j + 1 < len(symbols) and (symbols[j], symbols[j + 1]) == best:
                    out.append(symbols[j] + symbols[j + 1])
                    j += 2
                else:
                    out.append(symbols[j])
                    j += 1
            corpus[i] = out


def build_offline_clip_tokenizer(words: Iterable[str] = DEFAULT_WORDS, model_max_length: int = 77) -> CLIPTokenizer:
    """A CLIP tokenizer with byte-level fallback and one token per word of `words` (lowercase ASCII); deterministic."""
    words = sorted(set(words))
    for word in words:
        if not word.isascii() or not word.isalpha() or word != word.lower():
            raise ValueError(f"build_offline_clip_tokenizer: expected lowercase ASCII words, got {word!r}")
    byte_chars = _bytes_to_unicode()
    vocab: dict[str, int] = {}
    for token in ["<|startoftext|>", "<|endoftext|>", *byte_chars, *(c + "</w>" for c in byte_chars)]:
        vocab.setdefault(token, len(vocab))
    merges = _train_bpe(words)
    for left, right in merges:
        vocab.setdefault(left + right, len(vocab))
    return CLIPTokenizer(vocab=vocab, merges=merges, model_max_length=model_max_length)


class PromptTruncatedWarning(UserWarning):
    """A prompt longer than the text encoder's context was cut (CLIP: 77 tokens including start and end)."""


def warn_if_truncated(tokenizer: PreTrainedTokenizerBase, prompts: Sequence[str], name: str = "prompt") -> None:
    """Warn (PromptTruncatedWarning) for each prompt whose tokens exceed `tokenizer.model_max_length`, quoting the cut."""
    limit = tokenizer.model_max_length
    for i, text in enumerate(prompts):
        ids = tokenizer(text, truncation=False, padding=False, verbose=False)["input_ids"]
        if len(ids) <= limit:
            continue
        kept = ids[: limit - 1]  # the truncated sequence ends with the end token in place of the last kept one
        cut = tokenizer.decode(ids[limit - 1 : -1], skip_special_tokens=True).strip()
        label = name if len(prompts) == 1 else f"{name}[{i}]"
        excerpt = cut if len(cut) <= 60 else cut[:57] + "..."
        warnings.warn(
            f"{label}: expected at most {limit} tokens (the text encoder's context), got {len(ids)}; "
            f"only the first {len(kept) - 1} are used, cut: {excerpt!r}",
            PromptTruncatedWarning,
            stacklevel=3,
        )
