"""TRL's online RL trainers as peers of our PPO: GRPO (Shao et al. 2024) and RLOO (Ahmadian et al. 2024).

Two stages, ``grpo`` and ``rloo``: the SFT policy trained by TRL's ``GRPOTrainer`` / ``RLOOTrainer`` with an
rm-stage RM as the reward function, evaluated like every policy stage, so the report puts them on the same
gold-KL frontier as PPO and DPO.

Read first: ``grpo.py`` (stage ``grpo`` and the driver both stages share), then ``rloo.py``.
"""
