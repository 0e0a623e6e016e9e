"""The documentation names only what exists.

Every module, class and function that the docs, the README and the changelog name must be there:
a reader who copies a name from a page into Python or into a search of the source must find it.
Three forms are checked:

* dotted names in inline code: ``adaptive_ies.online.OnlineController``,
  ``adaptive_ies.simulation.equations.plant_rhs`` (a module, then attributes);
* source paths with a name: ``simulation/equations.py: plant_rhs``, ``online/kernel.py: step_core``;
* short names, ``module.attribute``, whose first part is the last part of one of the package's
  modules: ``equations.loop_rhs``, ``kernel.dopri5_interval``, ``studies.reproduce.warm_up``;
  the attribute must exist in one module of that name;

plus the names the examples import (``from adaptive_ies.online.controller import OnlineController``
in a code block), the ``::: adaptive_ies...`` directives of the API pages, and the benchmark scripts
the docs name. The site itself is built (strictly: a broken link or a bad docstring fails it) by
``mkdocs build --strict`` in ``.ci/run``.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import adaptive_ies

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md", ROOT / "CHANGELOG.md"]

_FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
_SPAN = re.compile(r"`([^`\n]+)`")
_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_DOTTED = re.compile(rf"^adaptive_ies(?:\.{_IDENT})*$")
_SHORT = re.compile(rf"^({_IDENT})((?:\.{_IDENT})+)$")
_PATH = re.compile(rf"(?:adaptive_ies/)?((?:{_IDENT}/)*{_IDENT})\.py:\s*({_IDENT})")
_CALL = re.compile(rf"^({_IDENT}(?:\.{_IDENT})+)\(")
_DIRECTIVE = re.compile(r"^:::\s*(\S+)", re.MULTILINE)
_IMPORT = re.compile(r"^\s*from (adaptive_ies(?:\.\w+)*) import (\([^)]*\)|[^\n#]*)", re.MULTILINE)
_BENCH = re.compile(r"benchmarks/(\w+\.py)")


def _modules() -> dict[str, object]:
    """Every module of the package by its dotted name (imported: the names are checked on them)."""
    mods = {"adaptive_ies": adaptive_ies}
    for info in pkgutil.walk_packages(adaptive_ies.__path__, "adaptive_ies."):
        if info.name.endswith("__main__"):  # importing it runs the command line
            continue
        mods[info.name] = importlib.import_module(info.name)
    return mods


MODULES = _modules()
BY_BASENAME: dict[str, list[str]] = {}
for _name in MODULES:
    BY_BASENAME.setdefault(_name.rsplit(".", 1)[-1], []).append(_name)


def _resolve(dotted: str) -> bool:
    """Whether ``dotted`` is a module of the package followed by attributes that exist."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        head = ".".join(parts[:cut])
        if head in MODULES:
            obj = MODULES[head]
            for attr in parts[cut:]:
                if not hasattr(obj, attr):
                    # a dataclass field without a default exists on instances only
                    return isinstance(obj, type) and attr == parts[-1] and any(
                        attr in getattr(k, "__annotations__", {}) for k in obj.__mro__)
                obj = getattr(obj, attr)
            return True
    return False


def _resolve_short(first: str, rest: list[str]) -> bool:
    """``first.rest...`` where ``first`` is a module's last name or a dotted tail of a module's name."""
    for full in MODULES:
        if full == first or full.endswith("." + first):
            if _resolve(".".join([full, *rest])):
                return True
    return False


# Heads that are also the names of scenario tables, JSON keys or another package (python-control's
# ``control.feedback``, the scenario's ``plant.basis``, the deploy metrics' ``l1.condition``, a
# variable in an example): a
# short name with one of these heads is not taken for the package's module.
_AMBIGUOUS = {"control", "plant", "data", "l1", "controller", "reference", "solver", "nominal", "actuators",
              "mpc"}  # ``mpc.solver...``: an MPCController named mpc in an example
_FILE = re.compile(r"\.(json|md|csv|png|toml|py|txt|parquet|html|yml)$")


def _is_module_name(name: str) -> bool:
    return name in BY_BASENAME and name not in _AMBIGUOUS


def _spans(text: str) -> list[str]:
    return _SPAN.findall(_FENCE.sub("", text))


def _names(path: Path) -> list[tuple[str, str]]:
    """(kind, name) of every name ``path`` points at in the package."""
    text = path.read_text()
    found = []
    for span in _spans(text):
        span = span.strip().rstrip("()")
        for m in _PATH.finditer(span):
            found.append(("path", f"{m.group(1)}.py: {m.group(2)}"))
        if _PATH.search(span):
            continue
        call = _CALL.match(span)  # ``adaptive_ies.x.f(args)``, ``kernel.f(...)``: the name before the call
        if call:
            span = call.group(1)
        if _DOTTED.match(span):
            found.append(("dotted", span))
            continue
        m = _SHORT.match(span)
        if m and not _FILE.search(span) and _is_module_name(m.group(1)):
            found.append(("short", span))
    for m in _DIRECTIVE.finditer(text):
        found.append(("directive", m.group(1)))
    for block in _FENCE.findall(text):  # the examples' imports
        for m in _IMPORT.finditer(block):
            for name in re.split(r"[\s,()]+", re.sub(r"\s+as\s+\w+", "", m.group(2))):
                if name:
                    found.append(("import", f"{m.group(1)}.{name}"))
    return found


