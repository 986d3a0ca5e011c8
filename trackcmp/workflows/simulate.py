"""``trackcmp simulate``'s choices made into configs: a scenario's config from the command's options
(each problem named by its option), and the set of varied worlds ``simulate worlds`` writes."""

from __future__ import annotations

from ..errors import UserError
from ..optionnames import OPTIONS

def explain(e: Exception, options: dict[str, str] | None = None) -> str:
    """A one-line reason from a pydantic ValidationError (each field named by its option in
    ``options``, :data:`trackcmp.optionnames.OPTIONS`) or any ValueError."""
    errors = getattr(e, "errors", None)
    if callable(errors):
        parts = []
        for err in errors():
            loc = [str(p) for p in err.get("loc", ())]
            name = (options or {}).get(loc[-1], loc[-1]) if loc else ""
            parts.append(f"{name}: {err.get('msg')}" if name else str(err.get("msg")))
        return "; ".join(parts)
    return str(e)


def scenario_config(config_cls, fields: dict, noise_free: bool, range_noise: float | None, dropout: float | None):
    """``config_cls`` (IntersectionConfig, DrivingConfig) of the ``fields`` given (None: its default) and
    the noise asked for; UserError naming the option of a bad value."""
    from ..simulate import NoiseConfig

    default = config_cls.model_fields["noise"].default
    if noise_free and ((range_noise or 0) > 0 or (dropout or 0) > 0):
        raise UserError("--noise-free cannot be combined with a positive --range-noise or --dropout")
    try:
        noise = NoiseConfig.noise_free() if noise_free else NoiseConfig(
            range_noise_m=default.range_noise_m if range_noise is None else range_noise,
            dropout=default.dropout if dropout is None else dropout,
        )
        return config_cls(**{k: v for k, v in fields.items() if v is not None}, noise=noise)
    except ValueError as e:
        options = OPTIONS[f"simulate {config_cls.model_fields['scenario'].default}"]
        raise UserError(f"bad option: {explain(e, options)}") from None


def world_set(split: str, kind: str, count: int | None, first: int, frames: int, ranges_spec: str | None):
    """(the ranges drawn from or None, the world indices) of a ``simulate worlds`` set; UserError for a bad choice."""
    from ..simulate.world_sequences import pooled_world_indices
    from ..simulate.world_spec import world_ranges_from_spec

    if split not in ("train", "val", "test"):
        raise UserError(f"--split must be train, val or test; got {split!r}")
    if kind not in ("static", "driving"):
        raise UserError(f"--kind must be static or driving; got {kind!r}")
    if frames < 1 or first < 0 or (count is not None and count < 1):
        raise UserError(f"need --frames >= 1, --first >= 0 and --worlds >= 1; got {frames}, {first}, {count}")
    if ranges_spec is not None and kind != "static":
        raise UserError("--ranges shape the static worlds only; the drives take none")
    try:
        ranges = world_ranges_from_spec(ranges_spec) if ranges_spec is not None else None
        return ranges, pooled_world_indices(split, kind, count, first, ranges=ranges)
    except ValueError as e:
        raise UserError(str(e)) from None


def simulate_scenario(config, out, *, raw: bool, overwrite: bool, progress: bool) -> str:
    """Simulate ``config`` into the sequence ``out`` (only a sequence is replaced, and only with
    ``overwrite``: checked before simulating); the line that says so.  UserError where it cannot."""
    from ..outputs import SEQUENCE, check_output
    from ..simulate import simulate

    check_output(out, SEQUENCE, overwrite=overwrite)  # before simulating: only a sequence is replaced
    try:
        path = simulate(config, out, raw=raw, overwrite=overwrite, progress=progress)
    except (OSError, ValueError) as e:
        raise UserError(str(e)) from None
    return f"{config.frames} frames of {config.scenario} (seed {config.seed}) -> {path}"


def write_world_set(out, split: str, kind: str, indices, frames: int, ranges, *, overwrite: bool, progress: bool) -> str:
    """Write the worlds (or drives) one after another into the sequence ``out``; the line that says so.
    UserError where it cannot."""
    from ..outputs import SEQUENCE, check_output
    from ..simulate.world_sequences import write_driving_worlds_sequence, write_worlds_sequence

    check_output(out, SEQUENCE, overwrite=overwrite)
    extra = {"ranges": ranges} if ranges is not None else {}
    write = write_worlds_sequence if kind == "static" else write_driving_worlds_sequence
    try:
        path = write(out, split, indices, frames, overwrite=overwrite, progress=progress, **extra)
    except (OSError, ValueError) as e:
        raise UserError(str(e)) from None
    window = 20 if kind == "static" else 10
    note = "" if frames % window == 0 else f" (note: {frames} frames is not a multiple of {window}: default windows will span two worlds)"
    return f"{len(indices)} {split} {'worlds' if kind == 'static' else 'drives'} {indices} x {frames} frames -> {path}{note}"


def export_drive_detections(sequence, out, noise, *, overwrite: bool = False) -> str:
    """``trackcmp simulate detections``: a drive's KITTI-format detections, labels, calibration and poses written
    to ``out`` with ``noise`` (:class:`trackcmp.simulate.detections.DetectorNoise`); what was written, in words."""
    from ..simulate.detections import export_detections

    s = export_detections(sequence, out, noise, overwrite=overwrite)
    return (f"{s['frames']} frames: {s['labels']} labelled boxes of {s['labelled_objects']} objects, {s['true_detections']} "
            f"detections, {s['false_positives']} false positives, {s['missed']} missed -> {out}")
