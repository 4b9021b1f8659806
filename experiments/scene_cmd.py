"""``audible-shapes scene`` and ``audible-shapes scenarios``: simulate a scene and write its clip."""

from __future__ import annotations

import sys
from pathlib import Path

from synth.physics.scenes import TRANSFER_TIERS, load_scene, scenario_names

__all__ = ["register"]


def _cmd_scenarios(args) -> int:
    for name in scenario_names():
        scene = load_scene(name)
        what = f"{scene.sample.count} sampled" if scene.sample else f"{len(scene.objects)} listed"
        print(f"{name:<26} {scene.framework:<20} {what:<12} {scene.description}")
    return 0


def _cmd_scene(args) -> int:
    from synth.dataset.clip import synthesize_clip, write_clip

    scene = load_scene(args.scene, preset=args.preset)
    out = Path(args.output)
    clip = synthesize_clip(scene, seed=args.seed, transfer=args.transfer)
    if not args.video:
        write_clip(clip, out)
    else:
        import shutil
        import tempfile

        from synth.dataset.clip import render_clip_video

        out.parent.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(prefix=f".{out.name}.video.", dir=out.parent))
        try:
            from synth.presets import load_preset

            video_knobs = load_preset(args.preset or scene.preset or "default")
            video = render_clip_video(clip, scratch / "video.mp4", appearance=args.appearance,
                                      fps=video_knobs.video_fps, resolution=video_knobs.video_resolution)
            write_clip(clip, out, extra_files={"video.mp4": video})
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    hit = sum(1 for o in clip.objects if o.n_impacts)
    timing = ", ".join(f"{k} {v:.2f} s" for k, v in clip.timings_s.items())
    print(f"wrote {out}: {clip.duration_s:.2f} s, {len(clip.events)} impacts on {hit}/{len(clip.objects)} objects "
          f"({timing})", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("scenarios", help="list the bundled scenarios")
    p.set_defaults(func=_cmd_scenarios)

    p = subparsers.add_parser("scene", help="simulate a scene and write audio.wav, labels.json (and video.mp4)")
    p.add_argument("scene", help="a scene YAML file or the name of a bundled scenario (see `audible-shapes scenarios`)")
    p.add_argument("-o", "--output", required=True, help="output folder (replaced atomically when complete)")
    p.add_argument("--seed", type=int, default=0, help="seed for sampled objects and placements (default 0)")
    p.add_argument("--transfer", choices=TRANSFER_TIERS, default=None, help="acoustic transfer tier (default: the scene's)")
    p.add_argument("--preset", default=None,
                   help="fidelity preset (fast, default, accurate or a YAML): replaces the scene's knobs")
    p.add_argument("--video", action="store_true", help="also render video.mp4 (the preset's fps and size; default 30 fps, 224x224)")
    p.add_argument("--appearance", choices=("textured", "textureless", "silhouette"), default="textured",
                   help="video appearance (with --video)")
    p.set_defaults(func=_cmd_scene)