def _exists(kind: str, name: str) -> bool:
    if kind in ("dotted", "directive", "import"):
        return _resolve(name)
    if kind == "path":
        file, attr = name.split(".py: ")
        mod = file.replace("/", ".")
        if not mod.startswith("adaptive_ies"):
            mod = "adaptive_ies." + mod
        return _resolve(f"{mod}.{attr}")
    first, *rest = name.split(".")
    # ``first`` may be a module's last name, or the start of a dotted tail (``studies.reproduce``)
    for cut in range(len(rest), -1, -1):
        tail = ".".join([first, *rest[:cut]])
        if _resolve_short(tail, rest[cut:]):
            return True
    return False


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_name_the_page_gives_exists(page):
    missing = [f"{kind}: {name}" for kind, name in _names(page) if not _exists(kind, name)]
    assert not missing, f"{page.relative_to(ROOT)} names what the package does not have: {missing}"


def test_the_check_sees_the_names_the_docs_rely_on():
    """The parser finds the forms it is meant to check, and refuses names that do not exist."""
    arch = dict.fromkeys(name for _, name in _names(ROOT / "docs" / "architecture.md"))
    assert "simulation/equations.py: plant_rhs" in arch
    assert "equations.loop_rhs" in arch
    assert _exists("dotted", "adaptive_ies.online.controller.OnlineController")
    assert _exists("path", "simulation/equations.py: plant_rhs")
    assert _exists("short", "kernel.dopri5_interval")
    assert not _exists("dotted", "adaptive_ies.online.controller.NoSuchController")
    assert not _exists("path", "simulation/equations.py: no_such_rhs")
    assert not _exists("short", "equations.no_such_function")
    assert not _exists("dotted", "adaptive_ies.no_such_module")
    imports = {name for kind, name in _names(ROOT / "docs" / "getting-started.md") if kind == "import"}
    assert "adaptive_ies.mrac_controller" in imports and "adaptive_ies.synthetic_experiment" in imports
    assert _exists("dotted", "adaptive_ies.control.mrac.Controller.theta_ideal")  # a dataclass field
    assert not _exists("dotted", "adaptive_ies.control.mrac.Controller.no_such_field")


def test_the_api_reference_covers_every_public_module():
    """Each public module of the package has a ``:::`` directive on one of the API pages."""
    documented = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        documented |= {m for m in _DIRECTIVE.findall(page.read_text())}
    public = {n for n in MODULES if not any(part.startswith("_") for part in n.split("."))}
    public -= {n for n in public if n.count(".") == 1 and n.split(".")[1] in
               {"models", "control", "simulation", "online", "studies"}}  # the packages' own __init__
    public -= {"adaptive_ies"}
    assert sorted(public - documented) == []


_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`~?(?:[^`<]*<)?(adaptive_ies[\w.]*)>?`")


def test_the_docstrings_cross_references_exist():
    """The Sphinx roles of the docstrings (rendered as links in the API reference) name real objects."""
    src = Path(adaptive_ies.__file__).parent
    bad = sorted({f"{f.relative_to(src)}: {m.group(1)}" for f in src.rglob("*.py")
                  for m in _ROLE.finditer(f.read_text(encoding="utf-8")) if not _resolve(m.group(1))})
    assert bad == []


def test_the_benchmarks_the_docs_name_exist():
    named = {m for page in PAGES for m in _BENCH.findall(page.read_text())}
    assert named, "the docs name no benchmark script"
    assert sorted(n for n in named if not (ROOT / "benchmarks" / n).is_file()) == []


def test_every_page_is_in_the_site():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = [p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")
             if "_ext" not in p.parts]
    assert sorted(p for p in pages if p not in nav) == []


def test_the_benchmarks_write_their_figures_with_machine_and_date(tmp_path):
    import argparse
    import json
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _results
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    parser = argparse.ArgumentParser()
    _results.add_arguments(parser)
    path = _results.write("example", {"median_us": 1.0}, parser.parse_args(["--results-dir", str(tmp_path)]))
    doc = json.loads(path.read_text())
    assert doc["figures"] == {"median_us": 1.0}
    assert doc["date_utc"].endswith("Z") and doc["machine"]["logical_cores"] >= 1
    assert _results.write("example", {}, parser.parse_args(["--no-results"])) is None
