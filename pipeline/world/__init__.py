"""The synthetic world: task families, gold reward, simulated labelers, noisy demonstrator."""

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
