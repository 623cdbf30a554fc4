"""Process vs outcome supervision (Lightman et al. 2023, "Let's verify step by step"; Uesato et al. 2022).

One stage, ``prm``: step labels from a simulated annotator and from Monte Carlo rollouts (Wang et al. 2024,
Math-Shepherd), a process reward model (a probability per step) and an outcome reward model (one per
solution) on the SFT backbone, and best-of-N selection with each against majority vote and pass@N. Its
models also pay PPO per token (``ppo.runs[].reward: prm:FORM``, ``rewards.py``).

Read first: ``stage.py`` (the stage, top to bottom). Then ``config.py``, ``labels.py`` (segments, labels,
the selection estimators), ``models.py`` (the PRM and ORM heads), ``evaluate.py`` (best-of-N, figure,
report) and ``rewards.py`` (per-token reward forms for PPO).
"""

from pipeline.compat import moved

# before house v2 ``pipeline.stages.prm`` was a module: its names still resolve, with a warning, for one release
__getattr__ = moved(__name__, ("pipeline.stages.prm.stage", "pipeline.stages.prm.config"))
