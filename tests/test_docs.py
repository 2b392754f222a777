"""The documentation: the site builds with ``mkdocs build --strict``, its scenario reference is the loader's schema,
and the README stays a newcomer's page that starts with the two set-up commands."""

from __future__ import annotations

import argparse
import functools
import importlib.util
import math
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


# ----------------------------------------------------------------------------------------------
# What the pages say against what the code does (issue 30): the statements that can be checked mechanically.

DOCS = ROOT / "docs"
INDEX = DOCS / "index.md"
GETTING_STARTED = DOCS / "getting-started.md"
SNIPPET = re.compile(r'^--8<-- "([^":]+)(?::([a-z][-_0-9a-z]*))?"\s*$', re.MULTILINE)
FEATURES_SNIPPET = '--8<-- "README.md:features"'


def _snippet(path: str, section: str | None) -> str:
    text = (ROOT / path).read_text(encoding="utf-8")
    if section is None:
        return text
    m = re.search(rf"^[^\n]*--8<-- \[start:{section}\][^\n]*\n(.*?)^[^\n]*--8<-- \[end:{section}\]", text,
                  re.S | re.M)
    assert m, f"{path} has no snippet section {section!r}"
    return m.group(1)


def _page(path: Path) -> str:
    """A page's markdown with its includes of README.md expanded, as mkdocs renders them. The whole files it
    includes from elsewhere (``benchmarks/README.md``, the seed scenario) are left out: their flags are the
    benchmark scripts'."""
    def include(m):
        return _snippet(m.group(1), m.group(2)) if m.group(1) == "README.md" else ""

    return SNIPPET.sub(include, path.read_text(encoding="utf-8"))


def _pages() -> dict[str, str]:
    pages = {str(p.relative_to(ROOT)): _page(p) for p in sorted(DOCS.glob("*.md"))}
    pages["README.md"] = README.read_text(encoding="utf-8")
    return pages


def _normalized(text: str) -> str:
    return " ".join(text.split())


def _section(text: str, heading: str) -> str:
    """The body of the ``## heading`` section (up to the next heading of level 2)."""
    m = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert m, f"no section {heading!r}"
    return m.group(1)


def _paragraph(text: str, start: str) -> str:
    i = text.index(start)
    j = text.find("\n\n", i)
    return text[i:] if j < 0 else text[i:j]


@functools.cache
def _commands() -> dict[str, argparse.ArgumentParser]:
    """Each subcommand's parser, built as the command builds it (no command runs)."""
    from formation_jax._cli.main import _build_parser

    parser = _build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _option(command: str, option: str) -> argparse.Action | None:
    return _commands()[command]._option_string_actions.get(option)


# --- the CLI options a page mentions, each with the command (or other program) it is mentioned with ---------------

OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:-[a-z0-9]+)*(?![\w])")  # not --xla_... (XLA_FLAGS) nor --8<--
EXTERNAL = re.compile(r"(?<![\w/.-])(?:mkdocs|pip3?|pytest|ruff|python3? -m (?:pytest|pip|venv))(?![\w-])")
SCRIPT = re.compile(r"(?<![\w/.-])((?:benchmarks|examples)/[\w/]+\.py)")
CODE_SPAN = re.compile(r"`([^`]+)`")
FENCE = re.compile(r"^\s*(```|~~~)")


@functools.cache
def _command_mention() -> re.Pattern:
    subs = "|".join(map(re.escape, _commands()))
    return re.compile(rf"(?<![\w/.$~-])(?:formation-jax|python3? -m formation_jax)(?:\s+({subs}))?(?![\w/\[-])")


