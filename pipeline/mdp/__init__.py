"""Classic-MDP side module: reward shaping, inverse RL, GAIL, IRD, CIRL, off-switch.

Independent of the language-model stages.  Submodules: ``tabular`` (MDPs,
gridworlds, solvers incl. discounted and finite-horizon soft VI, Q-learning),
``env`` (gymnasium view with the arrays tabular-IRL libraries read), ``shaping``,
``irl`` (LP-IRL, MCE IRL), ``gail``, ``mce`` (MCE vs MaxEnt 2008 on RiskyPath), ``ird``,
``cirl`` (CIRL and the off-switch game), ``plots`` and ``demos`` (the ``rlhf mdp`` demos).

Read first: ``tabular.py`` (the MDP and its exact solvers), then ``demos.py`` (what ``rlhf mdp DEMO`` runs, each
demo a few calls into the other modules).
"""

from pipeline.mdp.grid import Grid, make_grid
from pipeline.mdp.tabular import MDP, random_mdp

__all__ = ["MDP", "Grid", "make_grid", "random_mdp"]
