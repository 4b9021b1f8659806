"""``audible-shapes report``: one self-contained HTML page with every experiment's results.

It collects ``results.md`` of each folder under ``--results`` (default ``experiments/results/``) and of
the extra folders given with ``--include`` (e.g. ``docs/bench``), turns the Markdown into HTML
(python-markdown, tables extension), inlines every image as a data URI and adds audio players: a
few clips synthesized on the spot (the ``ci_single`` recipe) next to real FluidR3 recordings of
the three real classes.  Nothing is fetched from the network; the page opens from disk.

The page checks itself when loaded: a script records whether every image decoded and every audio
element loaded its metadata, and any script error, into ``<pre id="selfcheck">`` as JSON (what
the browser test reads).  ``--screenshot PNG`` renders the page with headless Chromium and saves a
screenshot.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["build_report", "audio_samples", "chromium_path", "browser_check", "register"]

SELF_CHECK = """
<script>
(function () {
  var errors = [];
  window.addEventListener('error', function (e) { errors.push(String(e.message || e)); });
  function finish() {
    var images = Array.prototype.slice.call(document.images);
    var audios = Array.prototype.slice.call(document.querySelectorAll('audio'));
    var result = {
      images: images.length,
      images_failed: images.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                           .map(function (i) { return i.alt || i.src.slice(0, 40); }),
      audio: audios.length,
      audio_failed: audios.filter(function (a) { return a.error || a.readyState < 1 || !(a.duration > 0); })
                          .map(function (a) { return a.title; }),
      errors: errors
    };
    document.getElementById('selfcheck').textContent = JSON.stringify(result);
  }
  window.addEventListener('load', function () {
    var audios = Array.prototype.slice.call(document.querySelectorAll('audio'));
    var pending = audios.filter(function (a) { return a.readyState < 1 && !a.error; });
    if (!pending.length) { finish(); return; }
    var left = pending.length;
    pending.forEach(function (a) {
      var done = function () { left -= 1; if (left === 0) { finish(); } };
      a.addEventListener('loadedmetadata', done, {once: true});
      a.addEventListener('error', done, {once: true});
    });
    setTimeout(finish, 4000);
  });
})();
</script>
"""

STYLE = """
<style>
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5em 0; }
section { border-top: 2px solid #ddd; margin-top: 2em; }
.clips { display: grid; grid-template-columns: repeat(auto-fill, minmax(320px, 1fr)); gap: 0.6em; }
.clip { border: 1px solid #ddd; padding: 0.5em; border-radius: 4px; }
#selfcheck { color: #888; font-size: 0.7em; }
</style>
"""


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode()}"


def _wav_bytes(samples: np.ndarray, sample_rate_hz: int) -> bytes:
    import soundfile

    from synth.sound.audio import normalize_peak

    normalized, _ = normalize_peak(np.asarray(samples, dtype=np.float32))
    buffer = io.BytesIO()
    soundfile.write(buffer, normalized, sample_rate_hz, format="WAV", subtype="PCM_16")
    return buffer.getvalue()


def audio_samples(n_synthetic: int = 3, *, soundfont_path: str | Path | None = None,
                  max_seconds: float = 2.0) -> list[dict]:
    """``[{'title', 'kind': 'synthesized'|'real', 'wav': bytes}]``: clips of the ``ci_single`` recipe
    and one FluidR3 recording per real class (none when the SoundFont is missing)."""
    from scipy.signal import resample_poly

    from synth.dataset.generate import generate_clip, load_dataset_config

    rate = 22_050
    out = []
    config = load_dataset_config("ci_single")
    for index in range(n_synthetic):
        clip = generate_clip(config, 0, index, video=False)
        g = np.gcd(clip.sample_rate_hz, rate)
        samples = resample_poly(clip.audio.astype(np.float64), rate // g, clip.sample_rate_hz // g)
        obj = clip.objects[0]
        out.append({"title": f"synthesized: {obj.material} {obj.shape} ({clip.scenario})", "kind": "synthesized",
                    "wav": _wav_bytes(samples, rate)})
    from recordings.realdata import FLUIDR3_DEFAULT_PATH, fluidr3_benchmark, read_clip_audio

    font = Path(soundfont_path or FLUIDR3_DEFAULT_PATH)
    if font.is_file():
        with tempfile.TemporaryDirectory() as scratch:
            report = fluidr3_benchmark(scratch, soundfont_path=font)
            seen = set()
            for clip in report.clips:
                if clip.label in seen or clip.group not in ("xylophone", "agogo", "toms", "glockenspiel"):
                    continue
                seen.add(clip.label)
                samples, clip_rate = read_clip_audio(clip, sample_rate_hz=rate)
                samples = samples[: int(max_seconds * rate)]
                out.append({"title": f"real (FluidR3): {clip.label}, {clip.group}", "kind": "real",
                            "wav": _wav_bytes(samples, clip_rate)})
    return out


def _section_html(folder: Path) -> str:
    """``folder/results.md`` (or a bench folder's ``bench.md`` followed by its plots) as HTML, images inlined."""
    import markdown

    if (folder / "results.md").is_file():
        text = (folder / "results.md").read_text(encoding="utf-8")
    else:
        text = (folder / "bench.md").read_text(encoding="utf-8") + "\n" + "".join(
            f"![{p.name}]({p.name})\n" for p in sorted(folder.glob("*.png")))

    def inline(match: re.Match) -> str:
        alt, target = match.group(1), match.group(2)
        path = folder / target
        if target.startswith(("data:", "http:", "https:")) or not path.is_file():
            return match.group(0)
        return f"![{alt}]({_data_uri(path.read_bytes(), 'image/png')})"

    text = re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)", inline, text)
    return f'<section id="{html.escape(folder.name)}">\n' + markdown.markdown(text, extensions=["tables"]) + "\n</section>"


def build_report(results_dir: str | Path = "experiments/results", out_path: str | Path | None = None, *,
                 include: Sequence[str | Path] = (), audio: bool = True, soundfont_path: str | Path | None = None) -> Path:
    """Write the HTML report (default ``<results_dir>/report.html``) atomically; returns its path."""
    from synth.cache import atomic_write_bytes

    results = Path(results_dir)
    folders = sorted(p for p in results.iterdir() if (p / "results.md").is_file()) if results.is_dir() else []
    for extra in include:
        extra = Path(extra)
        if not (extra / "results.md").is_file() and not (extra / "bench.md").is_file():
            raise FileNotFoundError(f"argument --include: {extra} has no results.md or bench.md")
        folders.append(extra)
    if not folders and not audio:
        raise FileNotFoundError(f"argument --results: no results.md under {results} (run `audible-shapes experiment ...`)")
    sections = [_section_html(folder) for folder in folders]
    clips_html = ""
    if audio:
        players = [f'<div class="clip"><div>{html.escape(c["title"])}</div>'
                   f'<audio controls preload="metadata" title="{html.escape(c["title"])}" '
                   f'src="{_data_uri(c["wav"], "audio/wav")}"></audio></div>'
                   for c in audio_samples(soundfont_path=soundfont_path)]
        clips_html = ('<section id="listen"><h1>Listen: synthesized and real</h1>'
                      '<p>Synthesized clips of the <code>ci_single</code> recipe (peak-normalized, 22.05 kHz) '
                      'next to real FluidR3 recordings of the transfer benchmark\'s classes.</p>'
                      f'<div class="clips">{"".join(players)}</div></section>')
    toc = "".join(f'<li><a href="#{html.escape(f.name)}">{html.escape(f.name)}</a></li>' for f in folders)
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>audible-shapes results</title>"
            f"{STYLE}</head><body><h1>audible-shapes: results</h1><ul>{toc}"
            + ('<li><a href="#listen">listen</a></li>' if audio else "") + "</ul>"
            + "\n".join(sections) + clips_html + '<pre id="selfcheck">pending</pre>' + SELF_CHECK + "</body></html>\n")
    out = Path(out_path) if out_path is not None else results / "report.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, page.encode("utf-8"))
    return out


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _chromium(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    browser = chromium_path()
    if browser is None:
        raise FileNotFoundError("headless Chromium is not installed (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory() as profile:
        command = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                   "--no-first-run", "--mute-audio", f"--user-data-dir={profile}", "--enable-logging=stderr",
                   "--v=0", "--virtual-time-budget=15000", *args]
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)


def browser_check(page: str | Path, *, screenshot: str | Path | None = None, timeout_s: float = 120.0) -> dict:
    """Load ``page`` from disk in headless Chromium; returns the page's self-check JSON plus
    ``console_errors`` (console lines of level error) and writes ``screenshot`` (PNG) when given."""
    url = Path(page).resolve().as_uri()
    done = _chromium(["--dump-dom", url], timeout_s)
    match = re.search(r'<pre id="selfcheck">(.*?)</pre>', done.stdout, flags=re.S)
    if match is None:
        raise RuntimeError(f"Chromium did not render {page} (exit {done.returncode}): {done.stderr[-2000:]}")
    text = html.unescape(match.group(1))
    if text == "pending":
        raise RuntimeError(f"the self-check of {page} never ran (scripts blocked or too slow)")
    check = json.loads(text)
    check["console_errors"] = [line for line in done.stderr.splitlines()
                               if "CONSOLE" in line and ("ERROR" in line.split("CONSOLE")[0] or "Uncaught" in line)]
    if screenshot is not None:
        shot = Path(screenshot).resolve()
        shot.parent.mkdir(parents=True, exist_ok=True)
        _chromium([f"--screenshot={shot}", "--window-size=1280,2400", "--hide-scrollbars", url], timeout_s)
        if not shot.is_file():
            raise RuntimeError(f"Chromium wrote no screenshot to {shot}")
    return check


def _cmd_report(args) -> int:
    page = build_report(args.results, args.output, include=args.include, audio=not args.no_audio)
    print(f"wrote {page}", file=sys.stderr)
    if args.screenshot:
        check = browser_check(page, screenshot=args.screenshot)
        print(f"screenshot {args.screenshot}; self-check {json.dumps(check)}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="collect the experiments' results into one self-contained HTML page")
    p.add_argument("--results", default="experiments/results", help="folder of experiment results (default "
                                                                     "experiments/results)")
    p.add_argument("--include", action="append", default=[], metavar="DIR",
                   help="another folder with results.md or bench.md (e.g. docs/bench); repeatable")
    p.add_argument("-o", "--output", default=None, help="the HTML file (default RESULTS/report.html)")
    p.add_argument("--no-audio", action="store_true", help="leave out the audio players")
    p.add_argument("--screenshot", default=None, metavar="PNG", help="also render it with headless Chromium and save "
                                                                    "a screenshot")
    p.set_defaults(func=_cmd_report)