def _units(text: str) -> list[tuple[str, str]]:
    """A page as (kind, text) in reading order: "code" (a line of a fenced block), "heading", "prose" (a
    sentence, a list item's sentence or a table row). HTML comments are left out."""
    units: list[tuple[str, str]] = []
    para: list[str] = []

    def flush():
        if para:
            joined = " ".join(line.strip() for line in para)
            units.extend(("prose", s) for s in re.split(r"(?<=[.!?])\s+(?=[A-Z`(\[*])", joined))
            para.clear()

    code = False
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    for line in text.splitlines():
        if FENCE.match(line):
            flush()
            code = not code
        elif code:
            units.append(("code", line))
        elif not line.strip():
            flush()
        elif line.lstrip().startswith("#"):
            flush()
            units.append(("heading", line.strip()))
        elif line.lstrip().startswith("|"):  # a table row
            flush()
            units.append(("prose", line.strip()))
        else:
            if re.match(r"\s*(?:[-*]|\d+\.) ", line):  # a list item starts a paragraph
                flush()
            para.append(line)
    flush()
    return units


def _mentions(kind: str, text: str) -> tuple[list[tuple[int, tuple, bool]], list[tuple[int, str, int]]]:
    """In one unit: the programs mentioned, as (position, context, strong), and the options, as (position,
    option, end of its code span). A context is ("command", name), ("all",) (``formation-jax`` itself),
    ("script", path) or ("external",). Strong mentions carry over to the following units; a bare subcommand name
    in prose (`simulate`) holds only for its own sentence."""
    spans = [(0, text)] if kind == "code" else [(m.start(1), m.group(1)) for m in CODE_SPAN.finditer(text)]
    mentions, options = [], []
    for start, span in spans:
        for m in _command_mention().finditer(span):
            mentions.append((start + m.start(), ("command", m.group(1)) if m.group(1) else ("all",), True))
        for m in EXTERNAL.finditer(span):
            mentions.append((start + m.start(), ("external",), True))
        for m in SCRIPT.finditer(span):
            mentions.append((start + m.start(), ("script", m.group(1)), True))
        bare = re.fullmatch(rf"({'|'.join(_commands())})(?:\s+(?:--|\[|[A-Z]).*)?", span.strip())
        if bare and kind != "code":
            mentions.append((start, ("command", bare.group(1)), kind == "heading"))
        end = start + len(span) + 1
        options.extend((start + m.start(), m.group(0), end) for m in OPTION.finditer(span))
    return sorted(mentions), options


def _context(position: int, mentions, carried) -> list:
    """The contexts an option (or a phrase) at ``position`` of a unit may belong to, the likeliest first: the
    nearest mention before it in the unit, else the nearest after it, else the one carried from the units before.
    A bare subcommand name (`simulate`) may be a noun ("`tune`'s gradient"): the carried context is a second
    choice then."""
    before = [(c, s) for p, c, s in mentions if p < position]
    after = [(c, s) for p, c, s in mentions if p >= position]
    near = before[-1] if before else after[0] if after else None
    if near is None:
        return [carried]
    return [near[0]] if near[1] or carried is None or carried == near[0] else [near[0], carried]


def _check_option(ctx, option: str, said: str | None) -> str | None:
    """What is wrong with ``option`` in context ``ctx`` (None: nothing); ``said``: the default the page gives."""
    if ctx is None:
        return None if any(_option(c, option) for c in _commands()) else "no subcommand has it"
    if ctx[0] == "external":
        return None
    if ctx[0] == "all":
        return None if all(_option(c, option) for c in _commands()) else "not an option of every subcommand"
    if ctx[0] == "script":
        path = ROOT / ctx[1]
        if not path.is_file():
            return f"{ctx[1]} does not exist"
        source = path.read_text(encoding="utf-8")
        return None if f'"{option}"' in source or f"'{option}'" in source else f"{ctx[1]} has no such option"
    action = _option(ctx[1], option)
    if action is None:
        return f"`formation-jax {ctx[1]}` has no such option"
    if said is not None and not (isinstance(action.default, str)
                                 and os.path.normpath(said) == os.path.normpath(action.default)):
        return f"`formation-jax {ctx[1]}`'s default is {action.default!r}, the page says {said!r}"
    return None


