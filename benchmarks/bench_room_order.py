"""What does the recording chain's ShoeBox room cost, and what does a lower image-source order change? (not a test)

    .venv/bin/python benchmarks/bench_room_order.py [--chain realistic] [--rooms 40] [--orders 30 20 12 8 4]

The chain's ``room.max_order`` caps the image-source order that pyroomacoustics' inverse Sabine formula asks for.
For ``--rooms`` ShoeBox rooms drawn as the chain draws them (``synth.sound.chain._draw_room``, seeded; the chain's
real impulse responses are left out), at the networks' 22,050 Hz, it builds each impulse response at every order in
``--orders`` (the first is the reference: the chain's own ``max_order``), one thread, and reports per order: the
median and mean time per impulse response and the mean's ratio to the reference's (same run); in how many rooms
the cap set the order;
and, against the reference, the median and worst relative error of the reverberation time (T20 extrapolated to 60
dB, ``pyroomacoustics.experimental.measure_rt60``) and of the impulse response's energy after its direct path (dB).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from synth.sound.chain import _draw_room, load_chain_config, shoebox_impulse_response

SAMPLE_RATE_HZ = 22_050


def _late_energy_db(h: np.ndarray) -> float:
    start = int(np.argmax(np.abs(h))) + int(0.0025 * SAMPLE_RATE_HZ)
    return 10.0 * np.log10(float(np.sum(h[start:] ** 2)) + 1e-30)


def main() -> None:
    from pyroomacoustics.experimental import measure_rt60

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chain", default="realistic")
    parser.add_argument("--rooms", type=int, default=40)
    parser.add_argument("--orders", type=int, nargs="+", default=[30, 20, 12, 8, 4])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    lever = load_chain_config(args.chain).room
    if lever is None:
        parser.error(f"chain {args.chain!r} has no room")
    rng = np.random.default_rng(args.seed)
    rooms = []
    while len(rooms) < args.rooms:
        params = _draw_room(lever, rng)
        if params["kind"] == "shoebox":
            rooms.append(params)
    results = {order: {"seconds": [], "rt60": [], "energy_db": [], "capped": 0} for order in args.orders}
    for params in rooms:
        for order in args.orders:
            start = time.perf_counter()
            h, info = shoebox_impulse_response(room_m=params["room_m"], source_m=params["source_m"],
                                               mic_m=params["mic_m"], rt60_s=params["rt60_s"],
                                               sample_rate_hz=SAMPLE_RATE_HZ, max_order=order)
            results[order]["seconds"].append(time.perf_counter() - start)
            results[order]["rt60"].append(float(measure_rt60(h, fs=SAMPLE_RATE_HZ, decay_db=20)))
            results[order]["energy_db"].append(_late_energy_db(h))
            results[order]["capped"] += int(info["image_order"] == order)
    reference = args.orders[0]
    ref = results[reference]
    print(f"{len(rooms)} ShoeBox rooms of chain '{args.chain}' (seed {args.seed}), {SAMPLE_RATE_HZ} Hz; reference: "
          f"max_order {reference}; drawn RT60 {min(p['rt60_s'] for p in rooms):.2f}-{max(p['rt60_s'] for p in rooms):.2f} s\n")
    ref_mean = float(np.mean(ref["seconds"]))
    print("| max_order | rooms capped | time, median / mean (ms) | mean against the reference | RT60 error, median / "
          "worst (%) | late energy error, median / worst (dB) |\n|---:|---:|---:|---:|---:|---:|")
    for order in args.orders:
        r = results[order]
        rt_err = 100.0 * np.abs(np.array(r["rt60"]) / np.array(ref["rt60"]) - 1.0)
        en_err = np.abs(np.array(r["energy_db"]) - np.array(ref["energy_db"]))
        median, mean = float(np.median(r["seconds"])), float(np.mean(r["seconds"]))
        print(f"| {order} | {r['capped']} of {len(rooms)} | {1e3 * median:.1f} / {1e3 * mean:.1f} | "
              f"{ref_mean / mean:.2f}x faster | "
              f"{np.median(rt_err):.1f} / {np.max(rt_err):.1f} | {np.median(en_err):.2f} / {np.max(en_err):.2f} |")


if __name__ == "__main__":
    main()
