"""recouple_core: reward learning from pairwise preferences with rationales (ReCouPLe).

The ML library of ReCouPLe Studio. It depends on numpy and torch only; transformers and the
simulators are imported lazily by the functions that need them.
"""

from recouple_core.dataset import DatasetError, PreferenceData, concat_preferences, load_preferences

__all__ = ["DatasetError", "PreferenceData", "concat_preferences", "load_preferences"]
