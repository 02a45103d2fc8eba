"""gp_torchrl: interpretable reinforcement learning by genetic programming on TorchRL.

A population of small symbolic programs (DEAP syntax trees) is compiled into one batched,
differentiable torch module, the :class:`Forest`, whose numeric constants are trainable.
"""

from gp_torchrl.linear import Program, ProgramBatch, program_from_dict, program_to_dict
from gp_torchrl.rl.actors import (
    ArgmaxAction,
    BestTest,
    ClipAction,
    episode_returns,
    make_deterministic_actor,
    make_logits_module,
    make_policy_actor,
    make_probabilistic_actor,
    make_q_actor,
)
from gp_torchrl.rl.assessment import Assessment, EpisodeTracker, assess
from gp_torchrl.rl.envs import lane_seeds, make_lanes
from gp_torchrl.rl.policies import policy_from_entry
from gp_torchrl.rl.spaces import EnvSpaces, SpaceError, probe_spaces
from gp_torchrl.run.files import save_individuals
from gp_torchrl.run.hydra_conf import register as _register_configs
from gp_torchrl.trees.export import (
    TreeParseError,
    formula_strings,
    individual_from_dict,
    individual_to_dict,
    load_individuals,
    parse_tree,
    to_string,
    to_sympy,
)
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.population import (
    individual_major,
    linear_forest,
    per_individual_loss,
    random_forest,
    replay_rows,
)
from gp_torchrl.trees.primitives import PRIMITIVE_SETS, PRIMITIVES, complexity, make_pset

__all__ = [
    "PRIMITIVES",
    "PRIMITIVE_SETS",
    "ArgmaxAction",
    "Assessment",
    "BestTest",
    "ClipAction",
    "EnvSpaces",
    "EpisodeTracker",
    "Forest",
    "Program",
    "ProgramBatch",
    "SpaceError",
    "TreeParseError",
    "assess",
    "complexity",
    "episode_returns",
    "formula_strings",
    "individual_from_dict",
    "individual_major",
    "individual_to_dict",
    "lane_seeds",
    "linear_forest",
    "load_individuals",
    "make_deterministic_actor",
    "make_lanes",
    "make_logits_module",
    "make_policy_actor",
    "make_probabilistic_actor",
    "make_pset",
    "make_q_actor",
    "parse_tree",
    "per_individual_loss",
    "policy_from_entry",
    "probe_spaces",
    "program_from_dict",
    "program_to_dict",
    "random_forest",
    "replay_rows",
    "save_individuals",
    "to_string",
    "to_sympy",
]

__version__ = "0.1.0"

_register_configs()  # the schema's defaults, the base of conf/'s YAML files (run/hydra_conf.py)
