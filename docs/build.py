"""Build the course as a static website (make site): every lesson with its outputs, readable
without running anything, and with no asset from the network.

    python docs/build.py                  # full mode, into site/ (make site)
    python docs/build.py --fast           # MINICRL_FAST=1, as the tests build it

1. Each lesson (notebooks/0*.ipynb) is executed top to bottom, or its executed copy is taken
   from the cache, .cache/site/<mode>/<lesson>-<key>.ipynb (git-ignored). The key hashes the
   notebook, every file of minicrl/, the results files it reads (`results_file("...")`) and
   the mode, so a change to the library re-executes every lesson and a change to one lesson
   only that one. The companion notebooks are shown as committed: their cells need your code.
2. The pages are written into a staging folder in the course's order. Links between
   them are rewritten to the pages; a link to any other file of the repository points at a
   copy of it under repo/, as does each page's "source" link.
3. MkDocs builds the site (theme Material with its Google fonts off, mkdocs-jupyter for the
   notebooks), and MathJax, from the PyPI package jupyter-server-mathjax, is copied beside it.
"""
import argparse
import concurrent.futures
import contextlib
import fcntl
import hashlib
import json
import os
import pathlib
import re
import shutil
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
CACHE = ROOT / ".cache" / "site"
LESSONS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
EXERCISES = sorted((ROOT / "exercises").glob("ex[0-9][0-9]_*.py"))
# The kernel draws figures inline whatever MPLBACKEND the caller has (make test sets Agg,
# which would leave the pages without figures).
INLINE = "module://matplotlib_inline.backend_inline"
MATHJAX = "assets/mathjax/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full,Safe"


# ----------------------------------------------------------------------------------------
# 1. Executed lessons, cached by what they depend on
# ----------------------------------------------------------------------------------------
def results_read(notebook):
    """The results files a notebook reads through minicrl.results_file("name")."""
    return sorted(set(re.findall(r'results_file\(\\?["\']([^"\'\\]+)', notebook.read_text())))


def cache_key(notebook, fast):
    h = hashlib.sha256(b"fast" if fast else b"full")
    parts = [notebook, *sorted((ROOT / "minicrl").rglob("*.py")),
             *(ROOT / "benchmarks" / "results" / name for name in results_read(notebook))]
    for path in parts:
        h.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


def cached_path(notebook, fast, cache=CACHE):
    return cache / ("fast" if fast else "full") / f"{notebook.stem}-{cache_key(notebook, fast)}.ipynb"


@contextlib.contextmanager
def locked(path):
    """One process at a time executes a given lesson (the tests' two workers share a cache)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def execute(notebook, fast, folder=None, env=None, timeout=1800):
    """Run a notebook top to bottom in a fresh kernel; the executed notebook (nbformat)."""
    import nbclient
    import nbformat
    # the kernel imports this checkout's minicrl, whatever else is installed
    pythonpath = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    settings = {"MINICRL_FAST": "1" if fast else "0", "MPLBACKEND": INLINE, "JAX_PLATFORMS": "cpu",
                "PYTHONPATH": pythonpath, **(env or {})}
    nb = nbformat.read(notebook, as_version=4)
    # the kernel gets its own environment: this process's stays as it is, whichever thread runs
    nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(folder or notebook.parent)}}
                            ).execute(env={**os.environ, **settings})
    return nb


def executed(notebook, fast, cache=CACHE, fresh=False, env=None):
    """The executed lesson: from the cache, or executed now and cached (fresh: always now).
    Returns (path of the executed copy, whether it was executed now)."""
    import nbformat
    target = cached_path(notebook, fast, cache)
    with locked(target):
        if target.exists() and not fresh:
            return target, False
        nb = execute(notebook, fast, env=env)
        for stale in target.parent.glob(f"{notebook.stem}-*.ipynb"):
            stale.unlink()
        nbformat.write(nb, target)
        return target, True


# ----------------------------------------------------------------------------------------
# 2. The pages, in the course's order, with their links rewritten
# ----------------------------------------------------------------------------------------
def page_name(path):
    """The site page of a repository file: a notebook keeps its name, a README its folder's."""
    rel = path.relative_to(ROOT)
    special = {"notebooks/README.md": "index.md", "exercises/README.md": "exercises.md",
               "docs/paper_to_code.md": "paper_to_code.md", "benchmarks/README.md": "benchmarks.md",
               "README.md": "demos.md"}
    if str(rel) in special:
        return special[str(rel)]
    if rel.suffix == ".ipynb" and rel.parent.name == "notebooks":
        return rel.name
    if rel.parent.name == "exercises" and rel.suffix == ".py":
        return f"{rel.stem}_stub.md"
    return None


