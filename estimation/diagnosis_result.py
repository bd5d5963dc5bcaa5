"""What a diagnosis returns: the effects it named, the rigid-body changes, the gap before and
after, the steps of the search; ``to_json()`` is diagnosis.json (docs/formats/diagnosis.md)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from deltabench.formats import format_id

FORMAT = format_id("diagnosis")


@dataclass
class DiagnosisResult:
    data: list  # the files
    nominal: dict  # {"kind": "cad" | "file" | "baseline", "source"}
    effects: list  # per effect named: id, joints, parameters, std, units, evidence, not_separable_from
    rigid_body_changes: list  # significant moves of the re-identified base parameters
    gap: dict  # metric, before, after, noise floors and ratios
    status: str  # "explained" or "not explained"
    verdict: str  # the status in a sentence
    steps: list  # per step: the candidates' scores, what was added or removed, or why it stopped
    base_parameters: dict  # count, items (re-identified or held), held
    where: dict  # the nominal's residual analysis: windows, correlations, spectra
    not_separable_from_rigid_body: dict  # per candidate: the base parameters it moves with
    final_residual: list
    settings: dict
    library: dict | None = None  # per candidate, its parameters with the whole library free
    wall_time_s: float | None = None
    verification: dict | None = None  # the final model's gap on another engine, when asked
    warnings: list | None = None  # plausibility checks a forced run failed (the verb sets them)
    format: str = FORMAT
    engine: str = "regressor"

    HEAD = ("format", "data", "engine")  # written first
    OPTIONAL = ("verification", "warnings", "library")  # written only when set

    @property
    def explained(self) -> bool:
        return self.status == "explained"

    def to_json(self) -> dict:
        names = list(self.HEAD) + [f.name for f in fields(self) if f.name not in self.HEAD]
        return {n: getattr(self, n) for n in names if not (n in self.OPTIONAL and getattr(self, n) is None)}
