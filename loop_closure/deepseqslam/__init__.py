"""DeepSeqSLAM (Chancán & Milford 2020): a trainable sequence-based place recognizer (torch).

Importing this package does not import torch; building, training or loading a model does.
"""

from loop_closure.deepseqslam.recognizer import DeepSeqSLAM, DeepSeqSLAMSettings

__all__ = ["DeepSeqSLAM", "DeepSeqSLAMSettings"]
