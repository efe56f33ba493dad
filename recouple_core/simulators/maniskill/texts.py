"""Task texts and rationales of the ManiSkill suite (docs/benchmarks.md §1).

:data:`PARAPHRASES` holds the diversity experiment's 16 rationales per task: synonyms ("cube is
bigger", "object is larger"), descriptors naming the larger cube's training colour ("red cube
is larger"), passive forms ("larger cube is picked") and negations ("smaller cube is not
picked"). The first is the original rationale.
"""

from __future__ import annotations

TASK_TEXTS = {
    "pick": "pick up larger cube to target sphere",
    "place": "place larger cube in target bin",
    "push": "push larger cube toward target line",
    "pull": "pull larger cube toward green line",
}
RATIONALE = "the cube is larger"
_TRAIN_COLOUR = {"pick": "red", "place": "blue", "push": "blue", "pull": "red"}
_VERB = {"pick": "picked", "place": "placed", "push": "pushed", "pull": "pulled"}


def _paraphrases(task: str) -> tuple[str, ...]:
    colour, verb = _TRAIN_COLOUR[task], _VERB[task]
    synonyms = (
        RATIONALE,
        "the cube is bigger",
        "the object is larger",
        "the block is bigger",
        "it handles the bigger cube",
        "the chosen cube is the larger one",
    )
    descriptors = (
        f"the {colour} cube is larger",
        f"the {colour} block is bigger",
        f"it moves the larger {colour} cube",
    )
    passive = (
        f"the larger cube is {verb}",
        f"the bigger cube is {verb}",
        f"the larger block is {verb}",
        f"the bigger object is {verb}",
    )
    negation = (
        f"the smaller cube is not {verb}",
        f"the small cube is not {verb}",
        "the smaller block is left alone",
    )
    return synonyms + descriptors + passive + negation


PARAPHRASES: dict[str, tuple[str, ...]] = {task: _paraphrases(task) for task in TASK_TEXTS}
