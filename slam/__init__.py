"""deepseqslam: the application layer (datasets, evaluation, pipeline, config, CLI).

It composes three independent libraries that never import it: ``frontend`` (odometry),
``loop_closure`` (place recognition) and ``backend`` (pose graph).
"""

__version__ = "0.1.0"
