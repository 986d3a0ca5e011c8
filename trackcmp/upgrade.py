"""Bring a sequence written by an older trackcmp up to the current format version.

* A **simulated** sequence (provenance ``source: trackcmp.simulate``) is regenerated from the
  scenario config stored in its provenance, with the same seed (the simulator is deterministic), so
  it gains the visible-surface truth and the static map of format version 2; raw scans and clouds
  are kept if it had them.  It is written atomically in place.
* A sequence **without ground truth** (real recordings) has nothing to gain: only its ``meta.json``
  is rewritten with the new version number.
* Anything else (truth from another tool) cannot be upgraded here: regenerate it with its tool.
"""

from __future__ import annotations

import json
from pathlib import Path

from . import atomic
from .atomic import json_default
from .sequence import FORMAT_VERSION, Sequence


def upgrade_sequence(path, *, progress: bool = False) -> str:
    """Upgrade the sequence at ``path`` in place; returns what was done, in words."""
    seq = Sequence(path)
    if not seq.outdated:
        return f"{seq.path}: already format version {seq.version}"
    prov = seq.provenance if isinstance(seq.provenance, dict) else {}
    if prov.get("source") == "trackcmp.simulate" and isinstance(prov.get("config"), dict):
        from .simulate import DrivingConfig, IntersectionConfig, simulate

        kinds = {"intersection": IntersectionConfig, "driving": DrivingConfig}
        scenario = prov.get("scenario") or prov["config"].get("scenario")
        if scenario not in kinds:
            raise ValueError(f"{seq.path}: provenance names scenario {scenario!r}, which this trackcmp cannot regenerate")
        config = kinds[scenario].model_validate(prov["config"])
        raw = seq.scans is not None
        old = seq.version
        del seq
        simulate(config, path, raw=raw, overwrite=True, progress=progress)
        return f"{path}: regenerated ({scenario}, seed {config.seed}, {config.frames} frames) from version {old} to {FORMAT_VERSION}"
    if seq.has_truth or seq.has_objects:
        raise ValueError(f"{seq.path}: holds ground truth that was not made by trackcmp's simulator; "
                         "regenerate it with the tool that made it to add visible-surface truth")
    meta = dict(seq.meta, version=FORMAT_VERSION)
    atomic.write_text(Path(path) / "meta.json", json.dumps(meta, indent=2, default=json_default))
    return f"{seq.path}: no ground truth to add; format version {seq.version} -> {FORMAT_VERSION}"
