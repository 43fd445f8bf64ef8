"""The style step's part of an assembled model folder: the img2img base and the style LoRAs, with their card section.

A recipe's `assemble` may name, beside the three stages, `style_base: "{image_unet}"` (an SD-layout folder,
train_image_unet.py's final/), `style_NAME: "{stage}"` entries (train_style_lora.py's final/ folders) and
`style_decoder: "{stage}"` (train_autoencoder.py's final/: the base's autoencoder with its decoder fine-tuned on the
styles, `--train_decoder_only --style_copies ...`). They are written into the pipeline folder as `style_base/`
(re-saved as a diffusers `StableDiffusionImg2ImgPipeline`, no safety checker or feature extractor, its `vae` the
style decoder's when there is one) and `styles/NAME/` (the LoRA file, its `style.json` and `training.json`), the
layout `pipelines/style_library.py` reads. Their records name no folder of the machine (`strip_machine_paths`).
A style decoder must keep the base's latent space: its encoder and `quant_conv` equal the base's, or it is refused.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from smoke_video import provenance
from smoke_video.atomic import atomic_write_text
from smoke_video.pipelines.style_decoding import latent_space_differences
from smoke_video.pipelines.style_library import LORA_FILE, STYLE_BASE, STYLE_FILE, STYLES


STYLE_PREFIX = "style_"  # assemble keys style_<name>: a style LoRA stage; style_base: the img2img base
STYLE_DECODER = "style_decoder"  # assemble key: the base's autoencoder with a decoder fine-tuned on the styles


def style_entries(assemble: dict[str, str]) -> tuple[str | None, dict[str, str]]:
    """(the base's value or None, {style name: value}) of a recipe's `assemble` mapping."""
    styles = {
        k[len(STYLE_PREFIX) :]: v
        for k, v in assemble.items()
        if k.startswith(STYLE_PREFIX) and k not in (STYLE_BASE, STYLE_DECODER)
    }
    return assemble.get(STYLE_BASE), styles


def strip_machine_paths(folder: Path, root: Path) -> None:
    """Component configs lose `_name_or_path`; absolute paths in the JSON records become relative to `root`."""
    for path in sorted(folder.rglob("*.json")):
        data = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(data, dict) and "_name_or_path" in data:
            del data["_name_or_path"]
        atomic_write_text(path, json.dumps(provenance.relative_paths(data, root), indent=1, sort_keys=True) + "\n")


def check_same_latent_space(base_vae: Any, decoder_vae: Any, decoder: Path) -> None:
    """A clear error unless the style decoder's encoder, quant_conv and latent scale are the base autoencoder's."""
    differ = latent_space_differences(base_vae, decoder_vae)
    if differ:
        raise ValueError(
            f"assemble: expected the style decoder {decoder} to keep the base's latent space (its encoder, "
            f"quant_conv and scaling_factor; train_autoencoder.py --init_from <the base's vae> --train_decoder_only), "
            f"got {len(differ)} that differ (first: {differ[:3]})"
        )


def write_style_base(image_unet: Path, target: Path, decoder: Path | None = None) -> None:
    """The SD-layout folder re-saved as a `StableDiffusionImg2ImgPipeline` folder at `target` (its `vae` the
    style decoder's, `decoder`, when given)."""
    from diffusers import AutoencoderKL, StableDiffusionImg2ImgPipeline

    base = StableDiffusionImg2ImgPipeline.from_pretrained(
        image_unet, safety_checker=None, requires_safety_checker=False, local_files_only=True
    )
    if decoder is not None:
        vae = AutoencoderKL.from_pretrained(decoder, local_files_only=True)
        check_same_latent_space(base.vae, vae, decoder)
        base.register_modules(vae=vae)
    base.save_pretrained(target, safe_serialization=True)
    shutil.copy2(image_unet / "training.json", target / "training.json")
    if decoder is not None and (decoder / "training.json").is_file():
        shutil.copy2(decoder / "training.json", target / "vae" / "training.json")


def write_style(final: Path, target: Path) -> None:
    """A style LoRA stage's final/ (LoRA, style.json, training.json) copied to `target`."""
    for name in (LORA_FILE, STYLE_FILE):
        if not (final / name).is_file():
            raise ValueError(f"{final}: expected a train_style_lora.py final/ folder with {name}, got none")
    target.mkdir(parents=True, exist_ok=True)
    for name in (LORA_FILE, STYLE_FILE, "training.json"):
        if (final / name).is_file():
            shutil.copy2(final / name, target / name)
            (target / name).chmod(0o644)  # save_lora_weights leaves its file 0600


def add_styles(
    folder: Path, base: Path | None, styles: dict[str, Path], root: Path, decoder: Path | None = None
) -> None:
    """Write the img2img base (with the style decoder, if any) and the style LoRAs into the pipeline folder `folder`
    (replacing any there)."""
    if (styles or decoder is not None) and base is None:
        raise ValueError(
            f"assemble: expected a {STYLE_BASE!r} entry for the styles {sorted(styles)} and the style decoder, "
            "got none"
        )
    if base is not None:
        shutil.rmtree(folder / STYLE_BASE, ignore_errors=True)
        write_style_base(base, folder / STYLE_BASE, decoder)
        strip_machine_paths(folder / STYLE_BASE, root)
    for name, final in styles.items():
        shutil.rmtree(folder / STYLES / name, ignore_errors=True)
        write_style(final, folder / STYLES / name)
        strip_machine_paths(folder / STYLES / name, root)


def decoder_lines(folder: Path) -> list[str]:
    """The card's sentence on the style base's own decoder, when `style_base/vae` records one ([] otherwise)."""
    record = folder / STYLE_BASE / "vae" / "training.json"
    if not record.is_file():
        return []
    training = json.loads(record.read_text(encoding="utf-8"))
    styles = training.get("args", {}).get("style_copies") or []
    if not styles:
        return []
    return [
        "",
        f"`{STYLE_BASE}/vae` is the first-frame autoencoder with its decoder fine-tuned for {training.get('steps', '?')}"
        f" steps on the train frames and the same frames through {', '.join(styles)} (`train_autoencoder.py "
        "--train_decoder_only --style_copies`): the encoder, and so the latent space the LoRAs and the video stage "
        "read, is the first frame's own, and a styled video decodes with it too (`pipelines/style_decoding.py`).",
    ]


def style_card(folder: Path) -> list[str]:
    """The model card's "Styles" section from the folder's `styles/*/style.json` and `training.json` ([] if none)."""
    root = folder / STYLES
    names = sorted(p.name for p in root.iterdir() if (p / LORA_FILE).is_file()) if root.is_dir() else []
    if not names:
        return []
    lines = [
        "## Styles",
        "",
        f"The optional first-frame style step (Dissertation Sec. 6.2): `{STYLE_BASE}/` is the recipe's image U-Net with",
        "the first-frame autoencoder and the text encoder as a diffusers `StableDiffusionImg2ImgPipeline` (no safety",
        f"checker), and each `{STYLES}/NAME/` a LoRA for it (`{LORA_FILE}`, diffusers' `save_lora_weights` format) with",
        f"its `{STYLE_FILE}`. Use one with `smoke-video generate --style NAME` or `pipe(..., style=NAME)`. Each was",
        "trained by `train_style_lora.py --procedural_style NAME` on this project's own train renders (as many as the",
        "table says) passed through the style's image function (`sim/procedural_style.py`), so no outside art is in",
        "them.",
        *decoder_lines(folder),
        "",
        "| style | trigger | made from | LoRA | steps | size | final validation (val first frames) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in names:
        record = json.loads((root / name / STYLE_FILE).read_text(encoding="utf-8"))
        training: dict[str, Any] = {}
        if (root / name / "training.json").is_file():
            training = json.loads((root / name / "training.json").read_text(encoding="utf-8"))
        args = training.get("args", {})
        metrics = training.get("final_metrics", {})
        shown = ", ".join(
            f"{k} {metrics[k]:.2f}"
            for k in ("style_psnr", "style_psnr_lora_off", "style_psnr_unstyled")
            if k in metrics
        )
        size = os.path.getsize(root / name / LORA_FILE) / 1024
        made = f"{args.get('num_style_images', '?')} styled train frames: {record.get('description') or '-'}"
        lora = f"rank {record.get('rank')} on {', '.join(record.get('lora_targets', []))}"
        lines.append(
            f"| {name} | `{record.get('trigger')}` | {made} | {lora} | {training.get('steps', '?')} | "
            f"{size:.0f} KiB | {shown or '-'} (img2img strength {record.get('strength')}) |"
        )
    lines.append("")
    return lines
