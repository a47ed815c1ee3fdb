"""The validator's records: the two modes, one verdict (a value against a bound), a study's
result (checks, tables, figures and every number), and the JSON files of the benchmarks."""
from __future__ import annotations

from dataclasses import dataclass, field

from dvr_mi.core import outputs

QUICK, FULL = "quick", "full"


@dataclass
class Check:
    """One verdict: a measured value against a bound."""
    name: str
    value: float
    bound: float
    passed: bool
    detail: str = ""

    def as_dict(self):
        return {"name": self.name, "value": float(self.value), "bound": float(self.bound),
                "passed": bool(self.passed), "detail": self.detail}


@dataclass
class StudyResult:
    name: str
    title: str
    checks: list = field(default_factory=list)
    tables: dict = field(default_factory=dict)      # name -> (header, rows)
    figures: list = field(default_factory=list)     # file names inside the report folder
    data: dict = field(default_factory=dict)        # every measured number, for the JSON
    seconds: float = 0.0

    @property
    def passed(self):
        return all(c.passed for c in self.checks)

    def check(self, name, value, bound, passed=None, detail=""):
        ok = bool(value <= bound) if passed is None else bool(passed)
        self.checks.append(Check(name, float(value), float(bound), ok, detail))
        return ok

    def as_dict(self):
        return {"name": self.name, "title": self.title, "passed": self.passed,
                "seconds": self.seconds, "checks": [c.as_dict() for c in self.checks],
                "tables": {k: {"header": h, "rows": r} for k, (h, r) in self.tables.items()},
                "figures": self.figures, "data": self.data}


def write_json(path, data):
    """Write a benchmark's or study's numbers to ``path`` (its folder created) and say so: whole
    or not at all (written beside it, then renamed), so that Ctrl-C leaves no partial file."""
    outputs.write_json(path, data)
    print(f"wrote {path}")
