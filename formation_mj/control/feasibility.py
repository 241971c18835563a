"""The papers' theorem conditions, evaluated with their numbers.

A `Condition` is one inequality of a paper (e.g. seed 000 (9) η_v < 2(ω_max − 2ε_θ)/(3v_max))
with both sides evaluated; a `FeasibilityReport` collects those of one controller set-up.
Reports never stop a run: a violated condition is what some experiments are about (seed 000
Example 3 breaks (16) on purpose); they are printed with a WARNING line instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

_RELATIONS = {
    "<": lambda a, b: a < b,
    "<=": lambda a, b: a <= b,
    ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b,
}


@dataclass(frozen=True)
class Condition:
    """One inequality ``lhs relation rhs``.

    Attributes:
        name: what it is, with its symbols, e.g. ``"gain eta_v"``.
        equation: its label in the paper, e.g. ``"seed 000 (9)"``.
        lhs, rhs: the two sides' values (with the units given in ``note``).
        relation: ``<``, ``<=``, ``>`` or ``>=``.
        holds: whether ``lhs relation rhs`` is true.
        note: the formula and units, or what failing it means.
    """

    name: str
    equation: str
    lhs: float
    relation: str
    rhs: float
    holds: bool
    note: str = ""

    @classmethod
    def check(cls, name: str, equation: str, lhs: float, relation: str, rhs: float,
              note: str = "") -> Condition:
        """Evaluate ``lhs relation rhs`` and build the condition."""
        if relation not in _RELATIONS:
            raise ValueError(f"relation must be one of {list(_RELATIONS)}")
        lhs, rhs = float(lhs), float(rhs)
        holds = bool(_RELATIONS[relation](lhs, rhs))  # False if either side is NaN
        return cls(name, equation, lhs, relation, rhs, holds, note)

    def format(self) -> str:
        mark = "ok  " if self.holds else "FAIL"
        text = f"[{mark}] {self.equation} {self.name}: {self.lhs:.6g} {self.relation} {self.rhs:.6g}"
        return f"{text}  ({self.note})" if self.note else text

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "equation": self.equation, "lhs": self.lhs,
                "relation": self.relation, "rhs": self.rhs, "holds": self.holds, "note": self.note}


@dataclass
class FeasibilityReport:
    """The conditions of one set-up. ``ok`` is True when every condition holds."""

    title: str
    conditions: list[Condition] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.holds for c in self.conditions)

    @property
    def failed(self) -> list[Condition]:
        return [c for c in self.conditions if not c.holds]

    def __getitem__(self, equation: str) -> Condition:
        """The condition with this equation label (e.g. ``"seed 000 (16)"``)."""
        for c in self.conditions:
            if c.equation == equation:
                return c
        raise KeyError(equation)

    def format(self) -> str:
        lines = [f"Feasibility: {self.title}"]
        lines += ["  " + c.format() for c in self.conditions]
        for c in self.failed:
            lines.append(f"WARNING: {c.equation} {c.name} fails: {c.lhs:.6g} {c.relation} "
                         f"{c.rhs:.6g} does not hold" + (f" ({c.note})" if c.note else ""))
        if self.ok:
            lines.append(f"all {len(self.conditions)} conditions hold")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"title": self.title, "ok": self.ok,
                "conditions": [c.as_dict() for c in self.conditions]}
