"""`agilepe replay --html`: one self-contained page, checked in a real headless Chromium."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from browser_support import INSTALL_HINT, Browser, find_chromium

from agilepe.cli import main

STEPS = 60
MATCH = ["--pursuer", "scripted:pn", "--evader", "scripted:weave", "--episodes", "2"]
MATCH += ["--set", f"train.env.episode_steps={STEPS}", "--seed", "4"]


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """The replay command's outputs: the HTML page and, beside it, the PNG it still draws."""
    d = tmp_path_factory.mktemp("replay")
    html, png = d / "replay.html", d / "replay.png"
    assert main(["replay", *MATCH, "--html", str(html), "--out", str(png)]) == 0
    return html, png


@pytest.fixture(scope="module")
def browser():
    pytest.importorskip("websocket", reason="websocket-client (requirements.lock) drives Chromium")
    binary = find_chromium()
    if binary is None:
        pytest.skip(f"no Chromium for the headless-browser test: {INSTALL_HINT}")
    with Browser.launch(binary, width=1280, height=1000) as b:
        yield b


def test_the_page_is_one_self_contained_file(pages):
    html, png = pages
    text = html.read_text(encoding="utf-8")
    assert png.stat().st_size > 10_000  # the image replay is still drawn
    assert html.stat().st_size > 3_000_000  # plotly.js itself is in the file
    assert not re.search(r"""<(script|link|img)[^>]+(src|href)=["']?(https?:)?//""", text)
    assert text.count('<script type="application/json" id="figure-') == 2
    assert text.count("<option value=") == 2 and "episode-select" in text


def test_html_alone_draws_no_image(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["replay", *MATCH, "--html", "only.html"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["only.html"]
    assert "only.html (interactive" in capsys.readouterr().out


def test_replay_html_refuses_bad_or_existing_files(pages, tmp_path, capsys):
    html, _ = pages
    assert main(["replay", *MATCH, "--html", str(html)]) == 2
    assert "the file exists; pass --force" in capsys.readouterr().err
    assert main(["replay", *MATCH, "--html", str(tmp_path / "r.txt")]) == 2
    assert "must end in one of .html, .htm" in capsys.readouterr().err
    same = str(tmp_path / "r.html")
    assert main(["replay", *MATCH, "--html", same, "--out", same]) == 2
    assert "must end in one of .png" in capsys.readouterr().err


def _wait(browser, expression: str, timeout: float = 20.0):
    """Poll a JavaScript expression until it is truthy; return its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = browser.evaluate(expression)
        if value or time.monotonic() > deadline:
            return value
        time.sleep(0.1)


def test_page_plays_in_a_headless_browser(pages, browser):
    html, _ = pages
    browser.open(html)
    gd = "document.getElementById('plot-0')"
    browser.evaluate("window.agilepeShow(0).then(() => true)")  # drawn, frames added
    assert browser.errors() == []
    assert browser.evaluate(f"{gd}._transitionData._frames.length") == STEPS
    before = browser.evaluate(f"{gd}._fullLayout.title.text")
    assert "t =  0.02 s" in before
    marker = f"{gd}.data.findIndex(t => t.name === 'drones')"
    start = browser.evaluate(f"Array.from({gd}._fullData[{marker}].x)")

    # Step the slider as a user does: a click on its rail, three quarters along.
    rail = browser.evaluate(
        "(() => { const r = document.querySelector('#episode-0 .slider-rail-touch-rect');"
        " r.scrollIntoView({block: 'center'}); const b = r.getBoundingClientRect();"
        " return [b.left, b.top, b.width, b.height]; })()"
    )
    browser.click(rail[0] + 0.75 * rail[2], rail[1] + rail[3] / 2)
    active = _wait(browser, f"{gd}._fullLayout.sliders[0].active")
    assert 0.6 * STEPS < active < 0.9 * STEPS
    assert _wait(browser, f"{gd}._fullLayout.title.text !== {before!r}")
    after = browser.evaluate(f"Array.from({gd}._fullData[{marker}].x)")
    assert np.abs(np.subtract(after, start)).max() > 1e-3  # the drones moved to that frame

    # The visibility state of each frame: the line of sight is green exactly when it says so.
    state = browser.evaluate(
        f"(() => {{ const d = {gd}; const los = d._fullData.find(t => t.name === 'line of sight');"
        " return [d._fullLayout.title.text, los.line.color]; })()"
    )
    assert ("IN VIEW" in state[0]) == (state[1] == "#2ca02c")

    # Another episode from the drop-down: drawn on selection, the first one hidden.
    browser.evaluate(
        "(() => { const s = document.getElementById('episode-select'); s.value = '1';"
        " s.dispatchEvent(new Event('change'));"
        " return document.getElementById('plot-1').drawn.then(() => true); })()"
    )
    shown = browser.evaluate(
        "[0, 1].map(i => document.getElementById('plot-' + i).offsetParent !== null)"
    )
    assert shown == [False, True]
    assert "episode 1" in browser.evaluate(
        "document.getElementById('plot-1')._fullLayout.title.text"
    )
    assert browser.errors() == []

    # The screenshot shows a drawn 3-D scene: the plot area is not blank, and both drones'
    # colours (red pursuer, blue evader) are on it.
    box = browser.evaluate(
        "(() => { const e = document.getElementById('plot-1'); e.scrollIntoView();"
        " const b = e.getBoundingClientRect(); return [b.left, b.top, b.width, b.height]; })()"
    )
    img = browser.screenshot().astype(int)
    x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
    plot = img[y0 : y0 + int(box[3]), x0 : x0 + int(box[2])]
    assert plot.size > 0
    ink = np.abs(plot - 255).max(axis=-1) > 8  # plotly's scene panes are #E5ECF6
    red = (plot[..., 0] > 170) & (plot[..., 1] < 100) & (plot[..., 2] < 100)
    blue = (plot[..., 2] > 150) & (plot[..., 0] < 90)
    assert ink.mean() > 0.08, f"only {ink.mean():.1%} of the plot area is drawn"
    assert red.sum() > 30 and blue.sum() > 30, (red.sum(), blue.sum())


def test_the_console_check_catches_a_broken_page(tmp_path, browser):
    page = tmp_path / "broken.html"
    page.write_text(
        "<!DOCTYPE html><html><body><p>broken</p><script>console.error('boom');"
        "notDefinedAnywhere();</script></body></html>"
    )
    browser.open(page)
    errors = browser.errors()
    assert any("boom" in e for e in errors)
    assert any("notDefinedAnywhere" in e for e in errors)
