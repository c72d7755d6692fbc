"""The package's layering, checked on the source: who may import whom (issue 10, section 1).

Every module under ``src/pkmcal`` is parsed with :mod:`ast` (nothing is imported), and every import it makes
is collected, at any depth: module level, inside functions and ``if`` blocks (the lazy imports), ``from
pkmcal import x`` (``x`` a submodule), relative imports, and ``importlib.import_module("...")`` with a
constant name. The rules:

1. **Low layer.** ``pkmcal.errors``, ``pkmcal.params`` and ``pkmcal.rotations`` import no other pkmcal
   module except each other.
2. **Kinds stay in their module.** A *kind module* is ``pkmcal.robots.<name>`` (module or subpackage) for
   any ``<name>`` not in :data:`ROBOTS_SHARED` (the contract, the firmware contract, the shared rod-and-plate
   kinematics and the robot table); today ``rotary_delta``, ``linear_delta``, ``hexa`` and ``planar``
   (the paper's mechanism). A kind module may be imported only by

   * its own kind (``pkmcal.robots.<name>.*``),
   * its study, ``pkmcal.studies.<name>`` (a study may import its own kind, no other),
   * the registry ``pkmcal.robots`` (``pkmcal/robots/__init__.py``), which registers the kinds,
   * the package facade ``pkmcal/__init__.py``, for names it re-exports: every name it imports from a kind
     must be in its ``__all__`` (``pkmcal.DeltaGeometry``, kept for the README and existing scripts).

   Everything else (identification, compensation, simulation, io, report, plots, cli, the shared robot
   modules) is generic and reaches a kind through the registry and :mod:`pkmcal.robots.base` only.
3. **Robots below the workflow.** ``pkmcal.robots.*`` imports, outside ``pkmcal.robots``, only the low
   layer and ``pkmcal.compensation``. The one upward import is allowed on purpose:
   :meth:`pkmcal.robots.base.RobotModel.compensate` calls the generic compensation lazily (the contract's
   default for every kind). It creates no cycle because of rule 4.
4. **Compensation is generic and low.** ``pkmcal.compensation`` imports only the low layer and
   ``pkmcal.robots.base`` (the contract), so that rule 3's exception cannot close a cycle.
5. **Studies are applications.** ``pkmcal.studies.*`` is imported only by ``pkmcal.cli`` (``pkmcal
   reproduce``) and by other studies; a generic module that imports a study imports its kind through it.
6. **The files above the math** (issue 20): ``pkmcal.data`` (the measured data types) imports only the
   low layer; ``pkmcal.data``, ``pkmcal.robots``, ``pkmcal.compensation``, ``pkmcal.simulation`` and
   ``pkmcal.identification`` never import ``pkmcal.io`` (the files read and write their types, not the
   other way round: no cycle between identification and io).
7. **The math never prints or plots** (docs/STYLE.md): ``matplotlib`` only in ``pkmcal.plots``,
   ``pkmcal.report`` and ``pkmcal.montecarlo.figures`` (a study's figures, beside its results);
   ``typer`` and ``rich`` only in ``pkmcal.cli`` (the package: its submodules hold commands too).

Known violations that other work in progress is removing are listed in :data:`ALLOWED_FOR_NOW`; the test
passes with them and fails on any other. An entry that is no longer needed is listed by
:func:`test_allowed_for_now_is_still_needed` (a skip with the entries to delete, shown by ``pytest -ra``).
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "pkmcal"

LOW = ("pkmcal.errors", "pkmcal.params", "pkmcal.rotations")
#: Modules of ``pkmcal.robots`` that are not kinds: the contract, the rod-and-plate kinematics the two
#: Deltas share and the robot table's codec. Any other ``pkmcal.robots.<name>`` is a kind (so a new kind is
#: covered without an edit).
ROBOTS_SHARED = ("base", "firmware", "rodplate", "rodplate_kernels", "table")
#: Third-party modules of the edges, and the only pkmcal modules that may import them.
EDGE_LIBRARIES = {
    "matplotlib": ("pkmcal.plots", "pkmcal.report", "pkmcal.montecarlo.figures"),
    "typer": ("pkmcal.cli",),
    "rich": ("pkmcal.cli",),
}

#: Modules that never import the files (rule 6).
BELOW_FILES = (
    "pkmcal.data",
    "pkmcal.robots",
    "pkmcal.compensation",
    "pkmcal.simulation",
    "pkmcal.identification",
)

#: ``(importing module, imported prefix)``: violations that work in progress is removing (issues 10, 20).
#: Each matches every import of the prefix (or below it) by that module. Empty this set as the work lands.
ALLOWED_FOR_NOW: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One import statement (or ``import_module`` call) of a module, resolved to absolute names."""

    module: str  #: the importing module, dotted
    path: Path
    line: int
    text: str  #: the source line
    targets: tuple[str, ...]  #: the modules it imports (``from a import b`` gives ``a.b`` for a submodule)
    names: tuple[str, ...] = ()  #: for ``from a import b, c``: the names imported (b, c)

    def where(self) -> str:
        return f"{self.path.relative_to(SRC.parent)}:{self.line}: {self.text.strip()}"


