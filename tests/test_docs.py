"""The documentation: the API reference builds clean, links stay inside the repository, and
docs/design.md names only what exists."""

from __future__ import annotations

import importlib
import importlib.util
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKDOWN = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _build_api():
    spec = importlib.util.spec_from_file_location("build_api", ROOT / "docs" / "build_api.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build_api = _build_api()


def test_api_reference_builds_without_warnings_or_broken_references(tmp_path):
    pytest.importorskip("pdoc")  # the dev extra
    problems = build_api.build(tmp_path)
    assert problems == [], "\n".join(problems)
    assert (tmp_path / "index.html").is_file()
    # Every page is reachable: the navigation lists each package's child modules.
    top, tasks = (tmp_path / "jaxasm.html").read_text(), (tmp_path / "jaxasm/sim/tasks.html")
    for page in ("dmp", "pi2", "asm", "gp", "sim", "skills", "distributed", "compile_cache"):
        assert (tmp_path / "jaxasm" / f"{page}.html").is_file(), page
        assert f'href="jaxasm/{page}.html"' in top, page
    assert 'href="tasks/gradients.html"' in tasks.read_text()
    # Cross-references became links: the qualified name in jaxasm.skills.library's docstrings.
    library = (tmp_path / "jaxasm/skills/library.html").read_text()
    assert '<a href="../dmp.html#shape_correlation">jaxasm.dmp.shape_correlation</a>' in library


def test_checker_reports_broken_references_and_warnings(tmp_path, monkeypatch):
    """A package with each kind of problem, and with the things that must not be reported."""
    pytest.importorskip("pdoc")
    package = tmp_path / "docfixture_broken"
    package.mkdir()
    (package / "__init__.py").write_text(
        textwrap.dedent(
            '''\
            """Fixture. Fine: ``docfixture_broken.real``, :func:`real`, :class:`Pair`.

            Broken: ``docfixture_broken.missing``, :func:`not_here`,
            :class:`docfixture_broken.Nope`.
            """

            from __future__ import annotations

            from typing import NamedTuple


            class Pair(NamedTuple):
                """Forward references in a NamedTuple: pdoc issue 765, not a problem."""

                left: Later
                right: Later


            class Later:
                """Defined after its use in an annotation."""


            def real(x: int) -> int:
                """A function that exists; see also ``docfixture_broken.real`` and `real()`."""
                return x


            def badly_annotated(x: Undefined) -> None:  # noqa: F821
                """Its annotation names nothing."""
            '''
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    problems = build_api.build(tmp_path / "out", ["docfixture_broken"])
    text = "\n".join(problems)
    assert "`docfixture_broken.missing` does not resolve" in text
    assert ":func:`not_here` does not resolve" in text
    assert ":class:`docfixture_broken.Nope` does not resolve" in text
    assert "Undefined" in text and "badly_annotated" in text  # pdoc's annotation warning
    assert "docfixture_broken.real`" not in text and ":func:`real`" not in text
    assert "Pair" not in text and "Later" not in text  # the NamedTuple false positive dropped
    assert len(problems) == 4, text  # Nope once, as a role, not again as a qualified name
    assert (tmp_path / "out" / "docfixture_broken.html").is_file()


def test_checker_refuses_an_empty_module_list(tmp_path):
    with pytest.raises(ValueError, match="modules"):
        build_api.build(tmp_path, [])


# --- Markdown: relative links resolve to files inside the repository -------------------------

_INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", re.MULTILINE)
_HTML_LINK = re.compile(r"""<(?:a|img)\s[^>]*(?:href|src)=["']([^"']+)["']""", re.IGNORECASE)


def markdown_links(text: str) -> list[str]:
    """Link targets of a markdown text (inline, reference-style and HTML), fenced code left out."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.MULTILINE | re.DOTALL)
    return [
        m.group(1) for rx in (_INLINE_LINK, _REFERENCE_LINK, _HTML_LINK) for m in rx.finditer(text)
    ]


def link_problems(path: Path, root: Path = ROOT) -> list[str]:
    """Relative links of the markdown file ``path`` that miss or leave ``root``."""
    problems = []
    text = path.read_text()
    if "../shared" in text:
        problems.append(f"{path.name}: mentions ../shared (outside the repository)")
    for target in markdown_links(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
            continue  # https:, mailto:, an anchor on the same page
        file_part = target.split("#")[0].split("?")[0]
        resolved = (path.parent / file_part).resolve()
        if not resolved.is_relative_to(root.resolve()):
            problems.append(f"{path.name}: {target} leaves the repository")
        elif not resolved.exists():
            problems.append(f"{path.name}: {target} does not exist")
    return problems


@pytest.mark.parametrize("path", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_markdown_links_resolve_inside_the_repository(path):
    assert link_problems(path) == []


def test_link_checker_catches_missing_and_escaping_links(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "ok.md").write_text("x")
    page = tmp_path / "docs" / "page.md"
    page.write_text(
        "[fine](ok.md#part) [web](https://example.org) [anchor](#top)\n"
        "[gone](missing.md) [out](../../outside.md) see ../shared/DESIGN.md\n"
        "```\n[in a code block](nowhere.md)\n```\n"
        '[ref]: ./also-missing.md\n<img src="pic.png">\n'
    )
    problems = link_problems(page, root=tmp_path)
    assert problems == [
        "page.md: mentions ../shared (outside the repository)",
        "page.md: missing.md does not exist",
        "page.md: ../../outside.md leaves the repository",
        "page.md: ./also-missing.md does not exist",
        "page.md: pic.png does not exist",
    ]


# --- docs/design.md names only what exists ------------------------------------------------------


def resolve(dotted: str):
    """The object a dotted ``jaxasm...`` name refers to (longest importable module, then
    attributes); raises ``LookupError`` naming what is missing."""
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:split]))
        except ModuleNotFoundError:
            continue
        for i, attr in enumerate(parts[split:], start=split):
            if not hasattr(obj, attr):
                raise LookupError(f"{'.'.join(parts[:i])} has no attribute {attr!r}")
            obj = getattr(obj, attr)
        return obj
    raise LookupError(f"no module {parts[0]!r}")


def bullet_head_spans(line: str) -> list[str]:
    """Backticked spans that a bullet lists before its description starts: spans outside
    parentheses, before the first ``:`` or ``.`` outside backticks and parentheses."""
    spans, depth, i = [], 0, 0
    while i < len(line):
        c = line[i]
        if c == "`":
            j = line.find("`", i + 1)
            if j < 0:
                break
            if depth == 0:
                spans.append(line[i + 1 : j])
            i = j + 1
            continue
        if c == "(":
            depth += 1
        elif c == ")":
            depth = max(depth - 1, 0)
        elif depth == 0 and c in ":." and (i + 1 == len(line) or line[i + 1] == " "):
            break
        i += 1
    return spans


def design_names(text: str) -> list[tuple[str, str]]:
    """``(name, where)`` pairs that docs/design.md promises exist, as dotted names.

    Every backticked ``jaxasm.x.y``; and, in a ``### `jaxasm.x``` section, the names that a
    bullet lists first (``- `fit(...)`, `predict(...)`: ...``): its first span and every later
    one that is a bare name or a call, before the description (:func:`bullet_head_spans`), in
    that module.
    """
    names, section = [], None
    for line in text.splitlines():
        if heading := re.match(r"^#{2,3}\s", line):
            found = re.search(r"`(jaxasm[\w.]*)`", line)
            section = found.group(1) if found and heading.group(0).startswith("###") else None
            continue
        for span in re.findall(r"`(jaxasm(?:\.\w+)+)", line):
            names.append((span, "qualified"))
        if section and line.startswith("- "):
            for k, span in enumerate(bullet_head_spans(line[2:])):
                name = re.match(r"[A-Za-z_][\w.]*", span)
                if not name or span.startswith("jaxasm") or re.match(r"[\w.]*\s*[=/]", span):
                    continue
                rest = span[name.end() :]
                if k == 0 or (rest == "" and "." not in span) or rest.startswith("("):
                    names.append((f"{section}.{name.group(0)}", section))
    return names


def test_design_names_exist():
    names = design_names((ROOT / "docs" / "design.md").read_text())
    assert len(names) > 40  # the parser found the API lists
    missing = []
    for name, where in names:
        try:
            resolve(name)
        except LookupError as e:
            missing.append(f"{name} ({where}): {e}")
    assert missing == []


def test_design_name_checker_catches_a_stale_name():
    text = "### `jaxasm.dmp`\n- `fit(config)`, `no_such_function(x)`: words `jaxasm.gp.nothing`\n"
    names = design_names(text)
    assert ("jaxasm.dmp.fit", "jaxasm.dmp") in names
    assert ("jaxasm.dmp.no_such_function", "jaxasm.dmp") in names
    assert ("jaxasm.gp.nothing", "qualified") in names
    with pytest.raises(LookupError, match="no_such_function"):
        resolve("jaxasm.dmp.no_such_function")
    with pytest.raises(LookupError, match="nothing"):
        resolve("jaxasm.gp.nothing")
