"""The course website (docs/build.py), built in fast mode from the lessons' executed copies that
tests/test_notebooks.py keeps (the same worker runs both: xdist group "lessons"), then checked:
every page exists, every link and asset resolves inside the site, no page loads anything from
the network, and the lessons hold their figures and animation players. Then headless Chromium
opens three pages with the network blocked and checks what it drew."""
import html.parser
import http.server
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import threading
import urllib.parse

import pytest

ROOT = pathlib.Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "docs"))
import build as site  # noqa: E402
from test_notebooks import SITE_CACHE, executed_here  # noqa: E402

pytestmark = pytest.mark.xdist_group("lessons")
pytest.importorskip("mkdocs", reason="the site extra is not installed (make test installs it)")


class Links(html.parser.HTMLParser):
    """Every URL a page links to or loads, and its <img> tags and animation players."""

    def __init__(self):
        super().__init__()
        self.links, self.loads, self.images, self.players = [], [], 0, 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "a" and attrs.get("href"):
            self.links.append(attrs["href"])
        for name in ("src",) if tag in ("img", "script", "iframe", "source") else ("href",) if tag == "link" else ():
            if attrs.get(name):
                self.loads.append(attrs[name])
        self.images += tag == "img"
        # matplotlib's to_jshtml player: a div of class "animation" holding the frame's <img>
        self.players += tag == "div" and "animation" in (attrs.get("class") or "").split()


def parse(page):
    parser = Links()
    parser.feed(page.read_text(errors="replace"))
    return parser


def problems(out, fast=True, cache=SITE_CACHE):
    """What is wrong with a built site, one line each (empty: nothing). fast, cache: where the
    lessons' executed copies are, whose figures the pages must show."""
    found = []
    pages = {p.name for p in out.glob("*.html")}
    expected = {"index.html", "exercises.html", "paper_to_code.html", "benchmarks.html", "demos.html",
                *(f"{nb.stem}.html" for nb in site.LESSONS),
                *(f"{ex.stem}.html" for ex in site.EXERCISES), *(f"{ex.stem}_stub.html" for ex in site.EXERCISES)}
    found += [f"missing page {name}" for name in sorted(expected - pages)]
    for page in sorted(out.glob("*.html")):
        if page.name == "404.html" or page.name.startswith("probe-"):
            continue          # MkDocs' 404 page links from the server's root; probes are the test's
        links = parse(page)
        for url in links.links + links.loads:
            parts = urllib.parse.urlsplit(url)
            if parts.scheme in ("data", "mailto", "javascript"):
                continue          # inline, or not a place
            if parts.scheme or parts.netloc:
                if url in links.loads:
                    found.append(f"{page.name} loads {url} from the network")
                continue
            if not parts.path:
                continue          # an anchor on the same page
            target = (page.parent / urllib.parse.unquote(parts.path)).resolve()
            if not target.is_relative_to(out.resolve()) or not target.exists():
                found.append(f"{page.name}: broken link {url}")
        if page.stem in {nb.stem for nb in site.LESSONS}:
            figures = figures_in(page.stem, fast, cache)
            if links.images < figures:
                found.append(f"{page.name} shows {links.images} images, its notebook has {figures} figures")
            animations = (ROOT / "notebooks" / f"{page.stem}.ipynb").read_text().count("to_jshtml")
            if links.players < animations:
                found.append(f"{page.name} has {links.players} animation players, its notebook makes {animations}")
    return found


def figures_in(stem, fast=True, cache=SITE_CACHE):
    """The image outputs of a lesson's executed copy."""
    copy = site.cached_path(ROOT / "notebooks" / f"{stem}.ipynb", fast, cache)
    cells = json.loads(copy.read_text())["cells"] if copy.exists() else []
    return sum("image/png" in o.get("data", {}) for c in cells for o in c.get("outputs", []))


