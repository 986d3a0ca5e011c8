"""Build trackers from names on the command line: ``NAME``, ``NAME=ARG`` or ``module:Class[=ARG]``.

Tracker families live in other packages and are found at run time, so that a missing family is
reported (``available_trackers`` says what is there and why something is not) instead of crashing:

* reference and classical baselines from :mod:`baselines`: every class there that meets the
  :class:`~trackcmp.tracker.Tracker` protocol and carries a string ``name`` class attribute is
  available under that name (e.g. ``kalman``, ``persistence``, ``static``);
* learned trackers from :mod:`deeptracking`: ``deeptracking=CHECKPOINT`` loads one checkpoint, and
  every checkpoint shipped in the package is available under its file stem;
* anything else importable: ``mypackage.module:MyTracker`` (called with no argument, or with ARG as
  its one argument).
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..geometry import GridGeometry
from ..tracker import Tracker


@dataclass
class TrackerEntry:
    """A tracker that can be built: its name, family, a factory, and what it is."""

    name: str
    family: str  # "learned", "classical", "reference", "custom"
    factory: Callable[..., Tracker]  # factory(geometry, arg=None, rate=frame_rate_hz)
    description: str = ""
    source: str = ""
    extra: dict = field(default_factory=dict)

    def info(self) -> dict:
        return {"family": self.family, "description": self.description, "source": self.source, **self.extra}


class TrackerUnavailable(LookupError):
    """The tracker asked for is not there (its package is missing or has no such tracker)."""


_REFERENCE_NAMES = {"persistence", "static"}


def _package_tracker_classes(package: str) -> dict[str, type]:
    """Classes in ``package``'s modules that look like Trackers and name themselves."""
    try:
        pkg = importlib.import_module(package)
    except ImportError:
        return {}
    found: dict[str, type] = {}
    modules = [pkg]
    for m in pkgutil.iter_modules(getattr(pkg, "__path__", []), package + "."):
        try:
            modules.append(importlib.import_module(m.name))
        except Exception:  # a module mid-edit or with a missing optional dependency: skip it
            continue
    for mod in modules:
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if not cls.__module__.startswith(package):
                continue
            name = getattr(cls, "name", None)
            if isinstance(name, str) and name and callable(getattr(cls, "reset", None)) and callable(getattr(cls, "step", None)):
                found.setdefault(name, cls)
    return found


def _baseline_factory(name: str, arg: str | None, frame_rate_hz: float | None):
    """Build a baseline through ``baselines.make_tracker`` with the frame period of the data.

    arg: optional path of a :class:`baselines.config.TrackerConfig` JSON file; a frame period it
    sets explicitly is kept, otherwise the sequence's is used (Q and R depend on it).
    """
    import baselines

    overrides = {}
    config = None
    if arg is not None:
        from baselines.config import TrackerConfig

        config = TrackerConfig.from_json(arg)
        if frame_rate_hz and "frame_period_s" not in config.model_fields_set:
            overrides["frame_period_s"] = 1.0 / frame_rate_hz
    elif frame_rate_hz:
        overrides["frame_period_s"] = 1.0 / frame_rate_hz
    return baselines.make_tracker(name, config, **overrides)


def baseline_entries() -> tuple[list[TrackerEntry], str | None]:
    """Trackers of the baselines package, and a note when there are none."""
    try:
        import baselines
    except ImportError:
        return [], "no classical or reference baselines: the baselines package is not installed"
    names = getattr(baselines, "TRACKER_NAMES", None)
    entries = []
    if names and callable(getattr(baselines, "make_tracker", None)):
        for name in names:
            family = "reference" if name in _REFERENCE_NAMES else "classical"
            try:  # describe it by its class's docstring (building one is cheap: no state until reset)
                tr = baselines.make_tracker(name)
                doc = (inspect.getdoc(type(tr)) or "").split("\n")[0]
                model = getattr(getattr(tr, "config", None), "motion_model", None)  # kalman and kalman-imm share a class
                doc += f" Motion model: {model}." if isinstance(model, str) else ""
                desc = f"{doc} ({type(tr).__module__}.{type(tr).__qualname__})"
            except Exception:
                desc = f"baselines.make_tracker({name!r})"
            entries.append(
                TrackerEntry(name, family, lambda g, arg=None, rate=None, n=name: _baseline_factory(n, arg, rate),
                             desc, f"baselines:{name}")
            )
    else:  # an older or partial baselines package: fall back to the classes that name themselves
        for name, cls in sorted(_package_tracker_classes("baselines").items()):
            family = "reference" if name in _REFERENCE_NAMES else "classical"
            doc = (inspect.getdoc(cls) or "").split("\n")[0]
            entries.append(TrackerEntry(name, family, lambda g, arg=None, rate=None, c=cls: c() if arg is None else c(arg), doc, f"{cls.__module__}.{cls.__qualname__}"))
    note = None if entries else "no classical or reference baselines found (the baselines package has no trackers yet)"
    return entries, note


def shipped_checkpoints() -> list[Path]:
    """Checkpoint files shipped inside the deeptracking package (``deeptracking/checkpoints/*.pt``)."""
    try:
        pkg = importlib.import_module("deeptracking")
    except ImportError:
        return []
    paths = []
    for root in getattr(pkg, "__path__", []):
        d = Path(root) / "checkpoints"
        if d.is_dir():
            paths.extend(sorted(d.glob("*.pt")))
    return paths


