"""The state one run of the main job's stages shares (and `deltabench compare` reuses)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.model.engine import Engine
from deltabench.progress import Progress
from deltabench.reports.render import Job


@dataclass
class RunContext:
    """What the stages read and the few things they add to: ``engine_failures`` (one line per
    engine run that failed; the run still goes on and ends with exit code 1)."""

    out: Path
    progress: Progress
    description: RobotDescription
    engines: list[str]  # the names asked for; after the warm-up, those that built and ran
    seed: int = 0
    quick: bool = False
    engine: dict[str, Engine] = field(default_factory=dict)  # name -> the built, warmed engine
    cad_job: Job | None = None  # the CAD regeneration's worker job, started first
    engine_failures: list[str] = field(default_factory=list)
    warm_up_s: dict[str, float] = field(default_factory=dict)  # name -> build and first runs

    def fail_engine(self, line: str) -> None:
        self.engine_failures.append(line)