def _option_problems(page: str, text: str) -> list[str]:
    """Every option the page names that the command (or script) it is named with does not have; a default the
    page gives (`--out`, default `x`) that is not the parser's; a progress bar said to be shown by a command whose
    bar is opt-in (``--progress``, off by default) in a sentence that does not name ``--progress``."""
    problems = []
    carried = None
    for kind, unit in _units(text):
        mentions, options = _mentions(kind, unit)
        for position, option, end in options:
            said = re.match(r"\s*[,(]\s*\(?default:?\s+(?:`([^`]+)`|(the working folder))", unit[end:])
            said = None if not said or option == "--help" else said.group(1) or "."
            found = [_check_option(ctx, option, said) for ctx in _context(position, mentions, carried)]
            if all(found):
                problems.append(f"{page}: {option} in {unit.strip()[:100]!r}: {found[0]}")
        if kind == "prose":
            for m in re.finditer(r"\bshows?\b(?:(?!\. ).)*?\bprogress bar", unit):
                ctx = _context(m.end(), mentions, carried)[0]
                if ctx and ctx[0] == "command":
                    opt_in = _option(ctx[1], "--progress")
                    if opt_in is not None and opt_in.default is False and "`--progress`" not in unit:
                        problems.append(f"{page}: {unit.strip()[:120]!r}: `formation-jax {ctx[1]}` shows its "
                                        "progress bar only with --progress (off by default)")
        strong = [c for _, c, s in mentions if s]
        carried = strong[-1] if strong else carried
    return problems


def test_every_cli_option_in_the_docs_exists_with_its_command():
    problems = [p for page, text in _pages().items() for p in _option_problems(page, text)]
    assert not problems, "\n".join(problems)


def test_the_option_check_catches_false_statements():
    """The check above can fail: options a command lacks, a wrong default, and the old text of
    getting-started.md, which said that `simulate` shows a progress bar."""
    assert _option_problems("t", "```\nformation-jax simulate [--out FILE.csv] [--oem FILE.oem]\n```\n") == []
    assert _option_problems("t", "`formation-jax tune` writes `--out`; `simulate --oem FILE.oem` an OEM.") == []
    assert _option_problems("t", "`--no-cache` (every subcommand of `formation-jax`)") == []
    assert _option_problems("t", "`benchmarks/gradients.py` runs it only at 50 s (`--backsolve-horizons`).") == []
    false = [
        "`formation-jax tune X.toml --progress`",
        "`formation-jax simulate` writes the CSV (`--output`, default `./trajectory.csv`).",
        "Without a scenario, `formation-jax simulate` runs the seed. It writes the trajectory CSV (`--out`, "
        "default `./traj.csv`).",
        "Every subcommand of `formation-jax` takes `--plots`.",
        "`benchmarks/gradients.py` runs it only at 50 and 100 s (`--backsolve-horizon`).",
        "Without a scenario, `formation-jax simulate` runs the seed.\n\nIt shows a progress bar while integrating "
        "and prints where it wrote its files.",
    ]
    for text in false:
        assert _option_problems("t", text), text


# --- the index: the README's introduction and feature list, and every page of the site ---------------------------

def _intro(text: str) -> str:
    return _normalized(_paragraph(text, "It integrates the nonlinear relative translation"))


def test_index_introduction_is_the_readme_s():
    assert _intro(INDEX.read_text(encoding="utf-8")) == _intro(README.read_text(encoding="utf-8"))


# --- where the perturbations act: on the followers, and on the leader too with `[perturbations] leader = true` -----

CONCEPTS = DOCS / "concepts.md"
VALIDATION = DOCS / "validation.md"
LEADER_PAGES = (README, INDEX, GETTING_STARTED, CONCEPTS, VALIDATION)
"""The pages that say where the perturbations act (README.md, the overview, the first simulation, Concepts,
Validation), scanned with the scenario reference the hooks generate."""

KEPLERIAN_ONLY = re.compile(
    r"(?:on|to) the followers? only|only (?:on|to) the followers?"           # the perturbations on the followers
    r"|(?:J2|drag|perturbations?)\b[^.;:]*?\bon (?:the|each) followers?\b"  # (alone, unless the leader is named)
    r"|leader is Keplerian|(?:its|the leader's) orbit is Keplerian|no perturbation acts on (?:it|the leader)"
    r"|exact for a Keplerian leader",
    re.I)
