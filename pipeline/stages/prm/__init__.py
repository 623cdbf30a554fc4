"""Process vs outcome supervision (Lightman et al. 2023, "Let's verify step by step"; Uesato et al. 2022).

One stage, ``prm``: step labels from a simulated annotator and from Monte Carlo rollouts (Wang et al. 2024,
Math-Shepherd), a process reward model (a probability per step) and an outcome reward model (one per
solution) on the SFT backbone, and best-of-N selection with each against majority vote and pass@N. Its
models also pay PPO per token (``ppo.runs[].reward: prm:FORM``, ``token_rewards.py``).

Read first: ``stage.py`` (the stage, top to bottom). Then ``prm_config.py``, ``labels.py`` (segments, labels,
the selection estimators), ``models.py`` (the PRM and ORM heads), ``prm_report.py`` (figure and
report) and ``token_rewards.py`` (per-token reward forms for PPO).
"""