def rewrite_links(text, source, files):
    """Markdown links relative to `source` (a repository file) made relative to the site root:
    to a page's .html where the target is one (MkDocs does not rewrite a notebook's links),
    else to a copy under repo/ (added to `files`)."""
    def fix(match):
        label, target = match.group(1), match.group(2)
        if re.match(r"[a-z]+:|#|/", target):
            return match.group(0)
        path_part, _, anchor = target.partition("#")
        path = (source.parent / path_part).resolve()
        if not path.is_relative_to(ROOT) or not path.exists():
            return match.group(0)
        if path.is_dir():
            readme = path / "README.md"
            if page_name(readme) is None:
                return label if label.startswith("`") else f"`{label}`"
            path = readme
        page = page_name(path)
        if page is None:
            files.add(path)
            page = f"repo/{path.relative_to(ROOT)}"
        else:
            page = str(pathlib.Path(page).with_suffix(".html"))
        return f"[{label}]({page}{'#' + anchor if anchor else ''})"
    return re.sub(r"(?<!!)\[([^\]]+)\]\(([^)\s]+)\)", fix, text)


def embed_images(text, source, files):
    """Images (![alt](path)) relative to `source` point at copies under repo/."""
    def fix(match):
        path = (source.parent / match.group(2)).resolve()
        if not path.is_relative_to(ROOT) or not path.exists():
            return match.group(0)
        files.add(path)
        return f"![{match.group(1)}](repo/{path.relative_to(ROOT)})"
    return re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)", fix, text)


def source_line(path, files):
    files.add(path)
    rel = path.relative_to(ROOT)
    return f"*Source: [`{rel}`](repo/{rel})*"


def markdown_page(path, files, text=None):
    text = path.read_text() if text is None else text
    text = embed_images(rewrite_links(text, path, files), path, files)
    return text.rstrip() + "\n\n" + source_line(path, files) + "\n"


