"""Direct preference optimisation (Rafailov et al. 2023) and IPO (Azar et al. 2023), offline and online.

Two stages: ``dpo`` (TRL's DPOTrainer on the RM's own preference pairs, with ``loss: ipo`` the IPO loss) and
``online_dpo`` (iterative on-policy DPO: fresh pairs from the current policy labelled by the RM; Guo et al.
2024, Xu et al. 2024), both evaluated like every policy stage (``pipeline.stages.policy``).

Read first: ``offline.py`` (stage ``dpo``), then ``online.py`` (stage ``online_dpo``, our own loop on
``pipeline.losses.dpo_loss``).
"""
