"""`minarm report`'s page in a real browser: headless Chromium loads report.html, and every
figure decodes (the page says so) and is drawn (the screenshot shows it)."""

import io
import json

import numpy as np
import pytest
from matplotlib.image import imread

from minarm_mj.cli import main
from tests.minarm_mj.browser import Chromium


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """`minarm train` runs (two learners, two seeds) and `minarm report` on them, by CLI."""
    root = tmp_path_factory.mktemp("report-runs")
    for agent in ("factored", "q_learning"):
        for seed in range(2):
            argv = ["train", "--backend", "logic", "--agent", agent, "--actions", "120"]
            argv += ["--seed", str(seed), "--no-plots", "--out", str(root / f"{agent}-{seed}")]
            assert main(argv) == 0
    return root


def test_every_figure_of_the_report_loads_in_chromium(report, tmp_path, capsys):
    capsys.readouterr()
    assert main(["report", str(report), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    browser = Chromium(tmp_path / "profile")
    try:
        browser.open(f"file://{written['html']}")
        images = browser.evaluate(
            "Array.from(document.images).map(i => {const r = i.getBoundingClientRect();"
            " return {alt: i.alt, complete: i.complete, w: i.naturalWidth, h: i.naturalHeight,"
            " box: [r.left + scrollX, r.top + scrollY, r.width, r.height]};})"
        )
        title = browser.evaluate("document.title")
        shot = imread(io.BytesIO(browser.screenshot()))
    finally:
        browser.close()
    assert title and len(images) == len(written["figures"]) >= 3
    for image in images:  # decoded by the browser, at their own size
        assert image["complete"] and image["w"] > 100 and image["h"] > 100, image
    for image in images:  # and drawn: the screenshot has a figure, not a blank, where each is
        left, top, width, height = (round(v) for v in image["box"])
        assert width > 100 and height > 50, image
        region = shot[top : top + height, left : left + width, :3]
        assert region.shape[:2] == (height, width), (image, shot.shape)
        assert region.std() > 0.05 and (region.mean(axis=2) < 0.5).mean() > 0.005, image["alt"]
    assert np.isfinite(shot).all()
