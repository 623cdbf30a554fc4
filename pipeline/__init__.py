"""rlhf-lab: the RLHF pipeline that runs on a laptop, on a synthetic world with a known gold reward.

The package, by folder: ``world/`` (the synthetic world and its gold reward, a program), ``stages/`` (one module
or folder per pipeline stage), ``stats/`` (the verdicts' statistics), ``report/`` (report.md, report.html,
figures), ``runtime/`` (run directory, configs, context, threads, processes), ``mdp/`` (classic tabular
algorithms). At the top: the command line (``cli.py``), the chain runner (``run.py``), the models
(``modeling.py``), sampling (``sampling.py``), the evaluation harness (``evaluate.py``), the losses
(``losses.py``), reward models as reward sources (``reward_models.py``) and preference data from disk
(``external_prefs.py``). Read ``docs/architecture.md`` first.
"""

import importlib.abc
import sys

__version__ = "0.1.0"

# Module paths that moved: importing one is an error that names the new home (no alias, no silent redirect).
MOVED = {
    "pipeline.compat": "nothing (removed)", "pipeline.prm": "pipeline.stages.prm",
    "pipeline.cai": "pipeline.stages.cai.constitution", "pipeline.config": "pipeline.runtime.config_io",
    "pipeline.context": "pipeline.runtime.context", "pipeline.threads": "pipeline.runtime.threads",
    "pipeline.parallel": "pipeline.runtime.parallel", "pipeline.rundir": "pipeline.runtime.rundir",
    "pipeline.manifest": "pipeline.runtime.manifest", "pipeline.trackers": "pipeline.runtime.trackers",
    "pipeline.registry": "pipeline.runtime.registry", "pipeline.power": "pipeline.stats.power",
    "pipeline.report_html": "pipeline.report.html", "pipeline.report_rm": "pipeline.report.rm_tables",
    "pipeline.report_verdicts": "pipeline.report.verdict_text", "pipeline.figures": "pipeline.report.figures",
    "pipeline.rewards": "pipeline.reward_models", "pipeline.stages.world": "pipeline.stages.world_setup",
    "pipeline.world.config": "pipeline.world.world_config", "pipeline.world.sycophancy": "pipeline.world.adoption",
    "pipeline.stages.ppo.config": "pipeline.stages.ppo.ppo_config",
    "pipeline.stages.ppo.rewards": "pipeline.stages.ppo.scoring",
    "pipeline.stages.ppo.report": "pipeline.stages.ppo.ppo_report",
    "pipeline.stages.prm.config": "pipeline.stages.prm.prm_config",
    "pipeline.stages.prm.rewards": "pipeline.stages.prm.token_rewards",
    "pipeline.stages.prm.evaluate": "pipeline.stages.prm.prm_report", "pipeline.mdp.cli": "pipeline.mdp.demos",
}


class _MovedModules(importlib.abc.MetaPathFinder):
    """Turns an import of a moved module path into one ``ModuleNotFoundError`` naming where it went."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> None:
        if name in MOVED:
            raise ModuleNotFoundError(f"No module named {name!r}: it moved to {MOVED[name]}", name=name)
        return None


sys.meta_path.insert(0, _MovedModules())