def module_name(path: Path) -> str:
    """Dotted module name of a file under ``src``."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def is_package(name: str) -> bool:
    return (SRC / Path(*name.split(".")) / "__init__.py").is_file()


def is_module(name: str) -> bool:
    """``name`` is a module or package of the source tree."""
    base = SRC / Path(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _resolve_from(module: str, node: ast.ImportFrom, path: Path) -> str:
    """The absolute module of ``from <node.module> import ...`` in ``module``."""
    if node.level == 0:
        return node.module or ""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        package = package.rpartition(".")[0]
    return f"{package}.{node.module}" if node.module else package


def imports_in(source: str, path: Path) -> Iterator[Import]:
    """Every import of ``source`` (the text of the file at ``path``), at any depth."""
    lines = source.splitlines()
    module = module_name(path)
    for node in ast.walk(ast.parse(source, filename=str(path))):
        if isinstance(node, ast.Import):
            text = lines[node.lineno - 1]
            yield Import(module, path, node.lineno, text, tuple(a.name for a in node.names))
        elif isinstance(node, ast.ImportFrom):
            text = lines[node.lineno - 1]
            base = _resolve_from(module, node, path)
            names = tuple(a.name for a in node.names)
            # ``from pkg import sub`` imports the submodule pkg.sub; ``from mod import name`` imports mod.
            subs = tuple(f"{base}.{n}" for n in names if is_module(f"{base}.{n}"))
            targets = subs if len(subs) == len(names) else (base, *subs)
            yield Import(module, path, node.lineno, text, targets, names)
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            arg = node.args[0] if node.args else None
            if (
                called in ("import_module", "__import__")
                and isinstance(arg, ast.Constant)
                and isinstance(arg.value, str)
            ):
                text = lines[node.lineno - 1]
                yield Import(module, path, node.lineno, text, (arg.value,))


def imports_of(path: Path) -> Iterator[Import]:
    """Every import of the file at ``path``, at any depth."""
    yield from imports_in(path.read_text(encoding="utf-8"), path)


def all_imports() -> list[Import]:
    return [imp for path in sorted(PACKAGE.rglob("*.py")) for imp in imports_of(path)]


@functools.cache
def imports() -> list[Import]:
    """:func:`all_imports`, parsed once, when a test first needs it (not while collecting the suite)."""
    return all_imports()


def under(name: str, prefix: str) -> bool:
    """``name`` is ``prefix`` or a module below it."""
    return name == prefix or name.startswith(prefix + ".")


def kind_of(name: str) -> str | None:
    """The kind module ``pkmcal.robots.<kind>`` that ``name`` belongs to, or None."""
    parts = name.split(".")
    if len(parts) >= 3 and parts[:2] == ["pkmcal", "robots"] and parts[2] not in ROBOTS_SHARED:
        return ".".join(parts[:3])
    return None


def facade_exports() -> set[str]:
    """``__all__`` of ``pkmcal/__init__.py``."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return set(ast.literal_eval(node.value))
    return set()


# ------------------------------------------------------------------------------------------------ rules
def rule_low_layer(imp: Import, target: str) -> str | None:
    if imp.module in LOW and under(target, "pkmcal") and target not in LOW:
        return "the low layer (errors, params, rotations) imports only itself"
    return None


def rule_kinds(imp: Import, target: str) -> str | None:
    kind = kind_of(target)
    if kind is None or under(imp.module, kind):
        return None
    if imp.module == "pkmcal.robots":
        return None  # the registry registers the kinds
    study = "pkmcal.studies." + kind.rsplit(".", 1)[1]
    if under(imp.module, study):
        return None  # a study imports its own kind
    if imp.module == "pkmcal":
        missing = [n for n in imp.names if n not in facade_exports()]
        if imp.names and not missing:
            return None
        return (
            f"pkmcal/__init__.py may import from a kind only names it re-exports (not in __all__: {missing})"
        )
    return f"{imp.module} is not {kind} (nor its study): it must reach the kind through pkmcal.robots"


