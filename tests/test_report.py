"""``audible-shapes report``: a self-contained page that a real browser (headless Chromium) loads cleanly."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pytest

from experiments.report import browser_check, build_report, chromium_path


def _results(tmp_path, *, broken_image: bool = False):
    folder = tmp_path / "results" / "material_recognition"
    folder.mkdir(parents=True)
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(folder / "audio_confusion.png")
    plt.close(fig)
    extra = ""
    if broken_image:
        (folder / "broken.png").write_bytes(b"not a png")
        extra = "![broken](broken.png)\n"
    (folder / "results.md").write_text("# material_recognition (small)\n\n| | Chance | Auditory |\n|---|---:|---:|\n"
                                       "| Measured | 25.0 | 80.0 |\n\n![audio_confusion.png](audio_confusion.png)\n" + extra)
    return tmp_path / "results"


def _require_chromium():
    if chromium_path() is None:
        pytest.fail("headless Chromium is missing: scripts/test.sh installs Debian's chromium package")


def test_report_loads_in_chromium_without_errors(tmp_path):
    _require_chromium()
    page = build_report(_results(tmp_path), tmp_path / "report.html")
    text = page.read_text()
    assert "<table>" in text and "data:image/png;base64," in text and "data:audio/wav;base64," in text
    assert "src=\"audio_confusion.png\"" not in text  # inlined: the page stands alone
    shot = tmp_path / "screenshot.png"
    check = browser_check(page, screenshot=shot)
    assert check["images"] == 1 and check["images_failed"] == []
    assert check["audio"] >= 5 and check["audio_failed"] == []  # 3 synthesized + real wood, metal, membrane
    assert check["errors"] == [] and check["console_errors"] == []
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000


def test_the_browser_check_sees_a_broken_image(tmp_path):
    _require_chromium()
    page = build_report(_results(tmp_path, broken_image=True), tmp_path / "report.html", audio=False)
    check = browser_check(page)
    assert check["images"] == 2 and check["images_failed"] == ["broken"]


def test_report_errors_name_the_argument(tmp_path):
    with pytest.raises(FileNotFoundError, match="--include"):
        build_report(tmp_path, tmp_path / "r.html", include=[tmp_path / "nothing"], audio=False)
    with pytest.raises(FileNotFoundError, match="--results"):
        build_report(tmp_path / "empty", tmp_path / "r.html", audio=False)