def _checkpoint_loader():
    """``deeptracking.filter.load_tracker`` (a checkpoint in, an online Tracker out), or None where the
    learned family cannot be imported (no torch, say)."""
    try:
        from deeptracking.filter import load_tracker
    except ImportError:
        return None
    return load_tracker


def learned_entries() -> tuple[list[TrackerEntry], str | None]:
    """Shipped learned checkpoints as trackers, and a note saying why there are none."""
    try:
        importlib.import_module("deeptracking")
    except ImportError:
        return [], "no learned trackers: the deeptracking package is not installed"
    loader = _checkpoint_loader()
    if loader is None:
        return [], "no learned trackers: deeptracking offers no checkpoint loader yet"
    ckpts = shipped_checkpoints()
    if not ckpts:
        return [], "no learned trackers: no trained checkpoint is shipped in deeptracking/checkpoints/"
    entries = [
        TrackerEntry(p.stem, "learned", lambda g, arg=None, rate=None, bf16="off", p=p: loader(p, bf16=bf16), _description(p), str(p))
        for p in ckpts
    ]
    return entries, None


def _description(p: Path) -> str:
    """What a shipped checkpoint is and how it was trained, from its own metadata (read once per file
    version: every named tracker spec lists the available trackers again)."""
    st = p.stat()
    return _described(str(p), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=64)
def _described(path: str, mtime_ns: int, size: int) -> str:
    from deeptracking.checkpoint import describe_checkpoint

    name = Path(path).name
    try:
        return f"{name}: {describe_checkpoint(path)}"
    except Exception as e:  # a damaged file is reported when it is built; the listing goes on
        return f"deeptracking checkpoint {name} (unreadable: {type(e).__name__})"


def available_trackers() -> tuple[list[TrackerEntry], list[str]]:
    """Every tracker that can be built now, learned first, and notes on families that are missing."""
    learned, n1 = learned_entries()
    base, n2 = baseline_entries()
    return learned + base, [n for n in (n1, n2) if n]


def parse_spec(spec: str) -> tuple[str, str | None]:
    """``NAME[=ARG]`` -> (NAME, ARG or None)."""
    spec = spec.strip()
    if not spec:
        raise ValueError("an empty tracker name was given")
    name, sep, arg = spec.partition("=")
    return name.strip(), (arg.strip() if sep else None)


def build_tracker(spec: str, geometry: GridGeometry, frame_rate_hz: float | None = None,
                  bf16: str = "off") -> tuple[str, Tracker, dict]:
    """Build one tracker from its command-line spec; returns (display name, tracker, info).

    frame_rate_hz: of the data it will run on (the Kalman baseline ties its noise to the period).
    bf16: a learned tracker's precision, auto / on / off (:func:`deeptracking.accel.resolve_precision`);
    its info records the one it runs in.
    """
    name, arg = parse_spec(spec)
    if ":" in name:  # module:Class
        module, _, attr = name.partition(":")
        try:
            obj = importlib.import_module(module)
        except ImportError as e:
            raise TrackerUnavailable(f"tracker {spec!r}: cannot import {module!r} ({e})") from None
        for part in attr.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                raise TrackerUnavailable(f"tracker {spec!r}: {module!r} has no {attr!r}")
        tr = obj() if arg is None else obj(arg)
        label = getattr(tr, "name", attr) if arg is None else f"{getattr(tr, 'name', attr)}={Path(arg).name}"
        return str(label), _require_tracker(tr, spec), {"family": "custom", "source": name, "argument": arg}
    if name == "deeptracking":
        if arg is None:
            raise ValueError("tracker 'deeptracking' needs a checkpoint: deeptracking=PATH.pt")
        loader = _checkpoint_loader()
        if loader is None:
            raise TrackerUnavailable("tracker 'deeptracking': the deeptracking package offers no checkpoint loader")
        p = Path(arg)
        if not p.exists():
            raise FileNotFoundError(f"tracker 'deeptracking': no checkpoint at {p}")
        tr = _require_tracker(loader(p, bf16=bf16), spec)
        return str(getattr(tr, "name", p.stem)), tr, {"family": "learned", "source": str(p), "precision": _precision(tr)}
    entries, notes = available_trackers()
    by_name = {e.name: e for e in entries}
    if name not in by_name:
        known = ", ".join(sorted(by_name)) or "none"
        extra = ("; " + "; ".join(notes)) if notes else ""
        raise TrackerUnavailable(f"unknown tracker {name!r}; available: {known}{extra}")
    e = by_name[name]
    learned = e.family == "learned"
    tr = e.factory(geometry, arg=arg, rate=frame_rate_hz, **({"bf16": bf16} if learned else {}))
    info = e.info() | ({"precision": _precision(tr)} if learned else {})
    if arg is not None:
        info["argument"] = arg
    return name if arg is None else f"{name}={Path(arg).stem}", _require_tracker(tr, spec), info


def _precision(tracker) -> str:
    return "bf16" if getattr(tracker, "bf16", False) else "float32"


def _require_tracker(tr, spec: str) -> Tracker:
    if not isinstance(tr, Tracker):
        raise TypeError(f"tracker {spec!r} built a {type(tr).__name__}, which lacks name/reset/step of the Tracker protocol")
    return tr
