"""Constitutional AI (Bai et al. 2022, "Constitutional AI: harmlessness from AI feedback").

Two stages: ``cai_sl`` (SL-CAI: the model critiques and revises its own red-team answers under the principles
of ``data/constitution.yaml``, then is fine-tuned on the revisions) and ``cai_rl`` (RL-CAI: AI-feedback soft
labels, a soft-label preference model, PPO against it, and the experiment's comparison table).

Read first: ``constitution.py`` (the constitution, the critique genre the tiny model is taught, AI feedback),
then ``sl.py`` (stage ``cai_sl``) and ``rl.py`` (stage ``cai_rl``).
"""
