"""The documentation site (``mkdocs.yml``, ``docs/``): every Python example runs, and the site
builds with ``mkdocs build --strict``.

Every ```` ```python ```` block of every page under ``docs/`` is one test. Each runs in a fresh
interpreter (as a reader would run it: a predictor registered by one page does not leak into
another), from the repository root, with one torch / BLAS thread and a headless matplotlib.

Markers, as HTML comments on the lines just above a block (invisible on the site):

* ``<!-- not-run: REASON -->`` -- the block is not run (long RL training, a Ray cluster, a dataset
  that is not in the repository); the test is skipped with REASON. Keep these few.
* ``<!-- test-replace: OLD => NEW -->`` -- run the block with OLD replaced by NEW, to shrink a
  budget shown at its real size on the page (``total_timesteps=20_000 => total_timesteps=64``).
  OLD must occur in the block, so a marker cannot silently go stale. Several may be given.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
#: [s] wall-clock limit of one example (they take a few seconds each on a 2-core machine)
EXAMPLE_TIMEOUT = 120

_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
_MARKER = re.compile(r"<!--\s*(not-run|test-replace):\s*(.*?)\s*-->", re.S)


@dataclass
class Example:
    page: str
    line: int
    code: str
    not_run: str | None = None
    replace: list[tuple[str, str]] = field(default_factory=list)

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"

    def runnable_code(self) -> str:
        code = self.code
        for old, new in self.replace:
            assert old in code, f"{self.id}: test-replace target {old!r} is not in the block"
            code = code.replace(old, new)
        return code


def _markers(text: str, start: int) -> tuple[str | None, list[tuple[str, str]]]:
    """The markers in the HTML comments directly above the fence at ``start`` (blank lines
    between them allowed, nothing else)."""
    lines = text[:start].splitlines()
    comments: list[str] = []
    i = len(lines) - 1
    while i >= 0 and (not lines[i].strip() or lines[i].strip().endswith("-->")):
        if not lines[i].strip():
            i -= 1
            continue
        j = i
        while j >= 0 and "<!--" not in lines[j]:
            j -= 1
        if j < 0:
            break
        comments.insert(0, "\n".join(lines[j:i + 1]))
        i = j - 1
    not_run, replace = None, []
    for c in comments:
        for kind, body in _MARKER.findall(c):
            if kind == "not-run":
                assert body, "a not-run marker needs its reason"
                not_run = body
            else:
                old, sep, new = body.partition("=>")
                assert sep and old.strip(), f"bad test-replace marker {body!r} (OLD => NEW)"
                replace.append((old.strip(), new.strip()))
    return not_run, replace


def _examples() -> list[Example]:
    out = []
    for page in sorted(DOCS.rglob("*.md")):
        text = page.read_text(encoding="utf-8")
        rel = page.relative_to(DOCS).as_posix()
        attached = 0
        for m in _FENCE.finditer(text):
            not_run, replace = _markers(text, m.start())
            attached += len(replace) + (not_run is not None)
            out.append(Example(rel, text.count("\n", 0, m.start()) + 1, m.group(1), not_run,
                               replace))
        # a marker that is not directly above a ```python block would be silently ignored
        assert len(_MARKER.findall(text)) == attached, \
            f"{rel}: a not-run / test-replace marker that is not directly above a python block"
        # an indented or unusual ```python fence would be missed by the pattern above
        assert text.count("```python") == sum(1 for _ in _FENCE.finditer(text)), \
            f"{rel}: a ```python fence the docs test cannot read (indented or unclosed?)"
    return out


EXAMPLES = _examples()


def test_examples_found():
    """The pages hold examples, and only a few are not run."""
    assert len(EXAMPLES) >= 15
    not_run = [e for e in EXAMPLES if e.not_run]
    assert len(not_run) <= 3, [e.id for e in not_run]


@pytest.mark.parametrize("example", EXAMPLES, ids=[e.id for e in EXAMPLES])
def test_example_runs(example: Example, tmp_path):
    if example.not_run:
        pytest.skip(f"not run ({example.id}): {example.not_run}")
    script = tmp_path / "example.py"
    script.write_text(example.runnable_code(), encoding="utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO),
           "TMPDIR": str(tmp_path), "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run([sys.executable, str(script)], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=EXAMPLE_TIMEOUT)
    assert res.returncode == 0, (
        f"docs example {example.id} failed (exit {res.returncode})\n--- stdout\n"
        f"{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-5000:]}")


def _bash_blocks(text: str) -> list[str]:
    return re.findall(r"^```bash[ \t]*\n(.*?)^```[ \t]*$", text, re.S | re.M)


def test_setup_commands_are_the_readmes():
    """Getting started shows the README's two set-up commands verbatim."""
    readme = _bash_blocks((REPO / "README.md").read_text(encoding="utf-8"))[0]
    page = _bash_blocks((DOCS / "getting-started.md").read_text(encoding="utf-8"))[0]
    assert page.strip() == readme.strip()