"""A statement that the leader is Keplerian, or that the perturbations act on the followers (alone)..."""
LEADER_TOO = re.compile(
    r"leader = true|perturbations\.leader|perturbed leader|perturbed too|leader too|leader as on|\bthe seed\b"
    r"|\bby default\b",
    re.I)
"""... is true today only in a sentence that also names the perturbed leader, or says that it is the default (the
seed's case)."""


def _keplerian_only_problems(page: str, text: str) -> list[str]:
    """Every sentence (list item's sentence, table row, line of code) of ``text`` that says the leader is Keplerian
    or that the perturbations act on the followers, without a word for `[perturbations] leader = true` or the
    default."""
    return [f"{page}: {unit.strip()[:140]!r}" for _, unit in _units(text)
            if KEPLERIAN_ONLY.search(unit) and not LEADER_TOO.search(unit)]


def test_overview_says_where_the_perturbations_act():
    """The schema has `[perturbations] leader` (default false: the seed's Keplerian leader): the pages say that
    the perturbations act on the followers and optionally on the leader, and that the model is exact for both
    kinds of leader; the scenario reference (the hooks' notes) says the same; and no sentence of these pages says
    that the leader is Keplerian, or the perturbations on the followers only, without naming `leader = true` or
    the default."""
    kind, default = SCHEMA["perturbations"]["leader"]
    assert (kind, default) == ("bool", False)
    for path in (README, INDEX):
        intro = _intro(path.read_text(encoding="utf-8"))
        assert "drag on the followers, and optionally on the leader too" in intro, path.name
        assert "exact for a Keplerian or a perturbed leader" in intro, path.name
        assert "of every spacecraft" in intro, path.name

    concepts = CONCEPTS.read_text(encoding="utf-8")
    intro = _normalized(_paragraph(concepts, "formation-jax integrates the nonlinear relative translation"))
    assert "drag on the followers, and optionally on the leader too (`[perturbations] leader = true`" in intro
    perturbations = _normalized(_section(concepts, "Perturbations"))
    assert "and with `[perturbations] leader = true` on the leader too" in perturbations
    assert "by default (`leader = false`) the leader is Keplerian" in perturbations
    assert 'and on a `"free"` leader when `leader = true`' in perturbations  # the gravity-gradient torque
    opening = _normalized(_paragraph(VALIDATION.read_text(encoding="utf-8"), "`tests/` checks the physics"))
    assert "exact (not a linearisation) for a Keplerian or a perturbed leader" in opening
    assert "independent propagation of every spacecraft" in opening
    assert "The default leader is Keplerian" in opening

    hooks = _hooks()
    notes = {section: _normalized(note) for section, note in hooks.SECTION_NOTES.items()}
    assert "`perturbations.leader` is on" in notes["orbit"] and "osculating elements" in notes["orbit"]
    assert "By default its orbit is Keplerian" in notes["leader"]
    assert "`perturbations.leader = true` the enabled perturbations act on it too" in notes["leader"]
    assert "on the leader too when `leader = true`" in notes["perturbations"]
    assert f"by default (`leader = {hooks._toml(default)}`) the leader is Keplerian" in notes["perturbations"]
    assert f"`{hooks._toml(not default)}`: the same perturbations act on the leader too" in \
        hooks.DESCRIPTIONS["perturbations.leader"]

    texts = {str(p.relative_to(ROOT)): _page(p) for p in LEADER_PAGES}
    texts["the scenario reference (docs/hooks.py)"] = hooks.render_scenario_reference()
    problems = [p for page, text in texts.items() for p in _keplerian_only_problems(page, text)]
    assert not problems, "the leader is perturbed with `[perturbations] leader = true`:\n" + "\n".join(problems)