def notebook_page(executed_copy, original, files):
    """A notebook for the site: its markdown cells' links rewritten, a source line added."""
    nb = json.loads(executed_copy.read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "markdown":
            text = rewrite_links("".join(cell["source"]), original, files)
            cell["source"] = embed_images(text, original, files)
    nb["cells"].append({"cell_type": "markdown", "id": "minicrl-source", "metadata": {},
                        "source": source_line(original, files)})
    return json.dumps(nb)


def demos_text():
    """The README's lecture demos, with the GIFs it shows at its top."""
    readme = (ROOT / "README.md").read_text()
    top = readme.split("\n## ", 1)[0]
    pictures = top[top.index("!["):]                   # the GIFs and figure with their captions
    section = readme.split("### Demos for a lecture", 1)[1].split("\n## ", 1)[0]
    return f"# Demos for a lecture\n\n{pictures}\n{section}"


def stub_text(path):
    """An exercise's stub file as a page: what to write, in its own words and signatures."""
    return (f"# {path.stem}: the stub\n\nThe file you fill in (`make workspace` copies it to "
            f"`workspace/`). Its companion notebook is [{path.stem}]({path.stem}.html).\n\n"
            f"```python\n{path.read_text()}```\n")


def course_order():
    """Lesson and exercise names in the order of notebooks/README.md's plan (first mention)."""
    plan = (ROOT / "notebooks" / "README.md").read_text().split("## The plan", 1)[1].split("\n## ", 1)[0]
    names = re.findall(r"^\|\s*\d+\s*\|[^|`]*`((?:ex)?\d\d_\w+)`", plan, re.M)
    known = [nb.stem for nb in LESSONS] + [ex.stem for ex in EXERCISES]
    return [n for n in dict.fromkeys(names) if n in known] + [n for n in known if n not in names]


def write_pages(staging, lessons, files):
    """Every page into staging/; returns MkDocs' nav, in the course's order."""
    staging.mkdir(parents=True)
    plan = (ROOT / "notebooks" / "README.md").read_text()
    known = set(course_order())      # the plan's names become links to their pages
    plan = re.sub(r"`((?:ex)?\d\d_\w+)`", lambda m: f"[`{m[1]}`]({m[1]}.html)" if m[1] in known else m[0], plan)
    (staging / "index.md").write_text(markdown_page(ROOT / "notebooks" / "README.md", files, plan))
    (staging / "exercises.md").write_text(markdown_page(ROOT / "exercises" / "README.md", files))
    copies = {original.stem: copy for original, copy in lessons}
    course = []
    for name in course_order():
        notebook = ROOT / "notebooks" / f"{name}.ipynb"
        # a lesson with its outputs; an exercise's companion as committed, and its stub
        (staging / notebook.name).write_text(notebook_page(copies.get(name, notebook), notebook, files))
        if name in copies:
            course.append({name.replace("_", " "): notebook.name})
        else:
            stub = ROOT / "exercises" / f"{name}.py"
            (staging / page_name(stub)).write_text(markdown_page(stub, files, stub_text(stub)))
            course.append({f"exercise {name}": [{"companion notebook": notebook.name}, {"stub": page_name(stub)}]})
    nav = [{"The course": "index.md"}, {"Lessons and exercises": course}, {"How to do the exercises": "exercises.md"}]
    for title, path, text in [("Paper to code", ROOT / "docs" / "paper_to_code.md", None),
                              ("Benchmark report", ROOT / "benchmarks" / "README.md", None),
                              ("Demos", ROOT / "README.md", demos_text())]:
        (staging / page_name(path)).write_text(markdown_page(path, files, text))
        nav.append({title: page_name(path)})
    return nav


# ----------------------------------------------------------------------------------------
# 3. MkDocs, and MathJax beside it
# ----------------------------------------------------------------------------------------
def mkdocs_config(staging, out, nav):
    return {
        "site_name": "minicrl: Independent Contrastive RL, a course",
        "docs_dir": str(staging), "site_dir": str(out), "nav": nav,
        "use_directory_urls": False,          # flat pages: one relative path to MathJax for all
        "theme": {"name": "material", "font": False,     # no Google fonts: the site works offline
                  "features": ["navigation.sections", "navigation.footer"]},
        "markdown_extensions": ["tables", "admonition", "pymdownx.details", "pymdownx.superfences",
                                {"pymdownx.arithmatex": {"generic": False}}, {"toc": {"permalink": True}}],
        "extra_javascript": [MATHJAX],
        "plugins": ["search", {"mkdocs-jupyter": {"execute": False, "custom_mathjax_url": MATHJAX,
                                                  "include_requirejs": False}}],
        # repo/ is copied in after MkDocs; the site test checks every link of the built pages
        "validation": {"links": {"not_found": "info", "anchors": "ignore"}},
    }


def copy_mathjax(out):
    """MathJax 2 (the version nbconvert's pages configure) from the jupyter-server-mathjax package:
    the loader, its TeX input, its HTML outputs and the TeX fonts they use."""
    import jupyter_server_mathjax
    source = pathlib.Path(jupyter_server_mathjax.__file__).parent / "static"
    target = out / "assets" / "mathjax"
    for part in ["MathJax.js", "LICENSE", "config", "extensions", "jax/input/TeX", "jax/output/HTML-CSS",
                 "jax/output/CommonHTML", "jax/output/PreviewHTML", "jax/element", "fonts/HTML-CSS/TeX/woff",
                 "localization/en"]:
        src = source / part
        if src.is_dir():
            shutil.copytree(src, target / part, dirs_exist_ok=True)
        elif src.exists():
            (target / part).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target / part)


