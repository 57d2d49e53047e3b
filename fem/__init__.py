"""fem: thick granular surface flows (Aradian, Raphaël, de Gennes) with DOLFINx 0.5.2 (Debian 12) or 0.9.0 (Debian 13).

Scripts use `fem.run(scene)` with a scene from `fem.load_scene(path)`: a 1-D open cell
(fem.open_cell) or a 2-D table (fem.table).  This is the one place that decides the dimension.
"""
from fem.core.errors import SceneError, SolverError  # noqa: F401


def load_scene(path, overrides=()):
    """A scene file: a 1-D scene (fem.open_cell.scene.Scene), or a 2-D one (fem.table.scene.TableScene)
    if it has a [table] or [heap] section; `overrides` are `section.key=value` strings."""
    from fem.core.scene_file import read_toml

    if is_table_scene(read_toml(path)):
        from fem.table import scene as table_scene

        return table_scene.load(path, overrides)
    from fem.open_cell import scene

    return scene.load(path, overrides)


def is_table_scene(data: dict) -> bool:
    """Whether a scene file's table describes a 2-D heap (a [table] or [heap] section)."""
    return "table" in data or "heap" in data


def dimension(scene) -> int:
    """1 for an open-cell scene, 2 for a table scene."""
    from fem.table.scene import TableScene

    return 2 if isinstance(scene, TableScene) else 1


def run(scene, out=None, overwrite: bool = False, progress: bool = False, comm=None, restart=None):
    """Run a scene (or a scene file path) of either dimension: the open cell's run
    (fem.open_cell.cell_run.run) or the table's (fem.table.run.run), with the same options."""
    from mpi4py import MPI

    if isinstance(scene, (str, bytes)) or hasattr(scene, "__fspath__"):
        scene = load_scene(scene)
    comm = comm or MPI.COMM_WORLD
    if dimension(scene) == 2:
        from fem.table import run as table_run

        return table_run.run(scene, out=out, overwrite=overwrite, progress=progress, comm=comm, restart=restart)
    from fem.open_cell import cell_run

    return cell_run.run(scene, out=out, overwrite=overwrite, progress=progress, comm=comm, restart=restart)
