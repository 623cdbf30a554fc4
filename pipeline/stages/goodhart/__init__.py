"""Goodhart in the RL loop: conservative reward-model ensembles (Coste et al. 2023) against single RMs, the
overoptimization curve's peak / end analysis, and a hack-onset monitor that needs no gold, validated by gold.

Read first: ``analysis.py`` (the ``goodhart`` stage: what it reads from the ``ppo`` and ``bon`` stages and writes
under ``results.json`` ``goodhart``), then ``peak_end.py`` (peak chosen on selection prompts, end minus peak on test
prompts, clustered by prompt identity), ``signals.py`` (the gold-free signals, pure functions of a run's curves),
``stopping.py`` (the stopping rule, its calibration and its regret) and ``monitor.py`` (the same signals inside a
PPO run: ``ppo.monitor``). The ensemble objectives themselves are reward sources
(``pipeline.reward_spec.combine_scores``: ``mean:``, ``min:``, ``uwo:<lambda>:``).
"""
