"""The docs pages that show output: what they show is what the code prints and computes."""

from __future__ import annotations

import html as html_text
import os
import re
from pathlib import Path

import pytest
from conftest import ROOT, run_cli

DOCS = ROOT / "docs"


def _block_after(page: str, marker: str) -> list[str]:
    """The lines of the first fenced block after marker, trailing spaces dropped."""
    block = page.split(marker, 1)[1].split("```\n", 1)[1].split("```", 1)[0]
    return [line.rstrip() for line in block.splitlines()]


def test_the_getting_started_page_shows_what_wmrsab_simulate_prints(tmp_path):
    page = (DOCS / "getting-started.md").read_text()
    shown = _block_after(page, "T = 100 s. It prints")
    proc = run_cli("simulate", "--out", "run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr

    def lines(text: str) -> list[str]:
        return [s for s in (re.sub(r"\x1b\[[0-9;]*m", "", line).strip() for line in text.splitlines()) if s]

    warned = [line.strip() for line in shown if line.startswith("wmrsab: warning")]
    assert [line.strip() for line in shown if line.strip() and line.strip() not in warned] == lines(proc.stdout)
    assert warned == lines(proc.stderr)  # the warnings go to stderr
    assert (tmp_path / "run" / "fig4_path.png").exists()
    assert (DOCS / "assets" / "getting-started-fig4_path.png").exists()


def test_the_getting_started_page_s_python_comments_are_the_run_s_values():
    import wmrsab

    page = (DOCS / "getting-started.md").read_text()
    r = wmrsab.simulate(wmrsab.paper_scenario())
    e1 = re.search(r'r.indices\["e1"\]\s+# ([0-9.]+)\.\.\.', page)
    peak = re.search(r'r.diagnostics\(\)\["peak_abs_U"\]\s+# ([0-9.]+) V', page)
    assert e1 and f"{r.indices['e1']:.4f}".startswith(e1.group(1))
    assert peak and f"{r.diagnostics()['peak_abs_U']:.1f}" == peak.group(1)


def test_the_analysis_page_shows_what_wmrsab_analyse_prints(tmp_path):
    page = (DOCS / "analysis.md").read_text()
    shown = [line for line in _block_after(page, "against the command)") if line]
    proc = run_cli("analyse", "--scenario", ROOT / "examples" / "sampled-1khz.toml", "--out", tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    printed = [line.rstrip() for line in proc.stdout.splitlines() if line and not line.startswith("wrote ")]
    assert shown == printed
    assert (DOCS / "assets" / "analysis-spectral-radius.png").exists()


def _site(tmp_path: Path) -> Path:
    import subprocess
    import sys

    pytest.importorskip("mkdocs", reason="the docs extra: pip install '.[docs]'")
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d", str(site)], cwd=ROOT,
        capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return site


def _nav_pages(nav) -> list[str]:
    out = []
    for item in nav:
        for value in item.values():
            out += _nav_pages(value) if isinstance(value, list) else [value]
    return out


def test_every_page_is_in_the_nav_and_the_site_loads_nothing_from_the_network(tmp_path):
    yaml = pytest.importorskip("yaml", reason="the docs extra: pip install '.[docs]'")
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    assert sorted(_nav_pages(config["nav"])) == sorted(p.name for p in DOCS.glob("*.md"))
    site = _site(tmp_path)
    for html in site.rglob("*.html"):
        text = html.read_text()
        remote = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(https?:)?//[^"]+"', text)
        assert not remote, f"{html.relative_to(site)} loads {remote} from the network"
    readme = (site / "readme" / "index.html").read_text()
    assert "wmrsab reproduce --out report" in readme  # the README itself, read from the repository
    assert 'href="../docs/' not in readme and "PARAMETERS.md" not in re.findall(r'href="([^"]+)"', readme)


def test_every_formula_of_the_site_parses_with_the_shipped_katex(tmp_path):
    import json
    import shutil
    import subprocess

    if shutil.which("node") is None:
        pytest.skip("node is not installed: the formulas are rendered in the browser, checked here by node")
    site = _site(tmp_path)
    formulas = []
    for html in site.rglob("*.html"):
        for tag, body in re.findall(r'<(span|div) class="arithmatex">(.*?)</\1>', html.read_text(), re.DOTALL):
            tex = body.strip()[2:-2]  # \( ... \) or \[ ... \]
            formulas.append([html_text.unescape(tex), tag == "div"])
    assert len(formulas) >= 8
    check = (
        "const katex = require(process.argv[1]); let bad = [];"
        "for (const [tex, display] of JSON.parse(require('fs').readFileSync(0, 'utf8'))) {"
        "  try { katex.renderToString(tex, {displayMode: display, throwOnError: true}); }"
        "  catch (e) { bad.push(tex + ': ' + e.message); } }"
        "console.log(JSON.stringify(bad));"
    )
    proc = subprocess.run(
        ["node", "-e", check, str(DOCS / "assets" / "katex" / "katex.min.js")], input=json.dumps(formulas),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == []


def test_the_readme_is_two_screens_and_its_python_example_runs(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    code = readme.split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102 - the README's own example
    assert scope["r"].status.name == "OK"
    import wmrsab

    again = wmrsab.Result.load(tmp_path / "run")
    assert again.indices["e1"] == scope["r"].indices["e1"]


PUBLIC = [
    "wmrsab.simulate:simulate", "wmrsab.simulate:refined", "wmrsab.result:Result", "wmrsab.scenario:load",
    "wmrsab.scenario:with_changes", "wmrsab.scenario:paper_scenario", "wmrsab.compare.runs:compare",
    "wmrsab.compare.runs:run_comparison", "wmrsab.sweep.spec:load_spec", "wmrsab.sweep.run:execute",
    "wmrsab.tune.spec:load_spec", "wmrsab.tune.run:tune", "wmrsab.tune.run:run", "wmrsab.export:export",
    "wmrsab.mujoco.sim:run", "wmrsab.analysis:linearise", "wmrsab.analysis:Linearisation",
]  # fmt: skip


def _public(name: str):
    import importlib

    module, attr = name.split(":")
    return importlib.import_module(module), getattr(importlib.import_module(module), attr)


@pytest.mark.parametrize("name", PUBLIC)
def test_every_public_function_states_its_arguments_returns_and_an_example_that_runs(name, monkeypatch):
    """The API reference is generated from these docstrings: each states what it takes, what it
    returns, what it raises where it can, and an example, which runs here (as a doctest) unless
    marked to skip (a tune, an export, MuJoCo: minutes, or an extra)."""
    import doctest

    import wmrsab

    monkeypatch.chdir(ROOT)  # the examples name files of the repository
    module, obj = _public(name)
    doc = obj.__doc__ or ""
    assert ("Args:" in doc or "Attributes:" in doc) and ("Returns:" in doc or "Attributes:" in doc), name
    assert "Example:" in doc, name
    globs = {**vars(module), "wmrsab": wmrsab, "Path": Path}
    (test,) = doctest.DocTestFinder(recurse=False).find(obj, name, globs=globs)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    with monkeypatch.context() as m:
        m.setattr("sys.stdout", __import__("io").StringIO())
        result = runner.run(test)
    assert result.failed == 0, f"{name}: its example fails"
