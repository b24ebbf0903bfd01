"""What an infant's skills do, kept importable under this name: the records and functions live in
:mod:`imagery.chain`, one concept with the chain from play to a posture-4 success that they make or break.
"""

from .chain import (TOOL_FAR, Abilities, Posture4Solutions, PostureOutcome, SkillOutcome, abilities, after_pulls, perform, posture4_solutions,
                    pull_skills, skill_outcomes)

__all__ = ["skill_outcomes", "posture4_solutions", "abilities", "perform", "pull_skills", "after_pulls", "TOOL_FAR",
           "Abilities", "Posture4Solutions", "PostureOutcome", "SkillOutcome"]
