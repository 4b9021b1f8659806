"""Stage 5, dataset: one clip from a scene, and datasets of clips (local processes or Ray)."""

from __future__ import annotations

from .clip import (  # noqa: F401
    ObjectLabel,
    Clip,
    synthesize_clip,
    write_clip,
    SPEED_OF_SOUND_M_S,
    ATTRIBUTE_NAMES,
)
from .generate import (  # noqa: F401
    DatasetConfig,
    load_dataset_config,
    dataset_scenarios,
    clip_spec,
    clip_id,
    generate_clip,
    clip_record,
    generate_dataset,
    read_manifest,
    summarize,
    DATASET_DIR,
)

__all__ = [
    "ObjectLabel",
    "Clip",
    "synthesize_clip",
    "write_clip",
    "SPEED_OF_SOUND_M_S",
    "ATTRIBUTE_NAMES",
    "DatasetConfig",
    "load_dataset_config",
    "dataset_scenarios",
    "clip_spec",
    "clip_id",
    "generate_clip",
    "clip_record",
    "generate_dataset",
    "read_manifest",
    "summarize",
    "DATASET_DIR",
]