# matplotlib's to_jshtml player takes its buttons' icons from Font Awesome on a CDN; these
# characters, which every font has, stand in for them, so the player works offline.
PLAYER_CDN = re.compile(r'<link[^>]*https://maxcdn\.bootstrapcdn\.com/font-awesome/[^>]*>')
PLAYER_CSS = """.fa { font-style: normal; }
.fa-fast-backward:before { content: "\\00AB"; } .fa-step-backward:before { content: "\\2039"; }
.fa-play:before { content: "\\25B6"; } .fa-pause:before { content: "||"; }
.fa-step-forward:before { content: "\\203A"; } .fa-fast-forward:before { content: "\\00BB"; }
.fa-minus:before { content: "\\2212"; } .fa-plus:before { content: "+"; }
.fa-flip-horizontal { display: inline-block; transform: scaleX(-1); }
"""


def offline_players(out):
    (out / "assets" / "player.css").write_text(PLAYER_CSS)
    for page in out.glob("*.html"):
        text = page.read_text()
        if PLAYER_CDN.search(text):
            page.write_text(PLAYER_CDN.sub('<link rel="stylesheet" href="assets/player.css">', text))


def build(out=ROOT / "site", fast=False, cache=CACHE, jobs=1, log=print):
    """Build the site into `out`; returns {lesson stem: whether it was executed now}."""
    import mkdocs.commands.build
    import mkdocs.config
    import yaml
    start, ran = time.monotonic(), {}
    def timed(notebook):
        began = time.monotonic()
        return (*executed(notebook, fast, cache), time.monotonic() - began)

    with concurrent.futures.ThreadPoolExecutor(max(1, jobs)) as pool:
        lessons = []
        for nb, (copy, now, seconds) in zip(LESSONS, pool.map(timed, LESSONS)):
            ran[nb.stem] = now
            lessons.append((nb, copy))
            log(f"{nb.stem}: " + (f"executed in {seconds:.0f} s" if now else "from the cache") + f" ({copy})")
    with tempfile.TemporaryDirectory() as tmp:
        staging, files = pathlib.Path(tmp) / "pages", set()
        nav = write_pages(staging, lessons, files)
        config_file = pathlib.Path(tmp) / "mkdocs.yml"
        config_file.write_text(yaml.safe_dump(mkdocs_config(staging, out, nav), sort_keys=False))
        if out.exists():
            shutil.rmtree(out)
        mkdocs.commands.build.build(mkdocs.config.load_config(str(config_file)))
    for path in sorted(files):        # copied as they are, after MkDocs, which would render them
        target = out / "repo" / path.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    copy_mathjax(out)
    offline_players(out)
    pages = len(list(out.glob("*.html"))) - (out / "404.html").exists()
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    log(f"site: {pages} pages, {size / 2**20:.1f} MB in {out} ({time.monotonic() - start:.0f} s); "
        f"serve it with: python -m http.server -d {out.relative_to(ROOT) if out.is_relative_to(ROOT) else out}")
    return ran


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="execute the lessons with MINICRL_FAST=1")
    parser.add_argument("--out", type=pathlib.Path, default=ROOT / "site")
    parser.add_argument("--cache", type=pathlib.Path, default=CACHE)
    parser.add_argument("--jobs", type=int, default=2, help="lessons executed at once")
    args = parser.parse_args(argv)
    build(args.out.resolve(), args.fast, args.cache.resolve(), args.jobs)


if __name__ == "__main__":
    sys.exit(main())
