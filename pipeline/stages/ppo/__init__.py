"""PPO with a KL penalty (Schulman et al. 2017; Ziegler et al. 2019; Ouyang et al. 2022), our own loop.

TRL 1.x has no PPO trainer, so this family is written here, cleanrl-style: one stage, ``ppo``, paid by a
reward model, by gold (the labelled oracle arm) or per token by the prm stage's models.

Read first: ``loop.py`` (the stage: rollouts, evaluations, checkpoints), then ``steps.py`` (one update as
named steps: score the rollout, advantages, the clipped update). Then ``config.py`` (the stage's config and one
run's spec), ``model.py`` (policy + value in one module, the value head on the trunk), ``rewards.py`` (the
reward sources and their standardisation) and ``report.py`` (the stage's figures and report.md).
"""

from pipeline.compat import moved

# before house v2 ``pipeline.stages.ppo`` was a module: its names still resolve, with a warning, for one release
__getattr__ = moved(__name__, ("pipeline.stages.ppo.loop", "pipeline.stages.ppo.steps", "pipeline.stages.ppo.config",
                               "pipeline.stages.ppo.model", "pipeline.stages.ppo.rewards"))
