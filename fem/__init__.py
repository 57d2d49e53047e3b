"""fem: thick granular surface flows (Aradian, Raphaël, de Gennes) with DOLFINx 0.5.2 (Debian 12) or 0.9.0 (Debian 13).

Scripts use `fem.run(scene)` with a scene from `fem.load_scene(path)`: a 1-D open cell or a 2-D table,
through the same run path.
"""
from .errors import SceneError, SolverError  # noqa: F401


def load_scene(path, overrides=()):
    """A scene file: a 1-D scene (fem.scene.Scene), or a 2-D one (fem.heap.SurfaceScene) if it has a
    [table] or [heap] section; `overrides` are `section.key=value` strings."""
    from . import heap, scene

    if heap.is_surface(scene.read_toml(path)):
        return heap.load(path, overrides)
    return scene.load(path, overrides)


def run(scene, **kwargs):
    """Run a scene (or a scene file path) of either dimension; see fem.run.run.  (Once fem.run, the
    module, is imported it takes this name, and calling it does the same.)"""
    from .run import run as _run

    return _run(scene, **kwargs)
