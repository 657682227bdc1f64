"""Every stage's configuration in one place. Each dataclass's defaults are the paper's.

The classes live beside the code they configure; this module gathers them so that a user (or a
script that builds a family of runs) finds them without knowing the package layout.
"""

from secad.cad.convert import ConvertConfig
from secad.data.prepare import PrepareConfig
from secad.eval.metrics import EvaluationConfig
from secad.model.config import ModelConfig
from secad.train.config import FinetuneConfig, TrainConfig

__all__ = ["ConvertConfig", "EvaluationConfig", "FinetuneConfig", "ModelConfig", "PrepareConfig", "TrainConfig"]
