"""The model package's errors sit under ModelError (and SparcError) and keep their builtin bases."""

import pytest

from sparc.checkpoint import CheckpointError
from sparc.config import ConfigError
from sparc.errors import ModelError, SparcError
from sparc.modules.radar_encoder import RadarInputError
from sparc.modules.sff import SFFShapeError


@pytest.mark.parametrize(
    "cls, builtin",
    [
        (CheckpointError, RuntimeError),
        (ConfigError, ValueError),
        (RadarInputError, ValueError),
        (SFFShapeError, ValueError),
    ],
)
def test_model_errors_are_model_errors_and_keep_their_builtin_base(cls, builtin):
    assert issubclass(cls, ModelError) and issubclass(cls, SparcError) and issubclass(cls, builtin)


# Every package of the one import root; the walk imports each module (torch-side ones included).
_PACKAGES = ("sparc", "sparc.calib", "sparc.runtime", "sparc.export", "sparc.synth", "sparc.benchmarks")


def _error_classes() -> dict[str, list[type]]:
    import importlib
    import inspect
    import pkgutil

    found: dict[str, list[type]] = {}
    for root in _PACKAGES:
        pkg = importlib.import_module(root)
        for name in [root] + [m.name for m in pkgutil.walk_packages(pkg.__path__, f"{root}.")]:
            mod = importlib.import_module(name)
            for cls_name, cls in inspect.getmembers(mod, inspect.isclass):
                if issubclass(cls, Exception) and cls.__module__ == name and not cls_name.startswith("_"):
                    found.setdefault(cls_name, [])
                    if cls not in found[cls_name]:
                        found[cls_name].append(cls)
    return found


def test_every_public_error_class_derives_from_sparc_error():
    classes = _error_classes()
    assert len(classes) > 20
    assert [n for n, cs in classes.items() if not all(issubclass(c, SparcError) for c in cs)] == []


def test_error_class_names_are_unique_across_packages():
    assert {n: [c.__module__ for c in cs] for n, cs in _error_classes().items() if len(cs) > 1} == {}
