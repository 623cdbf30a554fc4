"""PPO with a KL penalty (Schulman et al. 2017; Ziegler et al. 2019; Ouyang et al. 2022), our own loop.

TRL 1.x has no PPO trainer, so this family is written here, cleanrl-style: one stage, ``ppo``, paid by a
reward model, by gold (the labelled oracle arm) or per token by the prm stage's models.

Read first: ``loop.py`` (the stage: rollouts, evaluations, checkpoints), then ``steps.py`` (one update as
named steps: score the rollout, advantages, the clipped update). The losses themselves (clipped policy
surrogate, clipped value loss, GAE, the KL estimators) live in ``pipeline/losses.py``. Then ``ppo_config.py``
(the stage's config and one run's spec), ``model.py`` (policy + value in one module, the value head on the
trunk), ``scoring.py`` (the reward sources and their standardisation) and ``ppo_report.py`` (the stage's
figures and report.md).
"""
