"""Build jaxasm's API reference from its docstrings with pdoc, and check it.

Usage (from the repository root, with the ``dev`` extra installed)::

    python docs/build_api.py                 # writes docs/api/ (open docs/api/index.html)
    python docs/build_api.py -o /tmp/api     # somewhere else

It documents every public module of ``jaxasm`` (every module whose dotted name has no part
starting with ``_``; ``python -m pdoc jaxasm`` alone would stop at the top-level ``__all__``) in
pdoc's Google docstring format (``Args:`` sections, reStructuredText roles and literals), and
exits with status 1, listing the problems, if

- pdoc warns (a module that fails to import, an ``__all__`` entry that does not resolve, a type
  annotation it cannot evaluate, ...), except for pdoc's known false positive on postponed
  annotations of ``NamedTuple`` fields (pdoc issue 765), which is re-checked here with
  ``typing.get_type_hints`` and only then dropped; or
- a cross-reference in a docstring is broken: a fully qualified name in backticks
  (``jaxasm.dmp.rollout``) or a Sphinx role (``:func:`fit```, ``:class:`GPModel```) that pdoc
  cannot link to a documented object on the page where the docstring is shown.

``tests/test_docs.py`` runs :func:`build` into a temporary folder and asserts no problems.
"""

from __future__ import annotations

import argparse
import html
import importlib
import pkgutil
import re
import sys
import typing
import warnings
from collections.abc import Sequence
from pathlib import Path

DEFAULT_OUT = Path(__file__).resolve().parent / "api"
TEMPLATES = Path(__file__).resolve().parent / "pdoc-templates"  # navigation lists all modules

# A Sphinx role as pdoc's reStructuredText conversion knows it (pdoc.docstrings.rst).
_ROLE = re.compile(r"(?::py)?:(mod|func|data|const|class|meth|attr|exc|obj):`([^`]+)`")
# pdoc issue 765: forward references in NamedTuple fields are evaluated in the namespace of the
# generated __new__ (collections' exec), so every postponed annotation "fails".
_NAMEDTUPLE_FALSE_POSITIVE = re.compile(
    r"^Error parsing type annotation .* for (?P<owner>[\w.]+)\.(?:__init__|\w+)\. Import of "
)


def public_modules(package: str = "jaxasm") -> list[str]:
    """Dotted names of ``package`` and all its submodules without a ``_``-prefixed part (sorted).

    Imports each of them and resolves every name in its ``__all__``, so a module that does not
    import or exports a name it lacks raises here (its traceback is the clearest report).
    """
    root = importlib.import_module(package)
    names = [package]
    for info in pkgutil.walk_packages(getattr(root, "__path__", []), prefix=f"{package}."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        names.append(info.name)
    for name in names:
        module = importlib.import_module(name)
        # Resolve lazy exports (jaxasm.sim's module __getattr__): pdoc reads __all__ names from
        # the module's __dict__. An __all__ name that does not resolve raises AttributeError here.
        for attr in getattr(module, "__all__", ()):
            getattr(module, attr)
    return sorted(names)


def _namedtuple_false_positive(message: str) -> bool:
    """Whether ``message`` is pdoc issue 765 on a NamedTuple whose annotations do resolve."""
    match = _NAMEDTUPLE_FALSE_POSITIVE.match(message)
    if not match:
        return False
    module_name, _, qualname = match["owner"].rpartition(".")
    while module_name:
        try:
            obj = importlib.import_module(module_name)
            break
        except ImportError:
            module_name, _, head = module_name.rpartition(".")
            qualname = f"{head}.{qualname}"
    else:
        return False
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
    if not (isinstance(obj, type) and issubclass(obj, tuple) and hasattr(obj, "_fields")):
        return False
    try:
        typing.get_type_hints(obj)
    except Exception:  # noqa: BLE001 - any failure means the warning is real
        return False
    return True


def _role_text(kind: str, name: str) -> str:
    # pdoc.docstrings.rst renders :func:`x` / :meth:`x` as `x()`, every other role as `x`.
    name = name.strip().lstrip("~")
    return f"{name}()" if kind in ("func", "meth") else name


def build(
    out_dir: str | Path,
    modules: Sequence[str] | None = None,
) -> list[str]:
    """Render the API reference of ``modules`` into ``out_dir``; return the problems found.

    ``modules``: dotted module names (default :func:`public_modules` of ``jaxasm``). The fully
    qualified names checked as cross-references are those starting with one of their top-level
    packages. Returns one line per problem (an empty list: a clean build): pdoc's warnings (see
    the module docstring for the one false positive dropped) and broken cross-references, each
    as ``page: object: `reference` does not resolve``.
    """
    import jinja2
    import pdoc.doc
    import pdoc.render

    modules = list(public_modules() if modules is None else modules)
    if not modules:
        raise ValueError("modules: need at least one module to document")
    out_dir = Path(out_dir)
    roots = sorted({name.split(".")[0] for name in modules})
    qualified = re.compile(
        r"<code>((?:" + "|".join(map(re.escape, roots)) + r")(?:\.\w+)+(?:\(\))?)</code>"
    )
    problems: list[str] = []

    pdoc.render.configure(
        docformat="google", search=True, show_source=True, template_directory=TEMPLATES
    )
    linkify = pdoc.render.env.filters["linkify"]

    @jinja2.pass_context
    def checking_linkify(context, code, namespace="", shorten=True):
        out = linkify(context, code, namespace=namespace, shorten=shorten)
        if shorten:  # a signature or an annotation; docstrings come with shorten=False
            return out
        module = context["module"]
        doc = module.get(namespace) if namespace else module
        where = f"{module.modulename}: {doc.fullname if doc is not None else namespace}"
        reported = set()
        for kind, name in _ROLE.findall(doc.docstring if doc is not None else ""):
            text = _role_text(kind, name)
            if f"<code>{html.escape(text)}</code>" in str(out):
                problems.append(f"{where}: :{kind}:`{name}` does not resolve")
                reported.add(text)
        for name in qualified.findall(str(out)):
            if name not in reported:
                problems.append(f"{where}: `{name}` does not resolve")
        return out

    pdoc.render.env.filters["linkify"] = checking_linkify
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            all_modules = {name: pdoc.doc.Module.from_name(name) for name in modules}
            for module in all_modules.values():
                page = out_dir / f"{module.fullname.replace('.', '/')}.html"
                page.parent.mkdir(parents=True, exist_ok=True)
                page.write_text(pdoc.render.html_module(module, all_modules), encoding="utf-8")
            (out_dir / "index.html").write_text(
                pdoc.render.html_index(all_modules), encoding="utf-8"
            )
            (out_dir / "search.js").write_text(
                pdoc.render.search_index(all_modules), encoding="utf-8"
            )
    finally:
        pdoc.render.env.filters["linkify"] = linkify
    for warning in caught:
        message = str(warning.message)
        if not _namedtuple_false_positive(message):
            problems.append(f"pdoc warning ({warning.category.__name__}): {message}")
    return list(dict.fromkeys(problems))  # a docstring shown on two pages reports each page once


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: build into ``-o DIR`` (default ``docs/api``); status 1 on any problem."""
    parser = argparse.ArgumentParser(
        prog="python docs/build_api.py", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "-o", "--out", default=str(DEFAULT_OUT), help="output folder (default: docs/api)"
    )
    args = parser.parse_args(argv)
    problems = build(args.out)
    for line in problems:
        print(line, file=sys.stderr)
    index = Path(args.out) / "index.html"
    if problems:
        print(f"{len(problems)} problem(s); reference written to {index}", file=sys.stderr)
        return 1
    print(f"wrote {index}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
