"""The package's import graph, read from the source with ``ast`` (nothing is imported or run).

Rules (docs/architecture.md): no import cycle between modules of ``src/nullstress``; ``lammps`` is imported
by ``nullstress.engine`` alone; ``engine`` is imported only by ``nullstress.packing`` (which owns every LAMMPS
run) and by the command-line modules. Imports inside functions count; imports under ``if TYPE_CHECKING:``
do not (they never run).

The two violations found in the redesign (``meanfield`` and ``stress`` importing each other; ``response``
and ``compression`` driving LAMMPS through ``engine``) are gone: ``regions`` sits under both, and LAMMPS
sessions go through ``packing.pour``.
"""
import ast
import graphlib
from pathlib import Path


SRC = Path(__file__).resolve().parents[1] / "src" / "nullstress"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree):
    """Every node except those under ``if TYPE_CHECKING:`` / ``if typing.TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def import_graph():
    """{module: set of the modules it imports}, over ``src/nullstress`` plus external top-level names.

    ``from . import x`` counts as importing the module ``x`` when ``x`` is one, else its package;
    ``import a.b.c`` counts as importing ``a.b.c``.
    """
    files = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph = {}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        deps = set()
        for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module
                for a in node.names:
                    deps.add(f"{base}.{a.name}" if f"{base}.{a.name}" in files else base)
        deps.discard(mod)
        graph[mod] = deps
    return graph


GRAPH = import_graph()
INTERNAL = {m: {d for d in deps if d in GRAPH} for m, deps in GRAPH.items()}

def _cycle(graph):
    """One import cycle of ``graph`` as a list of modules, or None."""
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        return exc.args[1]
    return None


def test_the_graph_sees_the_package():
    """The parser finds the modules and their imports (a broken parser would make every rule pass)."""
    assert {"nullstress.engine", "nullstress.network", "nullstress.packing.pour", "nullstress.cli"} <= GRAPH.keys()
    assert "nullstress.network" in INTERNAL["nullstress.io"]
    assert "nullstress.engine" in INTERNAL["nullstress.packing.pour"]
    assert "lammps" in GRAPH["nullstress.engine"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) and _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    cycle = _cycle(INTERNAL)
    assert cycle is None, f"import cycle {' -> '.join(cycle)}: move the shared code to a module both can import"


def test_meanfield_and_stress_do_not_import_each_other():
    a, b = "nullstress.meanfield", "nullstress.stress"
    assert not (b in INTERNAL.get(a, set()) and a in INTERNAL.get(b, set()))


def test_lammps_is_imported_only_by_engine():
    bad = sorted(m for m, deps in GRAPH.items() if m != "nullstress.engine"
                 and any(d == "lammps" or d.startswith("lammps.") for d in deps))
    assert not bad, f"{bad} import lammps: go through nullstress.engine"


def _may_import_engine(mod):
    return mod.startswith(("nullstress.packing.", "nullstress.cli.")) or mod in ("nullstress.packing",
                                                                                   "nullstress.cli")


def test_engine_is_imported_only_by_packing_and_the_cli():
    bad = sorted(m for m, deps in INTERNAL.items() if "nullstress.engine" in deps
                 and not _may_import_engine(m))
    assert not bad, f"{bad} import nullstress.engine: run LAMMPS through nullstress.packing instead"
