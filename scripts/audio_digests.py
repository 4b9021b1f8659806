"""Audio bytes of a fixed set of clips, recorded once and compared later: a refactoring that must not change
what the generator hears (a module move, a helper shared) checks itself with it.

    .venv/bin/python scripts/audio_digests.py --check    # generate the clips again, compare with the record
    .venv/bin/python scripts/audio_digests.py --record   # after an intended change of the audio

It generates 20 ``sound20k`` and 20 ``ci_single`` clips (seed 5, audio only) into a temporary folder, hashes
each clip's ``audio.wav`` (SHA-256) and compares with ``scripts/audio_digests.json``. Minutes with cold caches.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

RECORD = Path(__file__).with_name("audio_digests.json")
RECIPES = (("sound20k", 20), ("ci_single", 20))
SEED = 5


def digests(root: Path) -> dict[str, dict[str, str]]:
    out = {}
    for recipe, n in RECIPES:
        folder = root / recipe
        subprocess.run([sys.executable, "-m", "experiments.cli", "generate", recipe, "--n", str(n), "--seed", str(SEED),
                        "--no-video", "--workers", "2", "-o", str(folder)], check=True, stdout=subprocess.DEVNULL)
        out[recipe] = {clip.name: hashlib.sha256((clip / "audio.wav").read_bytes()).hexdigest()
                       for clip in sorted(folder.glob("clip_*"))}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="compare with scripts/audio_digests.json")
    mode.add_argument("--record", action="store_true", help="write scripts/audio_digests.json")
    parser.add_argument("--from-folder", type=Path, help="hash existing generated folders ROOT/<recipe> instead")
    args = parser.parse_args(argv)
    if args.from_folder:
        found = {recipe: {clip.name: hashlib.sha256((clip / "audio.wav").read_bytes()).hexdigest()
                          for clip in sorted((args.from_folder / recipe).glob("clip_*"))} for recipe, _ in RECIPES}
    else:
        with tempfile.TemporaryDirectory() as tmp:
            found = digests(Path(tmp))
    if args.record:
        RECORD.write_text(json.dumps(found, indent=1, sort_keys=True) + "\n")
        print(f"recorded {sum(map(len, found.values()))} digests in {RECORD}")
        return 0
    recorded = json.loads(RECORD.read_text())
    differ = [f"{recipe}/{clip}" for recipe in recorded for clip in recorded[recipe]
              if found.get(recipe, {}).get(clip) != recorded[recipe][clip]]
    total = sum(map(len, recorded.values()))
    if differ:
        print(f"{len(differ)} of {total} clips differ from the record: {', '.join(differ)}")
        return 1
    print(f"all {total} clips have the recorded audio bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
