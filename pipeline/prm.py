"""Deprecated alias: the process/outcome reward models moved to ``pipeline.stages.prm`` (labels, models, rewards)."""

from pipeline.compat import moved

__getattr__ = moved(__name__, ("pipeline.stages.prm.labels", "pipeline.stages.prm.models",
                               "pipeline.stages.prm.rewards"))
