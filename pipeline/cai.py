"""Deprecated alias: the constitution and AI-feedback helpers moved to ``pipeline.stages.cai.constitution``."""

from pipeline.compat import moved

__getattr__ = moved(__name__, ("pipeline.stages.cai.constitution",))
