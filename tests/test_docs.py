"""The documentation: the site builds with ``mkdocs build --strict``, its scenario reference is the loader's schema,
and the README stays a newcomer's page that starts with the two set-up commands."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from formation_jax._scenario import SCHEMA

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

RUN_COMMAND = "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && formation-jax simulate"
TEST_COMMAND = 'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && python -m pytest'


def _hooks():
    spec = importlib.util.spec_from_file_location("formation_jax_docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    return out


def test_site_builds_with_strict(site):
    for page in ("index.html", "scenario/index.html", "api/index.html", "benchmarks/index.html"):
        assert (site / page).is_file(), page


def test_scenario_reference_has_every_key_of_the_schema(site):
    html = (site / "scenario" / "index.html").read_text(encoding="utf-8")
    keys = [f"{section}.{key}" for section, table in SCHEMA.items() for key in table]
    missing = [k for k in keys if f'id="key-{k.replace(".", "-")}"' not in html]
    assert not missing, f"keys of formation_jax._scenario.SCHEMA missing from the scenario reference: {missing}"


def test_scenario_reference_shows_the_schema_defaults():
    hooks = _hooks()
    markdown = hooks.render_scenario_reference()
    rows = {m.group(1): m.group(0) for m in re.finditer(r'^\| <a id="([^"]+)"></a>.*$', markdown, re.MULTILINE)}
    for section, table in SCHEMA.items():
        for key, (kind, default) in table.items():
            row = rows[hooks.anchor(f"{section}.{key}")]
            if default is not None and kind != "table":
                assert f"`{hooks._toml(default)}`" in row, (section, key, row)
def test_readme_is_short_and_starts_with_the_two_setup_commands():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines (at most 300: the rest belongs in docs/)"
    head = "\n".join(lines[:60])
    assert RUN_COMMAND in head
    assert TEST_COMMAND in head
    # the test command is exactly what CI runs
    assert TEST_COMMAND in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_readme_links_resolve():
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [t for t in targets if "://" not in t]
    assert local, "the README links into docs/"
    missing = [t for t in local if not (ROOT / t).exists()]
    assert not missing, missing
