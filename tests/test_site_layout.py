"""The built site in a real browser: at a 1280x800 window no table or code block is cut.

Material puts a wide table in a box that scrolls sideways and a long code line in a ``<pre>``
that does the same; with overlay scrollbars (macOS, phones) or a reader who does not think to
scroll, the last column of a flags table or the end of the README's main command is simply
not there. So the site's stylesheet (``docs/stylesheets/extra.css``) wraps table cells and
code lines, and these tests hold it at a desktop width:

* the site is built (``mkdocs build --strict``, the fixture of ``tests/test_site_html.py``)
  and every page is opened from disk in headless Chromium at a 1280x800 viewport, a classic
  15 px scrollbar included, as on a Windows or Linux desktop (fonts from the web are blocked,
  so the fallback fonts are measured, the same on every run);
* in each page's article, for every ``<table>`` and ``<pre>``: the right edge of its content
  (the boxes of the table's cells; the text boxes of the code) must not pass the
  right edge of what is visible of it, the content column or the nearest box that clips or
  scrolls it, whichever is smaller; and the page itself must not scroll sideways.

The browser is driven through the DevTools protocol over a pipe (``--remote-debugging-pipe``:
NUL-terminated JSON on file descriptors 3 and 4), with nothing but the standard library.
Without a Chromium these tests skip, except under ``CI=true``, where they fail: ``.ci/run``
installs Debian's ``chromium`` where ``apt-get`` exists. ``ACE_PLUG_CHROMIUM`` names another
binary (Chrome, Chromium) to use.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.test_site_html import site  # noqa: F401  (the built site, a module fixture)

WIDTH, HEIGHT = 1280, 800
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")

#: What one page measures, as a promise of a dict: the article's content column, every table
#: and pre of the article with how many pixels of its content lie past what is visible of it
#: (``over``), and how far the page itself scrolls sideways.
MEASURE = r"""
(async () => {
  await document.fonts.ready;
  const article = document.querySelector("article");
  if (!article) return {column: null, items: [], page: 0, viewport: document.documentElement.clientWidth};
  const a = article.getBoundingClientRect(), cs = getComputedStyle(article);
  const column = {left: a.left + parseFloat(cs.paddingLeft), right: a.right - parseFloat(cs.paddingRight)};
  const clipRight = (e) => {
    const b = e.getBoundingClientRect();
    return b.left + e.clientLeft + e.clientWidth;
  };
  const items = [];
  for (const el of article.querySelectorAll("table, pre")) {
    if (el.getBoundingClientRect().width === 0) continue;  // not displayed (a closed <details>)
    const inner = el.tagName === "PRE" ? (el.querySelector("code") || el) : el;
    let visible = column.right;
    for (let e = inner; e && e !== article; e = e.parentElement) {
      if (getComputedStyle(e).overflowX !== "visible") visible = Math.min(visible, clipRight(e));
    }
    let content = -Infinity;  // a table's cells, a code block's text
    if (el.tagName === "TABLE") {
      for (const cell of el.querySelectorAll("th, td")) content = Math.max(content, cell.getBoundingClientRect().right);
    } else {
      const range = document.createRange();
      range.selectNodeContents(inner);
      for (const r of range.getClientRects()) if (r.width > 0) content = Math.max(content, r.right);
    }
    if (content === -Infinity) continue;  // an empty element
    const first = el.tagName === "TABLE" ? el.querySelector("th, td") : inner;
    items.push({tag: el.tagName.toLowerCase(), over: Math.round(content - visible),
                start: ((first && first.textContent) || "").trim().replace(/\s+/g, " ").slice(0, 50)});
  }
  return {column: [column.left, column.right], items,
          page: document.documentElement.scrollWidth - document.documentElement.clientWidth,
          viewport: document.documentElement.clientWidth};
})()
"""


def chromium_binary() -> str | None:
    """The Chromium (or Chrome) to drive: ``$ACE_PLUG_CHROMIUM``, else the first on ``PATH``."""
    named = os.environ.get("ACE_PLUG_CHROMIUM")
    if named:
        return shutil.which(named) or (named if Path(named).is_file() else None)
    return next((found for name in BROWSERS if (found := shutil.which(name))), None)


def _require_browser() -> str:
    binary = chromium_binary()
    if binary is None:
        named = os.environ.get("ACE_PLUG_CHROMIUM")
        reason = (f"ACE_PLUG_CHROMIUM={named} is no executable" if named else
                  "no Chromium on PATH (Debian/Ubuntu: apt-get install chromium; or set "
                  "ACE_PLUG_CHROMIUM to a Chrome/Chromium binary)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but {reason}: .ci/run installs it where apt-get exists")
        pytest.skip(reason)
    return binary


class Browser:
    """Headless Chromium driven through the DevTools protocol over ``--remote-debugging-pipe``."""

    def __init__(self, binary: str, profile: Path) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        # the child must see them as fds 3 (commands in) and 4 (replies out): move ours above 10
        # first, so that dup2 onto 3 and 4 cannot clobber one of them
        high_r = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)
        high_w = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)
        os.close(to_child_r)
        os.close(from_child_w)

        def child_fds() -> None:
            os.dup2(high_r, 3)
            os.dup2(high_w, 4)

        argv = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
                "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                "--force-device-scale-factor=1", f"--window-size={WIDTH},{HEIGHT}",
                f"--user-data-dir={profile}", "about:blank"]
        self.proc = subprocess.Popen(argv, pass_fds=(3, 4), preexec_fn=child_fds,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(high_r)
        os.close(high_w)
        self.commands = os.fdopen(to_child_w, "wb", buffering=0)
        self.replies = from_child_r
        self.buffer = b""
        self.last_id = 0
        self.events: list[dict[str, Any]] = []
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.send("Page.enable", session=True)
        self.send("Network.enable", session=True)
        self.send("Network.setBlockedURLs", {"urls": ["http://*", "https://*"]}, session=True)
        self.send("Emulation.setDeviceMetricsOverride",
                  {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False}, session=True)

    def _message(self, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while b"\0" not in self.buffer:
            ready, _, _ = select.select([self.replies], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError(f"Chromium sent nothing for {timeout} s")
            chunk = os.read(self.replies, 1 << 16)
            if not chunk:
                raise EOFError(f"Chromium closed its pipe (exit status {self.proc.poll()})")
            self.buffer += chunk
        message, self.buffer = self.buffer.split(b"\0", 1)
        return json.loads(message)  # type: ignore[no-any-return]

    def send(self, method: str, params: dict[str, Any] | None = None, *, session: bool = False,
             timeout: float = 60.0) -> dict[str, Any]:
        self.last_id += 1
        command: dict[str, Any] = {"id": self.last_id, "method": method, "params": params or {}}
        if session:
            command["sessionId"] = self.session
        self.commands.write(json.dumps(command).encode() + b"\0")
        while True:
            message = self._message(timeout)
            if message.get("id") == self.last_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})  # type: ignore[no-any-return]
            self.events.append(message)

    def _wait_for(self, event: str, timeout: float = 60.0) -> None:
        while True:
            for i, message in enumerate(self.events):
                if message.get("method") == event and message.get("sessionId") == self.session:
                    del self.events[i]
                    return
            self.events.append(self._message(timeout))

    def measure(self, url: str) -> dict[str, Any]:
        """Open ``url``, wait for its load event, and run :data:`MEASURE` in it."""
        self.events.clear()
        self.send("Page.navigate", {"url": url}, session=True)
        self._wait_for("Page.loadEventFired")
        result = self.send("Runtime.evaluate", {"expression": MEASURE, "returnByValue": True,
                                                "awaitPromise": True}, session=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{url}: {result['exceptionDetails']}")
        return result["result"]["value"]  # type: ignore[no-any-return]

    def close(self) -> None:
        self.commands.close()
        os.close(self.replies)
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    driver = Browser(_require_browser(), tmp_path_factory.mktemp("chromium-profile"))
    yield driver
    driver.close()


def cut(measured: dict[str, Any]) -> list[str]:
    """What of a page's measurement is cut: tables and code blocks, and the page itself."""
    found = [f"{item['tag']} starting {item['start']!r}: {item['over']} px cut"
             for item in measured["items"] if item["over"] > 1]
    if measured["page"] > 1:
        found.append(f"the page scrolls sideways by {measured['page']} px")
    return found


