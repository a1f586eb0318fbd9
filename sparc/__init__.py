"""SpaRC camera+radar 3D detector: model, export and runtime under one import root.

Kept free of heavy imports: `import sparc` must not import torch (the runtime imports
`sparc.config` and `sparc.spec` on edge installs). Model entry points load torch on first use.
"""

__version__ = "0.1.0"


def build_model(variant="tiny", **overrides):
    """A `SpaRC` torch model from a preset name (`tiny`, `small`, `base`, `large`, `truckscenes`) or a
    `SpaRCConfig`; keyword overrides change config fields. Imports torch."""
    from sparc.model import build_model as _build

    return _build(variant, **overrides)
