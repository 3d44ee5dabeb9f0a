"""The interaction dictionary (METHOD.md section 4, paper Table 1, eq. 3-11).

An interaction type is an ordered pair of surface labels, ``a`` for actor A's interest volume
and ``b`` for B's, plus a mode for ``lateral&lateral``. Every type requires contact (the set
``X`` of contacting voxel pairs is non-empty, eq. 3); then:

========================  =================================================================
type                      condition (equalities within ``e_t`` frames)
========================  =================================================================
``end&start``             every pair: ``t_end^A = T_end`` and ``t_start^B = T_start`` (eq. 4)
``start&end``             every pair: ``t_start^A = T_start`` and ``t_end^B = T_end``
``end&end``               every pair: ``t_end^A = t_end^B = T_end`` (eq. 8)
``start&start``           every pair: ``t_start^A = t_start^B = T_start`` (eq. 9)
``end&lateral``           every pair: ``t_end^A = T_end`` (eq. 10)
``lateral&end``           every pair: ``t_end^B = T_end``
``start&lateral``         every pair: ``t_start^A = T_start`` (eq. 11)
``lateral&start``         every pair: ``t_start^B = T_start``
``lateral&lateral``       mode ``always``: every frame has a pair occupied in both (eq. 5);
                          ``sometimes``: some frame does (eq. 6); ``never``: every pair has
                          ``t_start^A > t_end^B - e_t``, A arrives only after B left (eq. 7)
========================  =================================================================

Each type with A and B exchanged is the type with its labels exchanged (``swapped()``), except
``lateral&lateral``/``never``, which is directional: A is the one arriving later (the attacker),
so swapping the actors of a "never" key means naming the other actor A.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ScriptError, suggest
from ..volumes.surface import Label

__all__ = [
    "Label", "InteractionType", "TYPES", "TYPE_NAMES", "LATERAL_MODES", "ALL_TYPES",
    "interaction_type",
]

LATERAL_MODES = ("always", "sometimes", "never")


_SIDE_WORDS = {
    Label.START: "as it is at the first frame",
    Label.END: "as it is at the last frame",
    Label.LATERAL: "anywhere along its path",
}

_EXAMPLES = {
    ("end", "start"): "push & pull",
    ("end", "end"): "attack & guard, raise arm",
    ("start", "start"): "after attack & guard, arm down",
    ("end", "lateral"): "punch",
    ("start", "lateral"): "after punch",
    ("lateral", "lateral", "always"): "shake hands",
    ("lateral", "lateral", "never"): "attack & dodge",
}


@dataclass(frozen=True)
class InteractionType:
    """One entry of the interaction dictionary.

    Attributes
    ----------
    a, b : Label
        Label of A's and of B's interest volume at the contact.
    mode : str or None
        ``"always"``, ``"sometimes"`` or ``"never"`` for ``lateral&lateral``, else ``None``.
    """

    a: Label
    b: Label
    mode: str | None = None

    def __post_init__(self) -> None:
        for side in ("a", "b"):
            value = getattr(self, side)
            if not isinstance(value, Label):
                try:
                    object.__setattr__(self, side, Label(value))
                except ValueError:
                    raise ScriptError(
                        f"interaction label {value!r} is unknown; use one of "
                        f"'start', 'end', 'lateral'{suggest(value, [l.value for l in Label])}"
                    ) from None
        lateral = self.a is Label.LATERAL and self.b is Label.LATERAL
        if lateral and self.mode not in LATERAL_MODES:
            raise ScriptError(
                f"type 'lateral&lateral' needs mode = 'always', 'sometimes' or 'never', got "
                f"{self.mode!r}{suggest(self.mode or '', LATERAL_MODES)}"
            )
        if not lateral and self.mode is not None:
            raise ScriptError(
                f"mode {self.mode!r} only applies to type 'lateral&lateral', not "
                f"'{self.a.value}&{self.b.value}'; remove the mode"
            )

    # -- naming -------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The script name, e.g. ``"end&end"`` (without the mode)."""
        return f"{self.a.value}&{self.b.value}"

    @property
    def label(self) -> str:
        """Name with the mode, e.g. ``"lateral&lateral (never)"``, for messages."""
        return self.name if self.mode is None else f"{self.name} ({self.mode})"

    @property
    def per_frame(self) -> bool:
        """True for the modes decided frame by frame (``always``, ``sometimes``)."""
        return self.mode in ("always", "sometimes")

    @property
    def condition(self) -> str:
        """The condition on contacting voxels, as a formula."""
        if self.mode == "always":
            return "every frame t has a contacting pair occupied at t in both"
        if self.mode == "sometimes":
            return "some frame t has a contacting pair occupied at t in both"
        if self.mode == "never":
            return "t_start^A > t_end^B - e_t for every contacting pair"
        parts = []
        for side, label in (("A", self.a), ("B", self.b)):
            if label is Label.START:
                parts.append(f"t_start^{side} <= T_start + e_t")
            elif label is Label.END:
                parts.append(f"t_end^{side} >= T_end - e_t")
        return " and ".join(parts) + " for every contacting pair"

    @property
    def description(self) -> str:
        """What the type means, in words."""
        key = (self.a.value, self.b.value) if self.mode is None else (
            self.a.value, self.b.value, self.mode)
        example = _EXAMPLES.get(key)
        if self.mode == "always":
            text = "A and B touch laterally at every frame of the segment"
        elif self.mode == "sometimes":
            text = "A and B touch laterally at some frame of the segment"
        elif self.mode == "never":
            text = ("A passes where B was, but only after B has left: they never meet at the "
                    "same time")
        else:
            text = (f"A's volume {_SIDE_WORDS[self.a]} touches B's volume "
                    f"{_SIDE_WORDS[self.b]}, and nowhere else")
        return f"{self.label}: {text}" + (f" (e.g. {example})" if example else "")

    def swapped(self) -> "InteractionType":
        """The same interaction seen with A and B exchanged (``"end&start"`` -> ``"start&end"``).

        ``lateral&lateral`` modes map to themselves; ``never`` is directional (see module doc).
        """
        return InteractionType(self.b, self.a, self.mode)

    @classmethod
    def from_string(cls, text: str, mode: str | None = None) -> "InteractionType":
        """Parse a script type name such as ``"end&start"``; raises `ScriptError` with a hint."""
        key = str(text).strip().lower().replace(" ", "")
        if key not in TYPE_NAMES:
            raise ScriptError(
                f"interaction type {text!r} is unknown{suggest(key, TYPE_NAMES)}; use one of "
                + ", ".join(TYPE_NAMES)
            )
        a, b = key.split("&")
        if mode is not None:
            mode = str(mode).strip().lower()
        return cls(Label(a), Label(b), mode)

    # -- the temporal predicate shared by the reference and the search ---------------------
    def pairs_ok(
        self,
        ta_start: np.ndarray,
        ta_end: np.ndarray,
        tb_start: np.ndarray,
        tb_end: np.ndarray,
        *,
        tau: int,
        frames_tol: int = 0,
    ) -> np.ndarray:
        """Per-pair temporal condition (eq. 4, 7-11), broadcast over the inputs.

        Parameters
        ----------
        ta_start, ta_end : int arrays
            ``t_start``/``t_end`` of A's voxel of each contacting pair (frames).
        tb_start, tb_end : int arrays
            The same for B's voxel of the pair.
        tau : int
            Frames in the segment, ``T_end = tau - 1``.
        frames_tol : int
            ``e_t``.

        Returns
        -------
        bool array
            True where the pair satisfies the type. For ``always``/``sometimes`` every pair is
            True: those modes are decided per frame.
        """
        ta_start, ta_end, tb_start, tb_end = np.broadcast_arrays(
            np.asarray(ta_start), np.asarray(ta_end), np.asarray(tb_start), np.asarray(tb_end))
        e = int(frames_tol)
        t_end = int(tau) - 1
        if self.mode == "never":
            return ta_start.astype(np.int64) > tb_end.astype(np.int64) - e
        ok = np.ones(ta_start.shape, dtype=bool)
        if self.per_frame:
            return ok
        for label, ts, te in ((self.a, ta_start, ta_end), (self.b, tb_start, tb_end)):
            if label is Label.START:
                ok &= ts <= e
            elif label is Label.END:
                ok &= te >= t_end - e
        return ok


TYPE_NAMES = (
    "end&start", "start&end", "end&end", "start&start", "end&lateral", "lateral&end",
    "start&lateral", "lateral&start", "lateral&lateral",
)

TYPES: dict[str, InteractionType] = {
    name: InteractionType(Label(name.split("&")[0]), Label(name.split("&")[1]),
                          "always" if name == "lateral&lateral" else None)
    for name in TYPE_NAMES
}
"""The nine ordered types by name; ``"lateral&lateral"`` is listed with mode ``always``."""

ALL_TYPES: tuple[InteractionType, ...] = tuple(
    t for name in TYPE_NAMES
    for t in ([TYPES[name]] if name != "lateral&lateral"
              else [InteractionType(Label.LATERAL, Label.LATERAL, m) for m in LATERAL_MODES])
)
"""Every distinct entry: the eight non-lateral types and ``lateral&lateral`` in its three modes."""


def interaction_type(name: str, mode: str | None = None) -> InteractionType:
    """The dictionary entry for a script's ``type`` and ``mode`` (mode only for lateral&lateral)."""
    return InteractionType.from_string(name, mode)
