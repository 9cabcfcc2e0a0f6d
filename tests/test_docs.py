"""Every Python example of the documentation (docs/*.md), run as written so the guide stays true.

Each ```python block is one script, run in a fresh folder by the project's interpreter (as
tests/test_readme.py runs the README's); it must exit 0 and print something, and what it claims it
checks with assert statements of its own. The examples are kept small (seconds each) so that they
run with the default test selection.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def doc_examples() -> list[tuple[str, int, str]]:
    """``(page, index on the page, code)`` for every ```python block of docs/*.md, pages in name order."""
    found = []
    for page in sorted(DOCS.glob("*.md")):
        blocks = re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)
        found += [(page.name, i, code) for i, code in enumerate(blocks)]
    return found


EXAMPLES = doc_examples()


def _run_script(code: str, folder: Path) -> str:
    script = folder / "example.py"
    script.write_text(code)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=folder, capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-3000:]}"
    return proc.stdout


def test_the_docs_have_examples():
    pages = {page for page, _, _ in EXAMPLES}
    assert {"index.md", "architecture.md"} <= pages, pages


@pytest.mark.parametrize(("page", "index", "code"), EXAMPLES, ids=[f"{p}-{i}" for p, i, _ in EXAMPLES])
def test_doc_example_runs_as_written(page, index, code, tmp_path):
    out = _run_script(code, tmp_path)
    # What an example claims it checks with assert statements of its own (a failing one exits 1).
    assert out.strip(), f"{page} example {index} printed nothing"


def _griffe_rst():
    """``(griffe, docs/griffe_rst.py as a module)``; the test is skipped without the docs extra."""
    griffe = pytest.importorskip("griffe", reason="the docs extra (pip install -e '.[docs]')")
    spec = importlib.util.spec_from_file_location("griffe_rst", DOCS / "griffe_rst.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return griffe, module


def test_the_api_pages_show_rst_markup_as_markdown():
    # docs/griffe_rst.py, the extension mkdocs.yml loads: roles become cross-references resolved from
    # the docstring's scope, literal blocks and simple tables become fenced blocks.
    griffe, griffe_rst = _griffe_rst()
    module = griffe.Module("pkg")
    module.set_member("Policy", griffe.Class("Policy", parent=module))
    text = (
        "Uses :class:`Policy` and :func:`~pkg.sub.run`, not ``:class:`x```. Example::\n\n"
        "    run(1)\n\n"
        "=====  =====\n"
        "name   kind\n"
        "=====  =====\n"
        "a      b\n"
        "=====  =====\n"
    )
    out = griffe_rst._roles(griffe_rst._blocks(text), module)
    assert '<autoref identifier="pkg.Policy" optional><code>Policy</code></autoref>' in out, out
    assert '<autoref identifier="pkg.sub.run" optional><code>run</code></autoref>' in out, out
    assert "``:class:`x```" in out, out
    assert "Example:\n\n```\nrun(1)\n```\n" in out, out
    assert "```text\n=====  =====\nname   kind\n=====  =====\na      b\n=====  =====\n```" in out, out


def test_sphinx_comments_document_constants(tmp_path):
    griffe, griffe_rst = _griffe_rst()
    (tmp_path / "toypkg").mkdir()
    (tmp_path / "toypkg" / "__init__.py").write_text(
        '"""A package."""\n\n#: The names, see :func:`run`.\n#: Second line.\nNAMES = ("a",)\n\nOTHER = 1\n\n'
        'def run():\n    """Run."""\n'
    )
    extensions = griffe.load_extensions(griffe_rst.RstMarkup())
    pkg = griffe.load("toypkg", search_paths=[str(tmp_path)], extensions=extensions)
    doc = pkg["NAMES"].docstring.value
    assert doc.startswith('The names, see <autoref identifier="toypkg.run" optional>'), doc
    assert doc.endswith("\nSecond line."), doc
    assert pkg["OTHER"].docstring is None


def test_every_public_module_has_an_api_page():
    # A module added to a package shows up in the reference only if a page names it (::: module).
    root = DOCS.parent
    documented = set()
    for page in (DOCS / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: ([\w.]+)", page.read_text(), flags=re.M))
    public = set()
    for package in ("mbpg", "planners", "imitation", "pipelines"):
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if not any(part.startswith("_") for part in parts):
                public.add(".".join(parts))
    assert sorted(public - documented) == [], "public modules missing from docs/api/*.md"
    assert sorted(documented - public) == [], "docs/api/*.md name modules that do not exist"


def test_the_command_table_lists_every_subcommand():
    from pipelines.cli import build_parser

    # "usage: mbpg [-h] {envs,compare,...} ...": the subcommands, as `mbpg --help` lists them.
    commands = re.search(r"\{([a-z,-]+)\}", build_parser().format_usage()).group(1).split(",")
    text = (DOCS / "pipelines.md").read_text()
    table = text[text.index("## The `mbpg` command") :]
    listed = re.findall(r"^\| `mbpg ([a-z-]+)` \|", table, flags=re.M)
    assert sorted(listed) == sorted(commands), (listed, commands)
