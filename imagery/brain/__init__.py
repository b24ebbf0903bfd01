"""The neural maps of the model (docs/model.md, "The maps"): C1, C2, C3, C4 and
softmax action selection over PMC. Each map is an ``nn.Module`` whose learnt
state lives in buffers (``state_dict`` round-trips it); learning is local, not
backprop.  What an infant asks of each map, for maps of one's own, is its role's
protocol (:mod:`imagery.brain.protocols`).
"""

from imagery.brain.forward import ForwardModel
from imagery.brain.hebbian import N_AFFORDANCES, N_GOALS, AffordanceMap, DeltaRuleConfig, DeltaRuleMap, GoalMap
from imagery.brain.protocols import AffordanceModel, DeltaRuleModel, GoalModel, ImageryModel, MapModule, QModel
from imagery.brain.qlearning import QConfig, QMap
from imagery.brain.registry import MAPS, Brain, register_map
from imagery.brain.selection import softmax_probabilities, softmax_select
from imagery.brain.som import ImagerySOM, SOMConfig

__all__ = [
    "MAPS",
    "N_AFFORDANCES",
    "Brain",
    "N_GOALS",
    "AffordanceMap",
    "AffordanceModel",
    "DeltaRuleConfig",
    "DeltaRuleMap",
    "DeltaRuleModel",
    "ForwardModel",
    "GoalMap",
    "GoalModel",
    "ImageryModel",
    "ImagerySOM",
    "MapModule",
    "QConfig",
    "QMap",
    "QModel",
    "SOMConfig",
    "softmax_probabilities",
    "register_map",
    "softmax_select",
]
