"""The constraints of a key segment and their slow reference evaluation (METHOD.md sections 4-6).

`dictionary` holds the nine interaction types; `interaction`, `visibility`, `fidelity` and
`bounds` one constraint each, as small frozen values that evaluate themselves (``holds``) and
explain a failure (``explain``, ``advice``); `problem` the key segment's `KeyProblem`, which
composes them. The placement of B that they evaluate lives in `mhvcsp.geometry.placement`.
"""
from __future__ import annotations

from .bounds import Bounds
from .constraint import Constraint
from .dictionary import TYPE_NAMES, InteractionType, interaction_type
from .fidelity import Fidelity
from .interaction import Interaction
from .problem import KeyProblem, build_constraints
from .visibility import Visibility, cone_of, own_free_depths, sees_reference

__all__ = ["Constraint", "Interaction", "Visibility", "Fidelity", "Bounds", "KeyProblem",
           "build_constraints", "cone_of", "own_free_depths", "sees_reference", "InteractionType",
           "interaction_type", "TYPE_NAMES"]
