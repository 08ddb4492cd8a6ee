"""``RunSpec``: one closed-loop run, and its ``run_id``, a stable hash of what is run (not of
how it is executed), so that a resumed sweep recognises its finished runs."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, ClassVar


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run. ``None`` fields mean "the scenario's / controller's default"."""

    scenario: str
    controller: str
    backend: str | None = None
    settings: str = "default"
    horizon: int | None = None
    seed: int = 0
    repeat: int = 0
    n_steps: int | None = None  # truncate the run to this many steps (the scenario is unchanged)
    substeps: int = 4
    duration: float | None = None  # override the scenario's duration (reference and plans re-sampled)
    options: tuple[tuple[str, Any], ...] = ()  # controller options, sorted (key, value) pairs
    time_limit: float | None = None  # s for this run (None: the sweep's); not part of the run_id

    # fields that say how a run is executed, not what is run: left out of the run_id, so that
    # resuming a sweep with another time limit does not redo its finished runs
    NOT_IDENTITY: ClassVar[tuple[str, ...]] = ("time_limit",)

    def to_dict(self) -> dict:
        """The spec as a JSON-ready dict (``options`` as a dict), as sweep.json stores it."""
        d = dataclasses.asdict(self)
        d["options"] = dict(self.options)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        """The spec back from ``to_dict``'s form; keys this version does not know are ignored."""
        known = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        kw["options"] = tuple(sorted(dict(kw.get("options") or {}).items()))
        return cls(**kw)

    @property
    def run_id(self) -> str:
        """A stable 12-hex-digit hash of the spec. Fields at their default are left out of
        the hash, so adding a defaulted field later keeps every existing id."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        d = {k: v for k, v in self.to_dict().items()
             if v != defaults[k] and not (k == "options" and not v) and k not in self.NOT_IDENTITY}
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    def label(self) -> str:
        """A readable name for reports: scenario, controller and the fields not at their default."""
        parts = [self.scenario, self.controller]
        if self.backend:
            parts.append(self.backend)
        if self.settings != "default":
            parts.append(self.settings)
        if self.horizon is not None:
            parts.append(f"N={self.horizon}")
        if self.duration is not None:
            parts.append(f"T={self.duration:g}s")
        if self.n_steps is not None:
            parts.append(f"steps={self.n_steps}")
        if self.seed:
            parts.append(f"seed={self.seed}")
        if self.repeat:
            parts.append(f"rep={self.repeat}")
        return " ".join(parts)