@pytest.mark.slow
def test_no_table_or_code_block_is_cut_at_1280_px(site: Path, browser: Browser) -> None:  # noqa: F811
    pages = sorted(site.rglob("index.html"))
    assert len(pages) >= 30
    problems: dict[str, list[str]] = {}
    counts = {"table": 0, "pre": 0}
    for page in pages:
        measured = browser.measure(page.as_uri())
        name = "(home)" if page.parent == site else page.parent.relative_to(site).as_posix()
        assert measured["viewport"] >= WIDTH - 20, f"{name}: laid out {measured['viewport']} px wide"
        if measured["column"] is not None:
            left, right = measured["column"]
            assert right - left > 600, f"{name}: a content column of {right - left:.0f} px"
        for item in measured["items"]:
            counts[item["tag"]] += 1
        if found := cut(measured):
            problems[name] = found
    # every agent page's flags table, the evidence tables and the site's code blocks were measured
    assert counts["table"] >= 100 and counts["pre"] >= 150, counts
    assert not problems, "cut at 1280x800:\n" + "\n".join(
        f"  {page}: {'; '.join(found)}" for page, found in sorted(problems.items()))


# One page that holds each way of being cut, and each way of fitting.
PROBE = """<!doctype html><html><head><style>
body { margin: 0; } article { width: 600px; margin: 0 40px; font: 16px sans-serif; }
.scroll { overflow-x: auto; } pre { overflow: auto; } .wrap { white-space: pre-wrap; }
</style></head><body><article>
<div class="scroll"><table id="cut"><tr><th>a</th><td>%s</td></tr></table></div>
<table><tr><th>b</th><td>%s</td></tr></table>
<pre><code>%s</code></pre>
<pre class="wrap"><code class="wrap">%s</code></pre>
<table style="width: 1500px"><tr><td>spills past the column and the page</td></tr></table>
</article></body></html>"""


def test_the_measurement_finds_what_is_cut(tmp_path: Path, browser: Browser) -> None:
    long_words = "unbreakable" * 30
    page = tmp_path / "probe.html"
    page.write_text(PROBE % (long_words, "short words " * 40, "x = 1  " + "y" * 300, "z " * 300), encoding="utf-8")
    measured = browser.measure(page.as_uri())
    over = [item["over"] for item in measured["items"]]
    assert [item["tag"] for item in measured["items"]] == ["table", "table", "pre", "pre", "table"]
    assert over[0] > 500  # a table scrolled inside its box: its last column is out of sight
    assert over[1] <= 1  # a table whose cells wrap fits
    assert over[2] > 500  # a code line in a scrolling <pre>
    assert over[3] <= 1  # a wrapped code line fits
    assert over[4] > 800  # a table wider than the column, not clipped: past the column
    assert measured["page"] > 0  # and the page scrolls sideways
    found = cut(measured)
    assert len(found) == 4 and found[-1].startswith("the page scrolls sideways")
