"""What does drawing the recording chain every epoch cost a CPU epoch? (not a test)

    .venv/bin/python -m experiments.chain_epochs_bench [--config transfer_audio] [--n-clips 1500] [--epochs 2]

``data.chain_draws: per_epoch`` keeps the training clips dry in memory and hears them through a new chain draw
every epoch, in the data workers. This trains the same config twice in one process, with one chain draw per
clip and with a draw per epoch, and reports the mean time of the epochs after the first (the first epoch is
the per-clip draw both ways, so only later epochs pay the chain).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

from experiments.train import load_train_config, train


def run(config_name: str, n_clips: int, epochs: int, workers: int) -> list[dict]:
    rows = []
    for draws in ("per_clip", "per_epoch"):
        config = load_train_config(config_name, **{"data.n_clips": n_clips, "optim.epochs": epochs,
                                                   "data.chain_draws": draws, "data.num_workers": workers})
        with tempfile.TemporaryDirectory(prefix="bench-chain-") as out:
            metrics = train(config, Path(out), show_progress=False)
        later = [h["epoch_s"] for h in metrics["history"][1:]]
        rows.append({"chain_draws": draws, "n_train": metrics["n_train"], "epoch_s": sum(later) / len(later)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="transfer_audio")
    parser.add_argument("--n-clips", type=int, default=1500)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("-o", "--output", default="out/chain_epochs_bench")
    args = parser.parse_args()
    if args.epochs < 2:
        parser.error("--epochs must be at least 2 (the first epoch is the per-clip draw both ways)")
    warnings.simplefilter("ignore")
    rows = run(args.config, args.n_clips, args.epochs, args.workers)
    base = rows[0]["epoch_s"]
    print(f"{args.config}, {rows[0]['n_train']} training clips, {args.workers} workers: epochs 2-{args.epochs}")
    print("| chain_draws | epoch (s) | ms per clip | against per_clip |\n|---|---:|---:|---:|")
    for row in rows:
        print(f"| {row['chain_draws']} | {row['epoch_s']:.1f} | {1e3 * row['epoch_s'] / row['n_train']:.1f} | "
              f"{row['epoch_s'] / base:.2f}× |")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
