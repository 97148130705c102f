"""The docs as reference: sizes, no development history, and a "where to change what" row for
every module of the package."""

import glob
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
# comparisons with earlier versions belong in CHANGELOG.md (not a page this checks)
HISTORY = re.compile(r"\bsessions? \d|\bsession-\d|(?<![\w`/])#\d{1,3}\b|\bissue \d|\bprevious implementation\b",
                     re.IGNORECASE)


def _read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def test_readme_and_pages_are_short():
    assert len(_read(os.path.join(ROOT, "README.md")).splitlines()) <= 200
    assert PAGES
    for page in PAGES:
        assert len(_read(page).splitlines()) <= 300, os.path.relpath(page, ROOT)


def _project_files():
    """README, the docs pages, the hand-written results pages, and the package, configs, spec,
    benchmarks, investigations, command lines and pyproject."""
    files = [os.path.join(ROOT, "README.md"), *PAGES]
    for pattern in ("results/*.md", "jaxnav/**/*.py", "configs/**/*.yaml", "studies/*.yaml", "bench/*.py", "research/*.py",
                    "train.py", "eval.py", "study.py", "pyproject.toml"):
        files += glob.glob(os.path.join(ROOT, pattern), recursive=True)
    return files


def test_no_development_history_in_docs_code_or_configs():
    files = _project_files()
    hits = [f"{os.path.relpath(f, ROOT)}: {m.group(0)!r}" for f in files for m in HISTORY.finditer(_read(f))]
    assert not hits, hits
    assert HISTORY.search("as measured in session 23") and not HISTORY.search("issue tracker")
    assert HISTORY.search("1.42× the previous implementation paired")


def test_where_to_change_what_names_every_module():
    readme = _read(os.path.join(ROOT, "README.md"))
    table = readme[readme.index("## Where to change what"):]
    table = table[:table.index("\n## ", 1)]
    missing = []
    for path in sorted(glob.glob(os.path.join(ROOT, "jaxnav", "**", "*.py"), recursive=True)):
        rel = os.path.relpath(path, ROOT).replace(os.sep, "/")
        name = os.path.basename(rel)
        if name == "__init__.py" and rel.count("/") > 1 and rel not in table:
            continue                           # a package's re-exports; its modules are named
        if rel not in table and f"`{name}`" not in table and f"/ `{name}`" not in table:
            missing.append(rel)
    assert not missing, f"modules without a row in README's 'where to change what': {missing}"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _anchor(heading):
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = heading.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path):
    return {_anchor(line.lstrip("#")) for line in _read(path).splitlines() if re.match(r"#{1,6} ", line)}


def test_relative_links_and_anchors_resolve():
    pages = [os.path.join(ROOT, "README.md"), *PAGES, *glob.glob(os.path.join(ROOT, "results", "**", "*.md"),
                                                                  recursive=True)]
    broken = []
    for page in pages:
        for target in LINK.findall(_read(page)):
            if re.match(r"[a-z]+:", target):
                continue                                    # http(s), mailto: not checked offline
            path, _, anchor = target.partition("#")
            resolved = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
            if not os.path.exists(resolved):
                broken.append(f"{os.path.relpath(page, ROOT)}: {target} (no such file)")
            elif anchor and resolved.endswith(".md") and anchor not in _anchors(resolved):
                broken.append(f"{os.path.relpath(page, ROOT)}: {target} (no such heading)")
    assert not broken, broken
    assert _anchor(" Headroom: does the world pose the paper's problem?") == \
        "headroom-does-the-world-pose-the-papers-problem"


README_COLUMNS = {"always-go": "always_go", "planner, blind": "planner_blind", "Base": "base",
                  "Base+ISI(GT)": "isi_gt", "Base+ISI(a)": "isi_a", "full (Base+ISI(a)+TP+IS)": "full",
                  "planner, motion": "planner_motion", "planner, informed": "planner_informed"}


def test_readme_results_table_is_the_committed_reports():
    """Every completion in the README's results table is the one the committed cell files give
    (``jaxnav.study.results.fmt`` over the seeds), so the README cannot drift from the study."""
    from jaxnav.study import results as R

    res = R.Results(R.load_cells(os.path.join(ROOT, "results", "default")))
    readme = _read(os.path.join(ROOT, "README.md"))
    section = readme[readme.index("## Results"):]
    lines = [ln for ln in section[:section.index("\n## ", 1)].splitlines() if ln.startswith("|")]
    header = [h.strip() for h in lines[0].strip("|").split("|")]
    assert header[0] == "p(aggr)" and set(header[1:]) <= set(README_COLUMNS), header
    checked = 0
    for line in lines[2:]:
        cols = [c.strip().replace("**", "") for c in line.strip("|").split("|")]
        p = float(cols[0])
        for name, text in zip(header[1:], cols[1:]):
            assert text == R.fmt(res.values(README_COLUMNS[name], "p_sweep", p, "completion_rate")), (name, p)
            checked += 1
    assert checked == 3 * (len(header) - 1)


REPO_PATH = re.compile(r"(?<![\w/<.])((?:docs|results|configs|bench|research|studies|examples|tests)/"
                       r"[\w./-]*\w\.(?:md|yaml|py|png|json|ipynb))")


def test_repository_paths_named_in_code_configs_and_docs_exist():
    """A file named by its repository path in a docstring, comment, config or page exists."""
    missing = sorted({f"{os.path.relpath(f, ROOT)}: {m}" for f in _project_files() for m in REPO_PATH.findall(_read(f))
                      if not os.path.exists(os.path.join(ROOT, m))})
    assert not missing, missing
    assert REPO_PATH.findall("see docs/results.md, results/<tier>/RESULTS.md") == ["docs/results.md"]


def _quick_start_lines():
    readme = _read(os.path.join(ROOT, "README.md"))
    section = readme[readme.index("## Quick start"):]
    block = section[section.index("```bash\n") + len("```bash\n"):]
    return [ln for ln in block[:block.index("```")].splitlines() if ln.strip()]


def test_quick_start_installs_from_the_lock_and_ci_runs_its_test_line():
    """Two command lines: one installs from requirements.lock and trains, one installs from it
    and runs the suite; ``.ci/run`` runs exactly the second."""
    lines = _quick_start_lines()
    assert len(lines) == 2, lines
    train, test = lines
    for line in lines:
        install = line.split(" && ")[0]
        assert install.startswith("python3 -m pip install ") and "-r requirements.lock" in install, line
    assert "-e ." in train and train.endswith("python3 train.py --config configs/default.yaml"), train
    assert "-e '.[dev]'" in test and test.endswith("python3 -m pytest -q tests"), test
    ci = [ln for ln in _read(os.path.join(ROOT, ".ci", "run")).splitlines()
          if ln.strip() and not ln.startswith("#") and not ln.startswith(("set ", "cd "))]
    assert ci == [test], ci
    assert os.path.exists(os.path.join(ROOT, "requirements.lock"))