def rule_robots_below(imp: Import, target: str) -> str | None:
    if not under(imp.module, "pkmcal.robots") or not under(target, "pkmcal"):
        return None
    if under(target, "pkmcal.robots") or target in LOW or target == "pkmcal.compensation":
        return None
    return "pkmcal.robots.* imports outside robots only the low layer and pkmcal.compensation"


def rule_compensation(imp: Import, target: str) -> str | None:
    if imp.module != "pkmcal.compensation" or not under(target, "pkmcal"):
        return None
    if target in LOW or target == "pkmcal.robots.base":
        return None
    return "pkmcal.compensation imports only the low layer and pkmcal.robots.base"


def rule_studies(imp: Import, target: str) -> str | None:
    if not under(target, "pkmcal.studies") or target == "pkmcal.studies":
        return None
    if under(imp.module, "pkmcal.cli") or under(imp.module, "pkmcal.studies"):
        return None
    return "studies are applications: only pkmcal.cli (and other studies) import them"


def rule_files_above(imp: Import, target: str) -> str | None:
    if imp.module == "pkmcal.data" and under(target, "pkmcal") and target not in LOW:
        return "pkmcal.data (the measured data types) imports only the low layer"
    if any(under(imp.module, m) for m in BELOW_FILES) and under(target, "pkmcal.io"):
        return "the files are above the math: io reads and writes these modules' types, not the other way"
    return None


def rule_edges(imp: Import, target: str) -> str | None:
    top = target.split(".")[0]
    if top in EDGE_LIBRARIES and not any(under(imp.module, m) for m in EDGE_LIBRARIES[top]):
        return f"{top} is for {', '.join(EDGE_LIBRARIES[top])} only"
    return None


RULES = {
    "low layer": rule_low_layer,
    "kinds stay in their module": rule_kinds,
    "robots below the workflow": rule_robots_below,
    "compensation is generic and low": rule_compensation,
    "studies are applications": rule_studies,
    "the files above the math": rule_files_above,
    "the math never prints or plots": rule_edges,
}


def allowed_for_now(imp: Import, target: str) -> tuple[str, str] | None:
    for entry in ALLOWED_FOR_NOW:
        if imp.module == entry[0] and under(target, entry[1]):
            return entry
    return None


def violations(rule: str) -> tuple[list[str], set[tuple[str, str]]]:
    """Messages of the violations of ``rule`` not allowed for now, and the allowances it used."""
    check = RULES[rule]
    out, used = [], set()
    for imp in imports():
        for target in imp.targets:
            why = check(imp, target)
            if why is None:
                continue
            entry = allowed_for_now(imp, target)
            if entry is not None:
                used.add(entry)
                continue
            out.append(f"{imp.where()}\n    imports {target}: {why}")
    return out, used


# ------------------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("rule", list(RULES))
def test_layering(rule: str) -> None:
    bad, _ = violations(rule)
    assert not bad, f"layering rule '{rule}' broken by {len(bad)} import(s):\n" + "\n".join(bad)


def test_allowed_for_now_is_still_needed() -> None:
    """Every allowance names a real module; one no longer used is reported (skipped) for removal.

    A stale entry does not fail the suite (the work removing it lands while others run the tests), but
    ``pytest -ra`` lists it, so the set can be emptied.
    """
    for importer, prefix in ALLOWED_FOR_NOW:
        assert is_module(importer) and is_module(prefix), (importer, prefix)
    used: set[tuple[str, str]] = set()
    for rule in RULES:
        used |= violations(rule)[1]
    stale = sorted(ALLOWED_FOR_NOW - used)
    if stale:
        pytest.skip(
            f"ALLOWED_FOR_NOW entries no longer needed (remove them from tests/test_layering.py): {stale}"
        )


def test_the_parser_sees_every_kind_of_import() -> None:
    """The collector finds lazy, relative, ``from pkmcal import x`` and ``import_module`` imports."""
    src = (
        "import numpy as np\n"
        "from pkmcal import compensation, PkmcalError\n"
        "from . import base\n"
        "from .rotary_delta import complete as c\n"
        "def f():\n"
        "    if True:\n"
        "        import pkmcal.robots.linear_delta.complete\n"
        "    import importlib\n"
        "    importlib.import_module('pkmcal.robots.planar')\n"
    )
    # Parsed as if it were pkmcal/robots/probe.py (nothing is written into the package).
    found = list(imports_in(src, PACKAGE / "robots" / "probe.py"))
    got = [t for imp in found for t in imp.targets]
    assert {imp.module for imp in found} == {"pkmcal.robots.probe"}
    assert got.count("pkmcal.compensation") == 1 and "pkmcal" in got  # a submodule and a name
    for name in (
        "numpy",
        "pkmcal.robots.base",
        "pkmcal.robots.rotary_delta.complete",
        "pkmcal.robots.linear_delta.complete",
        "pkmcal.robots.planar",
    ):
        assert name in got, name
    assert [imp.line for imp in found if "pkmcal.robots.planar" in imp.targets] == [9]
    assert kind_of("pkmcal.robots.rotary_delta.complete") == "pkmcal.robots.rotary_delta"
    assert kind_of("pkmcal.robots.planar") == "pkmcal.robots.planar"
    assert kind_of("pkmcal.robots.rodplate") is None and kind_of("pkmcal.robots") is None


