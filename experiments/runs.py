"""The run folder every experiment command writes: a Markdown report, the same results as JSON, the exact
command, and any extra files (plots, the resolved config), each written atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from synth.cache import atomic_write_bytes

__all__ = ["ATTRIBUTE_HEADERS", "MODALITY_LABELS", "write_run_folder"]


#: Column headers of the nine shape attributes (the paper's Tables 1 and 2) and the modalities' names.
ATTRIBUTE_HEADERS = ("Plane", "¬Plane", "Cyl", "Rough", "Emp", "Hole", "Thin", "Sym", "Cubic")
MODALITY_LABELS = {"audio": "Auditory", "visual": "Visual", "av": "A + V"}


def write_run_folder(out: str | Path, *, markdown: str, result: Any, command: str | None = None,
                     files: Mapping[str, bytes] | None = None, stem: str = "results",
                     json_indent: int = 1) -> list[Path]:
    """Write ``STEM.md``, ``STEM.json`` (``result``), ``command.txt`` (when ``command`` is given) and ``files``
    (name -> bytes) into ``out``; return the paths written. An ``out`` that exists and is not a folder is an
    error naming it (``NotADirectoryError``), raised before anything is written."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} exists and is not a folder")
    written = [atomic_write_bytes(out / name, data) for name, data in (files or {}).items()]
    written.append(atomic_write_bytes(out / f"{stem}.md", markdown.encode()))
    written.append(atomic_write_bytes(out / f"{stem}.json", (json.dumps(result, indent=json_indent) + "\n").encode()))
    if command is not None:
        written.append(atomic_write_bytes(out / "command.txt", (command + "\n").encode()))
    return written
