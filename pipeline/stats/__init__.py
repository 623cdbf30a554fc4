"""Statistics of the verdicts: which method beat which, and how sure we can be.

Read first: ``inference.py`` (the maths: split by prompt identity, choose on selection prompts, report on test
prompts, bootstrap and t inference over seeds, family-wise intervals, outcomes against the equivalence margin).
Then ``verdicts.py`` (a run directory's families of comparisons through that maths: ``compute_verdicts``),
``power.py`` (the prompts or seeds a difference needs, and the null simulation) and ``intervals.py`` (the one
standard error and t interval every report uses).
"""
