"""What a run tells its reader: ``report.md``, ``report.html`` and their figures, written from a run directory.

Read first: ``markdown.py`` (``render_report``: the order of the report). Then ``checkpoints.py`` (every evaluated
checkpoint as one record, and means over seeds), ``verdict_text.py`` (the verdicts and the power plan in words),
``rm_tables.py`` (reward-model accuracy by pair type), ``figures.py`` (the frontier figure) and ``html.py`` (the
same report as one self-contained page, with every checkpoint's samples).
"""
