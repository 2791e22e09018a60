"""The package's floors (docs/architecture.md): nothing in ``src/m2td3`` imports from a higher
floor, and no module or package imports itself through others. Every import counts, at the top
of a file or inside a function, under ``TYPE_CHECKING`` or not: a lazy import is still a
dependency. So does a module's dotted name written in the code (``"m2td3.scenarios.worker"``):
it is the entry point of a child process (``children.start``), which runs that module; a floor
may name only modules it could import (docs/architecture.md, "Child jobs")."""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parent.parent / "src"
PACKAGE = SOURCE / "m2td3"

#: Top to bottom: the doors, the workflows, the three jobs' machinery, the run folder, the
#: algorithms' maths, the scenarios, the errors and the start of child processes (every floor
#: from the scenarios up starts children). The package root (``import m2td3``) is a door.
FLOORS = {
    "cli": 6, "api": 6, "": 6,
    "workflows": 5,
    "reporting": 4, "evaluation": 4, "training": 4,
    "run_folder": 3,
    "algorithms": 2,
    "scenarios": 1,
    "errors": 0, "children": 0, "console": 0,
}  # fmt: skip


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SOURCE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported(path: Path) -> list[tuple[str, int]]:
    """Every ``m2td3`` module ``path`` imports, with the line (``from m2td3.x import y`` names
    ``m2td3.x`` and, when ``y`` is a module of it, ``m2td3.x.y``)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.append((base, node.lineno))
            for alias in node.names:
                target = f"{base}.{alias.name}"
                as_path = SOURCE / target.replace(".", "/")
                if as_path.with_suffix(".py").exists() or as_path.is_dir():
                    found.append((target, node.lineno))
    return [(target, line) for target, line in found if target.split(".")[0] == "m2td3"]


#: A string that may be a module's dotted name.
DOTTED = re.compile(r"m2td3(\.[A-Za-z_]\w*)+")


def is_module(name: str) -> bool:
    as_path = SOURCE / name.replace(".", "/")
    return as_path.with_suffix(".py").exists() or (as_path / "__init__.py").exists()


def named(tree: ast.AST) -> list[tuple[str, int]]:
    """Every module of the package that the code names as a string (a child's entry point),
    with the line."""
    return [
        (node.value, node.lineno)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and DOTTED.fullmatch(node.value)
        and is_module(node.value)
    ]


def child_entries(tree: ast.AST) -> list[tuple[ast.expr, int]]:
    """The first argument (the module run) of every ``children.start(...)`` call."""
    return [
        (node.args[0], node.lineno)
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "start"
        and isinstance(node.func.value, ast.Name)
        and node.func.value.id == "children"
        and node.args
    ]


def floor_of(module: str) -> int:
    part = module.split(".")[1] if "." in module else ""
    if part not in FLOORS:
        raise AssertionError(f"{module} belongs to no floor; add its package to FLOORS")
    return FLOORS[part]


def package_of(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int]]]:
    return {module_name(p): imported(p) for p in sorted(PACKAGE.rglob("*.py"))}


@pytest.fixture(scope="module")
def names() -> dict[str, list[tuple[str, int]]]:
    """Each module's named modules (strings), apart from its imports: a child process's module
    is a floor's dependency, but no import cycle (the child imports it, not the parent)."""
    return {module_name(p): named(ast.parse(p.read_text(), str(p))) for p in PACKAGE.rglob("*.py")}


def test_every_package_has_a_floor(graph):
    for module in graph:
        floor_of(module)


def test_nothing_imports_from_a_higher_floor(graph):
    upward = [
        f"{module}:{line} imports {target} (floor {floor_of(target)} above {floor_of(module)})"
        for module, targets in graph.items()
        for target, line in targets
        if floor_of(target) > floor_of(module)
    ]
    assert upward == []


#: The three jobs' machinery packages on floor 4: each is reached only from the workflows above.
MACHINERY = ("training", "evaluation", "reporting")


def across_machinery(edges: dict[str, list[tuple[str, int]]], verb: str) -> list[str]:
    """The edges from one of the jobs' machinery packages into another."""
    return [
        f"{module}:{line} {verb} {target}"
        for module, targets in edges.items()
        for target, line in targets
        if package_of(module) in MACHINERY
        and package_of(target) in MACHINERY
        and package_of(target) != package_of(module)
    ]


def test_the_jobs_machinery_packages_import_none_of_one_another(graph):
    assert across_machinery(graph, "imports") == []


def test_nothing_names_a_module_of_a_higher_floor(names):
    """A child's entry point is named only where it could be imported: the training floor's
    background evaluator is given its job's module by the workflow, never names one above it."""
    upward = [
        f"{module}:{line} names {target} (floor {floor_of(target)} above {floor_of(module)})"
        for module, targets in names.items()
        for target, line in targets
        if floor_of(target) > floor_of(module)
    ]
    assert upward == []
    # nor across the jobs' machinery: training starts no evaluation module itself
    assert across_machinery(names, "names") == []


def test_every_child_entry_is_seen_by_these_checks():
    """Every ``children.start`` names its module as a string the floors test reads, as a
    constant imported or defined as one, or (the training floor's background evaluator only)
    as the setting a workflow gave it, whose value is checked here."""
    from m2td3.training.background import EvaluateEvery
    from m2td3.workflows import JOB_MODULE

    constants = {}  # NAME = "m2td3…" at the top of a module, wherever it is defined
    for path in PACKAGE.rglob("*.py"):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
                for target in node.targets:
                    if isinstance(target, ast.Name) and isinstance(node.value.value, str):
                        constants[target.id] = node.value.value
    given = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for entry, line in child_entries(ast.parse(path.read_text(), str(path))):
            where = f"{module_name(path)}:{line}"
            if isinstance(entry, ast.Constant):
                assert is_module(entry.value), f"{where} starts {entry.value!r}, no module"
            elif isinstance(entry, ast.Name):
                assert is_module(constants.get(entry.id, "")), f"{where}: {entry.id} names none"
            else:
                given.append((module_name(path), ast.unparse(entry)))
    assert given == [("m2td3.training.background", "self.settings.job")]
    # the job's module that the workflow gives it: on the workflows' floor, which names it
    assert EvaluateEvery.__dataclass_fields__["job"].kw_only
    assert is_module(JOB_MODULE) and floor_of(JOB_MODULE) == floor_of("m2td3.workflows.train")


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one member (Tarjan, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_package_imports_itself_through_others(graph):
    edges: dict[str, set[str]] = defaultdict(set)
    for module, targets in graph.items():
        for target, _ in targets:
            if package_of(module) != package_of(target):
                edges[package_of(module)].add(package_of(target))
    assert _cycles(edges) == []


def test_no_module_imports_itself_through_others(graph):
    edges: dict[str, set[str]] = defaultdict(set)
    for module, targets in graph.items():
        for target, _ in targets:
            # a module importing its own package's __init__ is how Python imports it, not a loop
            if target in graph and target != module and not module.startswith(target + "."):
                edges[module].add(target)
    assert _cycles(edges) == []


def test_the_checks_catch_what_they_look_for():
    """The cycle finder and the floors are not vacuous: a made-up loop and an upward import."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert floor_of("m2td3.training.loop") > floor_of("m2td3.run_folder.grid")
    assert floor_of("m2td3.cli") > floor_of("m2td3.workflows.train")
    # every floor that starts a child process can import the one module that starts them
    assert floor_of("m2td3.children") < floor_of("m2td3.scenarios.vector")
    # a module named as a child's entry is seen: the command line named from the training floor
    code = ast.parse('children.start("m2td3.cli", "evaluate", "m2td3.not_a_module")')
    assert named(code) == [("m2td3.cli", 1)] and floor_of("m2td3.cli") > floor_of("m2td3.training")
    assert [ast.unparse(entry) for entry, _ in child_entries(code)] == ["'m2td3.cli'"]
