"""On-disk layout of a built dataset, shared by the builder and the reader (which must not import the builder).

ROOT/config.json       the resolved DatasetConfig
ROOT/manifest.jsonl    one line per complete scene: MANIFEST_KEYS of its scene.json, plus `files`
ROOT/scenes/NAME/      one scene's files (`smoke_video.sim.scene_files`)
"""

from __future__ import annotations


MANIFEST = "manifest.jsonl"
CONFIG_JSON = "config.json"
SPLITS = ("train", "val", "test")
# scene.json keys copied into each manifest line (plus `files`, with scene.json's own checksum).
MANIFEST_KEYS = (
    "scene",
    "index",
    "split",
    "seed",
    "prompt",
    "n_frames",
    "height",
    "width",
    "pair_frames",
    "psi_abs_max",
)
