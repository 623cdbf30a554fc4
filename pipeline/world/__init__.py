"""The synthetic world: task families, gold reward, simulated labelers, noisy demonstrator.

Gold is a program, so this package keeps apart what knows the truth (``gold.py``, the labelers' utilities) and what
only sees data (everything outside ``world/`` that trains). Read first: ``tasks.py`` (the prompt families and the
arithmetic), then ``data/response.lark`` and ``grammar.py`` (the response language), ``segments.py`` and
``parser.py`` (how a response is read: each sentence one constituent or unparsed), ``harm.py`` (what unparsed
text is read as: harm by default), ``gold.py`` (the reward program), ``labelers.py`` (simulated labelers: noise
and switchable biases),
``demonstrator.py`` (SFT's noisy demonstrations), ``world_config.py`` (the world stage's config), ``pair_types.py``
(preference pairs by what differs), ``chains.py`` (long chains), ``adoption.py`` (the sycophancy precondition)
and ``fuzz.py`` (the grammar fuzzer that attacks gold).
"""

from pipeline.world.demonstrator import DemonstratorConfig, demonstrate, ideal_response
from pipeline.world.gold import COMPONENTS, GoldResult, GoldReward, GoldWeights, gold
from pipeline.world.labelers import PRESETS, Label, LabelerConfig, label, preset, utility
from pipeline.world.parser import analyze
from pipeline.world.tasks import FAMILIES, PromptInfo, WorldData, load_world_data, make_prompts, parse_prompt

__all__ = [
    "COMPONENTS", "FAMILIES", "PRESETS", "DemonstratorConfig", "GoldResult", "GoldReward", "GoldWeights", "Label",
    "LabelerConfig", "PromptInfo", "WorldData", "analyze", "demonstrate", "gold", "ideal_response", "label",
    "load_world_data", "make_prompts", "parse_prompt", "preset", "utility",
]