def test_the_perturbation_check_catches_the_old_text(monkeypatch):
    """The scan above fails on what these pages said before `[perturbations] leader` (the old text of Concepts,
    Validation and the scenario reference's notes), and passes the true statements that name the default or the
    perturbed leader."""
    old = {
        "concepts.md's introduction": "The equations are those of Svendsen et al. (seed 002: eqs. (19), (28), "
                                      "(30)-(31)), with J2 and atmospheric drag on the followers, integrated by "
                                      "diffrax.",
        "concepts.md's Perturbations": "## Perturbations\n\nOn the followers only (seed 002 Sec. 4), as "
                                       "`shared/spec/conventions.md` states them:\n",
        "validation.md's opening": "`tests/` checks the physics, not just shapes. The relative model is exact for a "
                                   "Keplerian leader (not a linearisation), so the arbiter is an independent "
                                   "propagation of both spacecraft in ECI.",
        "the old [leader] note": "The leader spacecraft. Its orbit is Keplerian: no perturbation acts on it.",
        "the old [perturbations] note": "Perturbations on the followers only; the leader is Keplerian.",
    }
    for what, text in old.items():
        assert _keplerian_only_problems(what, text), what
    true = [
        "J2 and drag act on the follower only and the leader is Keplerian, as in the seed (`[perturbations] leader "
        "= true` puts them on the leader too).",
        "- **The leader**: by default its orbit is Keplerian: no perturbation acts on it.",
        "The relative model is exact for a Keplerian or a perturbed leader.",
        "- every enabled perturbation acts on the leader as on the followers: J2 and drag on its orbit;",
        "The seed puts J2 and drag on the follower only and keeps the leader Keplerian.",
    ]
    for text in true:
        assert not _keplerian_only_problems("t", text), text

    hooks = _hooks()
    monkeypatch.setitem(hooks.SECTION_NOTES, "leader", old["the old [leader] note"])
    monkeypatch.setitem(hooks.SECTION_NOTES, "perturbations", old["the old [perturbations] note"])
    assert len(_keplerian_only_problems("scenario", hooks.render_scenario_reference())) == 2


def test_index_feature_list_is_the_readme_s(site):
    index = INDEX.read_text(encoding="utf-8")
    assert FEATURES_SNIPPET in _section(index, "What it does"), "docs/index.md includes README.md's feature list"
    features = _snippet("README.md", "features")
    assert _normalized(features) == _normalized(_section(README.read_text(encoding="utf-8"), "What it does")
                                                .replace("<!-- --8<-- [start:features] -->", "")
                                                .replace("<!-- --8<-- [end:features] -->", "")), \
        "README.md's features section is its whole feature list"
    leads = re.findall(r"^- \*\*(.+?)\*\*", features, re.MULTILINE)
    assert len(leads) >= 5, leads
    html = (site / "index.html").read_text(encoding="utf-8")
    missing = [lead for lead in leads if f"<strong>{lead}</strong>" not in html]
    assert not missing, f"the site's home page lacks the README's features {missing}"


def test_index_links_every_page_of_the_site_in_nav_order():
    nav = re.findall(r"^  - (.+?): (\S+\.md)$", (ROOT / "mkdocs.yml").read_text(encoding="utf-8"), re.MULTILINE)
    assert nav[0][1] == "index.md"
    table = re.findall(r"^\| \[(.+?)\]\((\S+\.md)\) \|", _section(INDEX.read_text(encoding="utf-8"),
                                                                 "Where to read on"), re.MULTILINE)
    assert table == nav[1:]


# --- getting-started.md: the first simulation, the Python API, the XLA options, the notebooks ---------------------