SYNTHETIC = [
    ("low layer", "pkmcal.params", "pkmcal.robots.base", ()),
    ("kinds stay in their module", "pkmcal.identification.linear", "pkmcal.robots.linear_delta.complete", ()),
    ("kinds stay in their module", "pkmcal.robots.linear_delta.complete", "pkmcal.robots.rotary_delta", ()),
    ("kinds stay in their module", "pkmcal.studies.planar", "pkmcal.robots.rotary_delta.complete", ()),
    ("kinds stay in their module", "pkmcal", "pkmcal.robots.rotary_delta.complete", ("forward_complete",)),
    ("robots below the workflow", "pkmcal.robots.base", "pkmcal.identification.linear", ()),
    ("compensation is generic and low", "pkmcal.compensation", "pkmcal.robots", ()),
    ("studies are applications", "pkmcal.plots", "pkmcal.studies.planar", ()),
    ("the files above the math", "pkmcal.identification.problem", "pkmcal.io.measurements", ()),
    ("the files above the math", "pkmcal.simulation", "pkmcal.io", ()),
    ("the files above the math", "pkmcal.data", "pkmcal.robots.base", ()),
    ("the math never prints or plots", "pkmcal.identification.linear", "matplotlib.pyplot", ()),
]


@pytest.mark.parametrize(("rule", "module", "target", "names"), SYNTHETIC)
def test_each_rule_catches_a_violation(rule: str, module: str, target: str, names: tuple[str, ...]) -> None:
    imp = Import(module, PACKAGE / "x.py", 1, f"import {target}", (target,), names)
    assert RULES[rule](imp, target) is not None
    # ... and the allowed neighbours pass.
    ok = Import("pkmcal.robots.rotary_delta.fast", PACKAGE / "x.py", 1, "", ("pkmcal.robots.rotary_delta",))
    assert RULES[rule](ok, "pkmcal.robots.rotary_delta.complete") is None


def test_every_registered_kind_is_a_kind_module() -> None:
    """The kinds the registry registers (``register(<module>.KIND)``) are modules this test treats as kinds.

    Read from the source like the rest (importing pkmcal is not needed to check its layering).
    """
    path = PACKAGE / "robots" / "__init__.py"
    imported = {
        alias.asname or alias.name: f"{_resolve_from('pkmcal.robots', node, path)}.{alias.name}"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    registered = [
        imported[call.args[0].value.id]
        for call in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(call, ast.Call)
        and getattr(call.func, "id", "") == "register"
        and call.args
        and isinstance(call.args[0], ast.Attribute)
        and isinstance(call.args[0].value, ast.Name)
    ]
    assert len(registered) >= 2, registered
    for module in registered:
        assert is_module(module) and kind_of(module) == module, module


def test_known_imports_are_seen() -> None:
    """The collector sees the lazy imports the rules hinge on (a rule over nothing cannot fail)."""
    seen = {(imp.module, t) for imp in imports() for t in imp.targets}
    assert ("pkmcal.robots.base", "pkmcal.compensation") in seen  # lazy, `from pkmcal import compensation`
    assert ("pkmcal.robots", "pkmcal.robots.rotary_delta") in seen  # the registration
    assert ("pkmcal.studies.rotary_delta", "pkmcal.robots.rotary_delta") in seen
    assert len({imp.module for imp in imports()}) >= 30


@pytest.mark.parametrize(
    "name", ["Measurements", "Heights", "Distances", "combine_measurements", "observation_name"]
)
def test_the_data_types_are_still_importable_from_io(name: str) -> None:
    """They moved to pkmcal.data (issue 20: no files there); old imports from pkmcal.io still work."""
    import pkmcal.data
    import pkmcal.io.measurements

    assert getattr(pkmcal.io.measurements, name) is getattr(pkmcal.data, name)
