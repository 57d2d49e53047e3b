"""fem: thick granular surface flows (Aradian, Raphaël, de Gennes) with DOLFINx 0.5.2 (Debian 12) or 0.9.0 (Debian 13).

Scripts use `fem.run(scene)` with a scene from `fem.load_scene(path)`.
"""
from .errors import SceneError, SolverError  # noqa: F401
from .scene import load as load_scene  # noqa: F401


def run(scene, **kwargs):
    """Run a Scene (or a scene file path); see fem.run.run."""
    from .run import run as _run
    from .scene import Scene, load

    if not isinstance(scene, Scene):
        scene = load(scene)
    return _run(scene, **kwargs)