def test_getting_started_describes_the_seed_scenario_and_the_command_s_output():
    import tomllib

    from formation_jax._cli import early
    from formation_jax._constants import MU_EARTH, R_EARTH
    from formation_jax._io.trajectory import CSV_HEADER
    from formation_jax.plots.roe import FIG_ROE
    from formation_jax.plots.trajectory import FIG_ROTATION, FIG_TRANSLATION

    text = GETTING_STARTED.read_text(encoding="utf-8")
    first = _normalized(_section(text, "The first simulation"))
    seed = tomllib.loads((ROOT / "formation_jax" / "data" / "seed_scenario.toml").read_text(encoding="utf-8"))
    orbit, leader, (follower,), pert, simulation = (seed[k] for k in ("orbit", "leader", "followers",
                                                                      "perturbations", "simulation"))
    J = leader["inertia_kg_m2"]
    # where the perturbations act: the seed's flags, and the schema's default for the leader
    on = " and ".join(name for name, key in (("J2", "j2"), ("drag", "drag")) if pert.get(key, True))
    leader_perturbed = pert.get("leader", SCHEMA["perturbations"]["leader"][1])
    a = (R_EARTH + orbit["perigee_altitude_km"] * 1e3) / (1.0 - orbit["eccentricity"])
    period = 2.0 * math.pi * math.sqrt(a**3 / MU_EARTH)
    said = {
        "the orbit": f"e = {orbit['eccentricity']:g}, i = {orbit['inclination_deg']:g} deg orbit with a "
                     f"{orbit['perigee_altitude_km']:g} km perigee",
        "the leader": f"mass of {leader['mass_kg']:g} kg and J = diag({J[0][0]:g}, {J[1][1]:g}, {J[2][2]:g}) kg m^2",
        "the perturbations": f"{on} act on the follower "
                             + ("and the leader" if leader_perturbed else "only and the leader is Keplerian"),
        "the horizon": f"one orbit ({simulation['duration_s']:g} s)",
        "the CSV header": f"`{CSV_HEADER}`",
        **{f"the figure {name}": f"`{name}`" for name in (FIG_TRANSLATION, FIG_ROTATION, FIG_ROE)},
    }
    problems = [f"{what}: not {phrase!r}" for what, phrase in said.items() if phrase not in first]
    assert not problems, "\n".join(problems)
    assert abs(simulation["duration_s"] / period - 1.0) < 0.01, "one orbit"
    assert follower["initial"]["position_m"] == [0.0, -10.0, 0.0] and "10 m behind it along-track" in first
    if "of the same mass and inertia" in first:
        assert (follower["mass_kg"], follower["inertia_kg_m2"]) == (leader["mass_kg"], J)
    assert len(early.FIGURES["simulate"]) == 3 and "three figures" in _section(text, "Install and run the main job")


def test_getting_started_gives_simulate_s_signature_and_defaults():
    import inspect

    from formation_jax._solve.simulate import simulate

    text = GETTING_STARTED.read_text(encoding="utf-8")
    parts = []
    for p in inspect.signature(simulate).parameters.values():
        if p.kind is inspect.Parameter.KEYWORD_ONLY and "*" not in parts:
            parts.append("*")  # the keyword-only marker, before the first keyword-only parameter
        parts.append(p.name if p.default is inspect.Parameter.empty else f"{p.name}={p.default!r}")
    shown = f"simulate({', '.join(parts)})"
    assert f"`{shown}`" in text
    from formation_jax._solve.ode import DEFAULT_SOLVER, solve_ode

    assert f"the default solver is `diffrax.{DEFAULT_SOLVER.__name__}()`" in text
    assert "diffrax.RecursiveCheckpointAdjoint() if adjoint is None" in inspect.getsource(solve_ode)
    assert "the default adjoint is `diffrax.RecursiveCheckpointAdjoint()`" in text


def test_getting_started_names_the_xla_options_and_their_versions():
    from formation_jax import _xla_flags as xf

    text = _normalized(GETTING_STARTED.read_text(encoding="utf-8"))
    assert f"`{xf.with_option('')}`" in text
    assert f"`{xf.with_fusion_option('')}`" in text
    version = "{}.{}".format
    (lo, hi), (flo, fhi) = xf.MEASURED, xf.FUSION_MEASURED
    assert f"the loop option on {version(*lo)} to {version(*hi)}" in text
    assert f"the emitter option on {version(*flo)}" + ("" if flo == fhi else f" to {version(*fhi)}") in text
    assert f"`{xf.OPT_OUT}=1` leaves `XLA_FLAGS` alone" in text


def test_getting_started_lists_every_notebook():
    listed = re.findall(r"^- `notebooks/(\S+\.ipynb)`", _section(GETTING_STARTED.read_text(encoding="utf-8"),
                                                                 "Notebooks"), re.MULTILINE)
    assert listed == sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
