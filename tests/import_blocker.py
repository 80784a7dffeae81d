"""A preamble for scripts run in a fresh interpreter where some modules cannot be imported: how the tests
prove that the deploy runtime and the export loader need no torch (nor training code)."""

#: ufo's training, model, environment and evaluation code: nothing a robot's onboard computer runs
UFO_TRAINING = ("ufo_core.train", "ufo_core.nn", "ufo_core.env", "ufo_core.export", "ufo_core.config",
                "ufo_core.robot", "ufo_core.sim", "ufo_core.eval", "ufo_fb", "ufo_tech")


def blocking(*names: str) -> str:
    """Python source that makes importing any of `names` (or a submodule) raise ImportError."""
    return f"""
import importlib.abc, sys
BLOCKED = {names!r}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + ".") for b in BLOCKED):
            raise ImportError("blocked: " + name)
sys.meta_path.insert(0, Blocker())
"""
