"""A generated folder as WebDataset tar shards, for clusters (``audible-shapes export DIR --format webdataset``).

A folder of small files per clip (:mod:`.generate`) does not stream well to many machines.  The export packs
it into tar shards of a fixed number of clips, in index order, in the WebDataset layout (one sample = the
members that share a key; the key is the clip id)::

    OUT/shard-000000.tar      clip_000000.wav  clip_000000.labels.json  clip_000000.record.json
                              [clip_000000.frames.npz]  [clip_000000.mp4]   clip_000001.wav ...
    OUT/shards.json           the index: format, source, shard size, and per shard its clips and sha256

``.wav`` and ``.labels.json`` are the clip's own files, ``.record.json`` its line of ``manifest.jsonl`` (index,
id, scene seed, objects: what the training split and checks read), ``.frames.npz`` / ``.mp4`` the frames and
video when the folder has them (``include_video``).  The tar headers carry no time stamp, owner or mode of
the machine (mtime 0, uid/gid 0, mode 0644), so the same folder gives the same bytes.  Each shard is written
under a temporary name and renamed; a rerun keeps every shard whose clips and checksum match (resumable).
Read them with :class:`av_models.data.ShardClips` (WebDataset's loader) or any tar reader.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from pathlib import Path
from typing import Any

from ..cache import atomic_write_bytes
from ..errors import ConfigError
from .generate import read_manifest

__all__ = ["SHARD_FORMAT", "SHARD_INDEX", "export_webdataset", "read_shard_index"]

SHARD_FORMAT = "audible-shapes.webdataset"
SHARD_INDEX = "shards.json"
_FORMAT_VERSION = 1


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime, info.uid, info.gid, info.uname, info.gname, info.mode = 0, 0, 0, "", "", 0o644
    tar.addfile(info, io.BytesIO(data))


def _members(root: Path, record: dict[str, Any], include_video: bool) -> list[tuple[str, bytes]]:
    folder = root / record["path"]
    key = str(record["id"])
    files = [("wav", "audio.wav"), ("labels.json", "labels.json")]
    if include_video:
        files += [("frames.npz", "frames.npz"), ("mp4", "video.mp4")]
    members = []
    for suffix, name in files:
        path = folder / name
        if not path.is_file():
            if suffix in ("wav", "labels.json"):
                raise ConfigError(f"{root}: clip {record['index']} ({record['path']}) lacks {name}: the folder is "
                                  f"incomplete (rerun its generate command to finish it)")
            continue
        members.append((f"{key}.{suffix}", path.read_bytes()))
    members.insert(2, (f"{key}.record.json", json.dumps(record, sort_keys=True).encode()))
    return members


def read_shard_index(root: str | Path) -> dict[str, Any]:
    """The ``shards.json`` of an export, checked; ConfigError when it is missing or not an export's."""
    path = Path(root) / SHARD_INDEX
    if not path.is_file():
        raise ConfigError(f"{root} has no {SHARD_INDEX}: not a webdataset export (make one with "
                          f"'audible-shapes export DIR --format webdataset -o {root}')")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: invalid JSON ({exc})") from None
    if not isinstance(index, dict) or index.get("format") != SHARD_FORMAT:
        raise ConfigError(f"{path}: not an {SHARD_FORMAT} index")
    if index.get("version") != _FORMAT_VERSION:
        raise ConfigError(f"{path}: format version {index.get('version')!r}; this version reads {_FORMAT_VERSION}")
    return index


def export_webdataset(source: str | Path, out_dir: str | Path, *, shard_size: int = 1000, include_video: bool = True,
                      progress: bool = False) -> dict[str, Any]:
    """Pack the generated folder ``source`` into tar shards of ``shard_size`` clips under ``out_dir``.

    Returns the index written to ``out_dir/shards.json``.

    Raises
    ------
    ConfigError
        ``source`` is not a generated folder or is incomplete, ``shard_size`` < 1, or ``out_dir`` is ``source``.
    """
    from tqdm.auto import tqdm

    if isinstance(shard_size, bool) or not isinstance(shard_size, int) or shard_size < 1:
        raise ConfigError(f"'shard_size' must be an integer >= 1; got {shard_size!r}")
    root, out = Path(source), Path(out_dir)
    if out.resolve() == root.resolve():
        raise ConfigError(f"the shards must go to another folder than the clips ({out})")
    records = read_manifest(root)
    if not records:
        raise ConfigError(f"{root}: the manifest lists no clip")
    out.mkdir(parents=True, exist_ok=True)
    groups = [records[k:k + shard_size] for k in range(0, len(records), shard_size)]
    old = {}
    if (out / SHARD_INDEX).is_file():
        try:
            old = {s["name"]: s for s in read_shard_index(out)["shards"]}
        except (ConfigError, KeyError, TypeError):
            old = {}
    shards = []
    for number, group in enumerate(tqdm(groups, desc="shards", unit="shard", disable=not progress)):
        name = f"shard-{number:06d}.tar"
        ids = [str(r["id"]) for r in group]
        path = out / name
        previous = old.get(name)
        if (previous is not None and previous.get("clips") == ids and previous.get("include_video") == include_video
                and path.is_file() and _sha256(path) == previous.get("sha256")):
            shards.append(previous)
            continue
        scratch = path.with_name(f".{name}.{os.getpid()}.tmp")
        try:
            with tarfile.open(scratch, "w", format=tarfile.USTAR_FORMAT) as tar:
                for record in group:
                    for member, data in _members(root, record, include_video):
                        _add(tar, member, data)
            os.replace(scratch, path)
        except BaseException:
            scratch.unlink(missing_ok=True)
            raise
        shards.append({"name": name, "clips": ids, "indices": [int(r["index"]) for r in group],
                       "seeds": [int(r["seed"]) for r in group], "include_video": include_video,
                       "sha256": _sha256(path)})
    for stale in sorted(out.glob("shard-*.tar")):
        if stale.name not in {s["name"] for s in shards}:
            stale.unlink()
    index = {"format": SHARD_FORMAT, "version": _FORMAT_VERSION, "source": str(root.resolve()),
             "shard_size": shard_size, "n_clips": len(records), "shards": shards}
    atomic_write_bytes(out / SHARD_INDEX, (json.dumps(index, indent=1) + "\n").encode())
    return index