@pytest.fixture(scope="module")
def built(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("site") / "site"
    ran = site.build(out, fast=True, cache=SITE_CACHE, log=lambda line: print(line))
    return out, ran, set(executed_here(request.config))


def test_the_site_is_built_from_the_executed_lessons_without_running_them_again(built):
    out, ran, executed_by_tests = built
    again = sorted(stem for stem in executed_by_tests if ran.get(stem))
    assert not again, f"the site executed {again} again instead of taking tests/test_notebooks.py's copies"
    assert all(figures_in(nb.stem) > 0 for nb in site.LESSONS), "a lesson's executed copy has no figure"


def test_every_page_exists_links_resolve_and_lessons_hold_their_figures(built):
    out, _, _ = built
    assert problems(out) == []


def test_a_page_without_its_figures_or_with_a_broken_link_fails(built, tmp_path):
    out, _, _ = built
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    lesson = broken / "01_infonce_on_grids.html"
    lesson.write_text(re.sub(r"<img [^>]*>", "", lesson.read_text()))
    (broken / "index.html").write_text((broken / "index.html").read_text().replace(
        'href="exercises.html"', 'href="exercises_gone.html"', 1))
    found = problems(broken)
    print("\n".join(found))
    assert any(l.startswith("01_infonce_on_grids.html shows 0 images") for l in found), found
    assert any("index.html: broken link exercises_gone.html" in l for l in found), found


# ----------------------------------------------------------------------------------------
# Headless Chromium, the network blocked
# ----------------------------------------------------------------------------------------
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
HEIGHT = 1800          # the screenshots' height in pixels
# Run in the page after it loaded: what MathJax, the figures and the animation player drew.
PROBE = """<script>
window.addEventListener("load", function () {
  function report() {
    var imgs = Array.from(document.querySelectorAll("img"));
    var frame = document.querySelector("div.animation img");
    var out = {cells: document.querySelectorAll(".jp-Cell").length,
               math: document.querySelectorAll(".MathJax_CHTML, .MathJax, .MathJax_SVG").length,
               math_source: document.querySelectorAll('script[type^="math/tex"]').length,
               images: imgs.length, drawn: imgs.filter(function (i) { return i.naturalWidth > 0; }).length,
               frame: frame ? frame.naturalWidth : null,
               resources: performance.getEntriesByType("resource").map(function (r) { return r.name; })};
    var pre = document.createElement("pre");
    pre.id = "minicrl-probe";
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }
  if (window.MathJax && MathJax.Hub) { MathJax.Hub.Queue(report); } else { setTimeout(report, 3000); }
});
</script>"""


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def served(built):
    out, _, _ = built
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), lambda *a: Quiet(*a, directory=str(out)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield out, f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


def chromium(*args, profile):
    """Chromium headless, every connection outside this machine refused: an unreachable proxy,
    and no host name resolves but the loopback."""
    cmd = [CHROMIUM, "--headless", "--disable-gpu", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--disable-quic", f"--user-data-dir={profile}",
           "--proxy-server=http://127.0.0.1:9", "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
           "--virtual-time-budget=30000", f"--window-size=1280,{HEIGHT}", *args]
    if os.geteuid() == 0:
        cmd.insert(1, "--no-sandbox")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("page, math, figures, animation", [
    ("index.html", True, 0, False),
    ("06_smax_lite.html", True, 1, True),
    ("ex02_relabeling.html", False, 0, False)])
def test_pages_render_offline_in_headless_chromium(served, tmp_path, page, math, figures, animation):
    if CHROMIUM is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must run the browser check: .ci/run installs Debian's chromium first")
        pytest.skip("no chromium on this machine (Debian: apt-get install chromium); CI runs this part")
    out, base = served
    probe = out / f"probe-{page}"
    probe.write_text((out / page).read_text().replace("</body>", PROBE + "</body>", 1))
    run = chromium("--dump-dom", f"{base}/{probe.name}", profile=tmp_path / "profile")
    found = re.search(r'<pre id="minicrl-probe">(.*?)</pre>', run.stdout, re.S)
    assert found, f"the probe did not report; chromium said:\n{run.stderr[-2000:]}"
    seen = json.loads(html.unescape(found.group(1)))
    shot = tmp_path / f"{pathlib.Path(page).stem}.png"
    chromium(f"--screenshot={shot}", f"{base}/{page}", profile=tmp_path / "profile2")
    print(f"{page}: {json.dumps({k: v for k, v in seen.items() if k != 'resources'})}, screenshot {shot}")
    outside = [r for r in seen["resources"] if not r.startswith(base)]
    assert not outside, f"{page} asked the network for {outside}"
    if math:
        assert seen["math"] > 0, f"{page}: MathJax rendered nothing ({seen['math_source']} formulas left as source)"
    if page.startswith(("0", "ex")):
        assert seen["cells"] > 0, f"{page}: no notebook cell drawn: {seen}"
    assert seen["images"] >= figures and seen["drawn"] == seen["images"], f"{page}: images drawn {seen}"
    if animation:
        assert seen["frame"], f"{page}: the animation player shows no first frame: {seen}"
    assert shot.exists() and shot.stat().st_size > 10_000, f"no screenshot of {page}: {shot}"
