"""The house of fem (docs/layout.md): a shared core, two wings and the reports, with one-way imports.

* `fem.core` is what both dimensions share: it imports neither wing, nor the reports, the baselines
  or the CLI.
* `fem.open_cell` (1-D) and `fem.table` (2-D) never import each other.
* Only the package face, the CLI and the model stay flat at `fem/`.
* The import graph has no cycle, counting lazy imports (inside functions), `from fem.x import y` of a
  module y, and importlib loads of a module by name; nothing in `fem/` edits `sys.path`.
"""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fem"
FLAT = {"fem", "fem.__main__", "fem.cli", "fem.model"}
WINGS = ("fem.open_cell", "fem.table")
HOUSE = ("fem.core", "fem.open_cell", "fem.table", "fem.reports", "fem.baselines")


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        found[name] = path
    return found


def _imports(path: Path, modules) -> set[str]:
    """The fem modules a file imports, anywhere in it (lazy imports and importlib loads included)."""
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (fem uses absolute imports)"
            if node.module and node.module.split(".")[0] == "fem":
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    deps.add(full if full in modules else node.module)
        elif isinstance(node, ast.Import):
            deps.update(a.name for a in node.names if a.name.split(".")[0] == "fem")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args and isinstance(node.args[0], ast.Constant)):
            deps.add(node.args[0].value)
    return deps


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: {d for d in _imports(path, modules) if d in modules and d != name}
            for name, path in modules.items()}


def _part(module: str) -> str:
    for part in HOUSE:
        if module == part or module.startswith(part + "."):
            return part
    return module


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def longest_chain(graph: dict[str, set[str]]) -> list[str]:
    """The longest import chain (the graph is acyclic)."""
    best: dict[str, list[str]] = {}

    def chain(v):
        if v not in best:
            best[v] = [v] + max((chain(w) for w in graph[v]), key=len, default=[])
        return best[v]

    return max((chain(v) for v in sorted(graph)), key=len)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_import_reader_sees_lazy_and_importlib_imports(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("import importlib\ndef f():\n    from fem.core import errors\n"
                      "    importlib.import_module('fem.table.run')\n")
    assert _imports(source, {"fem.core.errors", "fem.table.run"}) == {"fem.core.errors", "fem.table.run"}


def test_the_fem_import_graph_has_no_cycle():
    graph = _graph()
    assert {"fem.core.stepping", "fem.open_cell.cell_run", "fem.table.run", "fem.reports.convergence"} <= set(graph)
    assert _cycles(graph) == []
    chain = longest_chain(graph)                   # docs/layout.md and the closing note quote its length
    assert len(chain) >= 3 and all(b in graph[a] for a, b in zip(chain, chain[1:])), chain


def test_the_core_imports_no_wing_and_the_wings_not_each_other():
    bad = []
    for module, deps in sorted(_graph().items()):
        for dep in sorted(deps):
            mine, theirs = _part(module), _part(dep)
            if mine == "fem.core" and theirs != "fem.core" and dep != "fem.model":
                bad.append(f"{module} -> {dep}")
            if mine in WINGS and theirs in WINGS and mine != theirs:
                bad.append(f"{module} -> {dep}")
            if mine in WINGS and theirs in ("fem.reports", "fem.baselines", "fem.cli"):
                bad.append(f"{module} -> {dep}")
    assert bad == []


def test_only_the_face_the_cli_and_the_model_are_flat():
    flat = {name for name in _modules() if _part(name) not in HOUSE}
    assert flat == FLAT


def test_nothing_in_fem_edits_sys_path():
    edits = [str(p.relative_to(PACKAGE.parent)) for p in PACKAGE.rglob("*.py") if "sys.path" in p.read_text()]
    assert edits == []


def test_one_stepper_drives_every_run():
    """The 1-D open cell, the 2-D tables and the adaptive meshes are stepped by fem.core.stepping.Stepper:
    no other module of fem creates a PETSc TS, solves one or sets its post-step."""
    from fem.core import stepping
    from fem.open_cell import adaptive_run, cell_stepper
    from fem.table import stepper as table_stepper

    for cls in (cell_stepper.OpenCellStepper, table_stepper.TableStepper, adaptive_run._Segment):
        assert issubclass(cls, stepping.Stepper), cls
    found = {}
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        for call in ("PETSc.TS()", "ts.solve(", "setPostStep(", ".ts.step("):
            if call in text:
                found.setdefault(call, set()).add(path.stem)
    assert found == {"PETSc.TS()": {"stepping"}, "ts.solve(": {"stepping"}, "setPostStep(": {"stepping"}}, found


def test_fem_run_runs_a_scene_of_either_dimension_every_time():
    """`fem.run` takes a 1-D or a 2-D scene, or a path, and is the one place that decides the
    dimension; a second call works too."""
    import numpy as np

    import fem
    from fem.open_cell import scene
    from fem.table import scene as table_scene

    table = fem.load_scene(PACKAGE.parent / "runs" / "cone.toml",
                           ["table.size=[20.0]", "table.cell_size=4.0", "output.times=[2.0]"])
    assert isinstance(table, table_scene.TableScene) and fem.dimension(table) == 2
    first, second = fem.run(table), fem.run(table)
    assert first.summary["steps"] == second.summary["steps"] > 0
    assert np.array_equal(first.frames["R"][-1], second.frames["R"][-1])
    cell = fem.load_scene(PACKAGE.parent / "runs" / "open_cell.toml", ["mesh.cells=40"])
    assert isinstance(cell, scene.Scene) and fem.dimension(cell) == 1
    assert fem.run(cell).summary["open_cell"]["cells"] == 40
    import fem.open_cell.cell_run  # noqa: F401  (importing the module leaves fem.run the function)

    assert callable(fem.run) and fem.run.__module__ == "fem"


def test_runs_holds_only_scene_files_and_each_loads():
    """runs/ is the scene files (and the sweep file); the report scripts live in demos/."""
    import fem
    from fem.core.scene_file import read_toml

    runs = PACKAGE.parent / "runs"
    assert sorted(p.suffix for p in runs.iterdir()) == [".toml"] * len(list(runs.iterdir()))
    for path in sorted(runs.glob("*.toml")):
        if "vary" in read_toml(path):
            continue                        # a sweep file: fem sweep reads it (tests/reports/test_sweep.py)
        assert fem.dimension(fem.load_scene(path)) in (1, 2), path


def test_one_run_template_runs_both_dimensions():
    """The open cell and the tables hand a problem object to fem.core.run_template.execute, which alone
    owns the signals, the output-time loop, the checkpoints' cadence and the commit of a run folder."""
    from fem.core import run_template
    from fem.open_cell.cell_run import OpenCellRun
    from fem.table.run import TableRun

    assert issubclass(OpenCellRun, run_template.RunProblem) and issubclass(TableRun, run_template.RunProblem)
    callers = {}
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        for call in ("step_through(", "stop_on_signals(", "raise_stop(", "execute("):
            if call in text.replace(f"def {call}", ""):
                callers.setdefault(call, set()).add(str(path.relative_to(PACKAGE)))
    assert callers["step_through("] == callers["stop_on_signals("] == callers["raise_stop("] == \
        {"core/run_template.py"}, callers
    assert callers["execute("] == {"core/run_template.py", "open_cell/cell_run.py", "table/run.py"}, callers
