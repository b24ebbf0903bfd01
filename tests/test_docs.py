"""What the README and the pages of docs/ show is what the package does.

Every ```python block of README.md and docs/*.md runs: each file's blocks in order,
in one namespace, in a fresh working directory (so that a block that writes a file
writes it there).  A block whose first line is ``# file: NAME.py`` is a module of the
reader's own: it is written there as that file, importable by the blocks after it.  Every ```toml block is an experiment config that loads.  Every
link to a file of the repository leads to one, the API reference covers every
public module, and the README's test command is the one CI runs.
"""

from __future__ import annotations

import pkgutil
import re
import sys
import textwrap
from pathlib import Path

import matplotlib
import pytest

import imagery

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
# A fenced block, at any indentation (a block inside a list item is indented).
FENCE = re.compile(r"^(?P<indent>[ ]*)```(?P<lang>[\w{}-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ ]*$", re.M | re.S)
# A Markdown link or image to something that is not a URL or an anchor.
LINK = re.compile(r"!?\[[^\]]*\]\((?P<target>[^)#\s]+)(?:#[^)]*)?\)")
# The first line of a block that is a module file.
MODULE_FILE = re.compile(r"# file: (?P<name>\w+)\.py\n")


def blocks(page: Path, lang: str) -> list[str]:
    return [textwrap.dedent(m["body"]) for m in FENCE.finditer(page.read_text()) if m["lang"] == lang]


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT))


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p, "python")], ids=_name)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    backend = matplotlib.get_backend()
    matplotlib.use("Agg")  # pictures are drawn, not shown
    namespace: dict = {"__name__": "__docs__"}
    modules = []
    try:
        for index, code in enumerate(blocks(page, "python"), 1):
            module = MODULE_FILE.match(code)
            if module:
                (tmp_path / f"{module['name']}.py").write_text(code)
                modules.append(module["name"])
            else:
                exec(compile(code, f"{_name(page)}, python block {index}", "exec"), namespace)
    finally:
        matplotlib.use(backend)
        for name in modules:
            sys.modules.pop(name, None)


def test_the_pages_with_code_are_found():
    """The extraction finds the blocks (a broken pattern would make the test above vacuous)."""
    assert blocks(ROOT / "README.md", "python")
    assert len(blocks(DOCS / "usage.md", "python")) >= 3
    assert blocks(DOCS / "extending.md", "python") and blocks(DOCS / "extending.md", "toml")


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p, "toml")], ids=_name)
def test_toml_blocks_are_experiment_configs(page, tmp_path):
    from imagery.experiment import load_config

    for index, text in enumerate(blocks(page, "toml"), 1):
        path = tmp_path / f"block{index}.toml"
        path.write_text(text)
        load_config(path)  # raises ConfigError, naming the field, if the page is wrong


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_links_lead_to_files(page):
    text = FENCE.sub("", page.read_text())  # code is not a link
    missing = [m["target"] for m in LINK.finditer(text) if "://" not in m["target"] and not (page.parent / m["target"]).exists()]
    assert not missing, f"{_name(page)} links to missing files: {missing}"


def test_api_reference_covers_every_public_module():
    documented = set(re.findall(r"^\.\. automodule:: (\S+)", (DOCS / "api.md").read_text(), re.M))
    public = {"imagery"}
    for name in imagery.MODULES:
        module = getattr(imagery, name)
        public.add(module.__name__)
        if hasattr(module, "__path__"):
            public |= {f"{module.__name__}.{m.name}" for m in pkgutil.iter_modules(module.__path__) if not m.name.startswith("_")}
    assert public <= documented, f"not in docs/api.md: {sorted(public - documented)}"
    assert documented <= public, f"docs/api.md documents what is not a public module: {sorted(documented - public)}"


def test_every_module_of_the_package_is_public_or_private():
    """A new module is either listed in imagery.MODULES (and so documented) or named with a leading underscore."""
    names = {m.name for m in pkgutil.iter_modules(imagery.__path__)}
    assert names - {"cli", "__main__"} - {n for n in names if n.startswith("_")} == set(imagery.MODULES)


def test_the_readme_test_command_is_the_one_ci_runs():
    command = 'pip install -e ".[test]" && python -m pytest'
    assert command in (ROOT / "README.md").read_text()
    assert command in (ROOT / ".ci" / "run").read_text().splitlines()


def test_the_benchmark_figures_are_those_of_bench_json():
    """Each figure of docs/benchmarks.md's table is its ``docs/bench.json`` value, as rounded there
    (the timings are stated once, from one measurement)."""
    import json

    report = json.loads((DOCS / "bench.json").read_text())
    rows = re.findall(r"^\| [^|`]*`(?P<key>[\w.]+)`[^|]* \| (?P<value>[\d.]+) \|$", (DOCS / "benchmarks.md").read_text(), re.M)
    assert len(rows) >= 10, rows
    for key, written in rows:
        value = report
        for part in key.split("."):
            value = value[part]
        decimals = len(written.partition(".")[2])
        assert f"{value:.{decimals}f}" == written, (key, value, written)
