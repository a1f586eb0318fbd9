"""sparc.train (folder `sparc/train/`): training SpaRC checkpoints (torch; never imported by
sparc.runtime or sparc.calib).

Split by concern: `config` (TrainConfig), `targets` (annotations -> box codes in the reference frame),
`matching` (Hungarian assignment per decoder layer), `losses` (focal + L1 on every layer), `data`
(frames through the runtime's own source, preprocessors and memory state), `trainer` (streaming
temporal training, checkpoints, resume), `evaluate` (val-split submission and nuScenes metrics),
`cli` (`sparc-train`, a shell over `train()`).
"""

from sparc.train.config import TrainConfig
from sparc.train.errors import TrainError

__all__ = ["TrainConfig", "TrainError"]
