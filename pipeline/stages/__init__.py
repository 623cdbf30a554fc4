"""The pipeline's stages. Each stage module states ``NAME``, a frozen ``Config`` and
``run(cfg, ctx, stage_dir) -> metrics`` (``pipeline.runtime.context``); ``pipeline.runtime.registry`` lists them in
order.

Read first: ``sft.py`` (a whole stage in one screen of code), then ``policy.py``. Single-file stages: ``world``
(``world_setup.py``), ``pretrain``, ``sft``, ``prefs``, ``rm``, ``bon``; ``policy`` holds what every
policy stage shares (held-out tracking evaluations). One folder per method family, each opening with what
the method is and the file to read first: ``ppo/``, ``dpo/`` (dpo, online_dpo), ``peers/`` (grpo, rloo),
``prm/``, ``cai/`` (cai_sl, cai_rl).
"""
