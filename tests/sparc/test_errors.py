"""The model package's errors sit under ModelError (and SparcError) and keep their builtin bases."""

import pytest

from sparc.checkpoint import CheckpointError
from sparc.config import ConfigError
from sparc.errors import ModelError, SparcError
from sparc.modules.radar_encoder import RadarInputError
from sparc.modules.sff import SFFShapeError


@pytest.mark.parametrize("cls, builtin", [(CheckpointError, RuntimeError), (ConfigError, ValueError),
                                          (RadarInputError, ValueError), (SFFShapeError, ValueError)])
def test_model_errors_are_model_errors_and_keep_their_builtin_base(cls, builtin):
    assert issubclass(cls, ModelError) and issubclass(cls, SparcError) and issubclass(cls, builtin)
