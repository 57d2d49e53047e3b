"""The import graph of fem is one-way: no module imports, even lazily, a module that imports it."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fem"


def _graph() -> dict[str, set[str]]:
    modules = {p.stem for p in PACKAGE.glob("*.py")}
    graph = {}
    for path in PACKAGE.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps.update(alias.name for alias in node.names)
        graph[path.stem] = (deps & modules) - {path.stem}
    return graph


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


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_fem_import_graph_has_no_cycle():
    graph = _graph()
    assert {"run", "report", "io", "checkpoint"} <= set(graph)
    assert _cycles(graph) == []


def test_one_stepper_drives_every_run():
    """The 1-D open cell, the 2-D tables and the adaptive meshes are stepped by fem.stepping.Stepper:
    no other module of fem creates a PETSc TS, solves one or sets its post-step."""
    from fem import adaptive, heap, stepper, stepping

    for cls in (stepper.TimeStepper, heap.SurfaceStepper, adaptive._Segment):
        assert issubclass(cls, stepping.Stepper), cls
    found = {}
    for path in PACKAGE.glob("*.py"):
        text = path.read_text()
        for call in ("PETSc.TS()", "ts.solve(", "setPostStep(", ".ts.step("):
            if call in text:
                found.setdefault(call, set()).add(path.stem)
    assert found == {"PETSc.TS()": {"stepping"}, "ts.solve(": {"stepping"}, "setPostStep(": {"stepping"}}, found


def test_fem_run_runs_a_scene_of_either_dimension_every_time():
    """`fem.run` takes a 1-D or a 2-D scene, or a path, through the one run path; a second call works
    too (Python binds the imported module fem.run to that name, and the module is callable)."""
    import numpy as np

    import fem
    from fem import heap, scene

    table = fem.load_scene(PACKAGE.parent / "runs" / "cone.toml",
                           ["table.size=[20.0]", "table.cell_size=4.0", "output.times=[2.0]"])
    assert isinstance(table, heap.SurfaceScene)
    first, second = fem.run(table), fem.run(table)
    assert first.summary["steps"] == second.summary["steps"] > 0
    assert np.array_equal(first.frames["R"][-1], second.frames["R"][-1])
    cell = fem.load_scene(PACKAGE.parent / "runs" / "open_cell.toml", ["mesh.cells=40"])
    assert isinstance(cell, scene.Scene)
    assert fem.run(cell).summary["cells"] == 40