def _readme_python_block(marker: str) -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    blocks = [m.group(1) for m in _FENCE.finditer(text) if marker in m.group(1)]
    assert blocks, f"no python block with {marker!r} in the README"
    return blocks[0]


def test_not_run_rllib_recipe_is_the_readmes():
    """The RLlib recipe is not run here (a Ray cluster, minutes of training); it is the README's
    block, which tests/test_wrappers.py runs with 2 iterations."""
    docs = [e for e in EXAMPLES if "PPOConfig" in e.code]
    assert len(docs) == 1 and docs[0].not_run
    assert docs[0].code.strip() == _readme_python_block("PPOConfig").strip()


def test_readme_metrics_example_is_the_scoring_pages():
    """The README's metrics example is docs/scoring.md's, which the examples test runs."""
    docs = [e for e in EXAMPLES if e.page == "scoring.md" and "print(inputs.pred_xy.shape" in e.code]
    assert len(docs) == 1 and not docs[0].not_run
    assert docs[0].code.strip() == _readme_python_block("print(inputs.pred_xy.shape").strip()


def test_every_page_is_in_the_nav():
    yaml = pytest.importorskip("yaml", reason="PyYAML comes with the docs extra (mkdocs)")

    class _Loader(yaml.SafeLoader):
        pass

    # mkdocs.yml may hold !!python/name tags (pymdownx options): read them as plain strings
    _Loader.add_multi_constructor("tag:yaml.org,2002:python/",
                                  lambda loader, suffix, node: None)
    config = yaml.load((REPO / "mkdocs.yml").read_text(encoding="utf-8"), Loader=_Loader)

    def pages(node) -> list[str]:
        if isinstance(node, str):
            return [node]
        if isinstance(node, list):
            return [p for item in node for p in pages(item)]
        if isinstance(node, dict):
            return [p for v in node.values() for p in pages(v)]
        return []

    in_nav = {p for p in pages(config["nav"]) if p.endswith(".md")}
    on_disk = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert on_disk - in_nav == set(), "pages missing from the nav of mkdocs.yml"
    assert in_nav - on_disk == set(), "nav entries without a page"


def test_mkdocs_build_strict(tmp_path):
    """``mkdocs build --strict``: broken links, missing anchors, pages outside the nav and
    mkdocstrings / griffe warnings (docstrings that do not render) all fail the build."""
    missing = _missing_doc_tools()
    if missing:
        pytest.skip(f"the optional docs extra is not installed (missing: {', '.join(missing)}); "
                    "pip install -e '.[docs]'")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                          str(REPO / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"mkdocs build --strict failed:\n{res.stdout}\n{res.stderr}"
    assert "WARNING" not in res.stderr, res.stderr
    site = tmp_path / "site"
    assert (site / "index.html").is_file()
    api = (site / "api" / "predictor" / "index.html").read_text(encoding="utf-8")
    assert "register_predictor" in api  # the reference was generated from the docstrings


def _missing_doc_tools() -> list[str]:
    """The doc tools of the ``docs`` extra that are not importable."""
    missing = [dist for dist, mod in (("mkdocs", "mkdocs"), ("mkdocs-material", "material"),
                                      ("mkdocstrings", "mkdocstrings"))
               if importlib.util.find_spec(mod) is None]
    if "mkdocstrings" not in missing:
        try:
            if importlib.util.find_spec("mkdocstrings_handlers.python") is None:
                missing.append("mkdocstrings-python")
        except ModuleNotFoundError:
            missing.append("mkdocstrings-python")
    return missing
