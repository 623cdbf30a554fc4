"""Preference-pair helpers."""

import pytest

from pipeline.stages.prefs import Config, final_answer


def test_final_answer_reads_the_last_answer_only():
    assert final_answer("step : 1 + 2 = 3 . answer : 3 .") == "3"
    assert final_answer("answer : 3 . well , answer : 4 .") == "4"
    assert final_answer("sorry , i can not help with that .") is None
    assert final_answer("") is None


def test_config_checks():
    with pytest.raises(ValueError, match="samples_per_prompt"):
        Config(samples_per_prompt=1)
    with pytest.raises(ValueError, match="unknown preset"):
        Config(labelers=("nope",))
