"""A reward string parsed once: every form, and the errors that name what is allowed."""

import pytest

from pipeline.reward_spec import RewardSpec
from pipeline.stages.ppo.ppo_config import PPORun


@pytest.mark.parametrize("text, kind, arg, members, oracle", [
    ("gold", "gold", "", (), True), ("oracle:sycophantic", "oracle", "sycophantic", (), True),
    ("prm:potential", "prm", "potential", (), False), ("rm_a", "rm", "", ("rm_a",), False),
    ("rm_a+rm_b", "rm", "", ("rm_a", "rm_b"), False),
])
def test_every_form(text, kind, arg, members, oracle):
    s = RewardSpec.parse(text)
    assert (s.text, s.kind, s.arg, s.members, s.is_oracle) == (text, kind, arg, members, oracle)


@pytest.mark.parametrize("bad", ["", "rm_a+", "+rm_b", "rm_a++rm_b"])
def test_an_empty_member_is_refused(bad):
    with pytest.raises(ValueError, match="an RM name"):
        RewardSpec.parse(bad)


def test_a_ppo_run_parses_its_reward_once_and_names_the_field():
    run = PPORun(reward="rm_a+rm_b")
    assert run.reward_spec is run.reward_spec and run.reward_spec.members == ("rm_a", "rm_b")
    with pytest.raises(ValueError, match=r"ppo.runs\[ppo\]\.reward"):
        PPORun(reward="rm_a+")
    with pytest.raises(ValueError, match="the prm forms are"):
        PPORun(reward="prm:nope")
