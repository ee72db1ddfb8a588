"""`jaxslider robustness`: Monte Carlo study of several controllers on the same plant realizations."""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import sys
import time

from .common import add_setup_args, check_distinct_outputs, check_output, default_spec_for, setup_from_args, setup_label

CONFIGURATIONS = {
    "paper": "Table 1 gains, the preset's controller",
    "tuned": "gains and controller of the --gains file",
    "nocomp": "paper without compensation (K* Delta_hat off)",
    "gaussian": "paper with a Gaussian kernel: gamma0 = 2, no shape adaptation",
    "adaptive": "paper with the generalized Gaussian kernel: sigma and gamma adapted (Section 5.3)",
    "dob": "paper with a disturbance observer for Delta_hat instead of KLMS (omega_dob of the gains)",
    "eso": "paper with an extended state observer for Delta_hat instead of KLMS (omega_eso of the gains)",
    "pid": "PID with acceleration feedforward (baseline.py), tuned like the SMC (PID_TUNED_GAINS or --pid-gains)",
    "pid_rule": "the same PID with PID_DEFAULT_GAINS (poles at the SMC's error-dynamics poles)",
}
DEFAULT_COMPARE = "paper,nocomp,gaussian,adaptive,pid,pid_rule"


class _Error(ValueError):
    pass


MAX_REALIZATIONS = 2**20  # the per-realization draws and metrics of 1M realizations: a few hundred MB


def _int_option(name: str, raw, low: int, high: int | None = None) -> int:
    try:
        v = int(raw)
    except (TypeError, ValueError):
        shown = raw if len(str(raw)) <= 40 else f"{str(raw)[:37]}..."
        raise _Error(f"{name} '{shown}' is not an integer") from None
    if v < low or (high is not None and v > high):
        shown = v if len(str(v)) <= 40 else f"{str(v)[:12]}... ({len(str(v))} digits)"
        raise _Error(f"{name} = {shown} must be >= {low}" + (f" and <= {high}" if high is not None else ""))
    return v


def _cpu_devices(n) -> None:
    """Have XLA:CPU make n devices (one thread each) if JAX has not started yet and XLA_FLAGS does not
    set their number already (`jax_num_cpu_devices`; no effect on GPU devices). Results do not
    depend on the number of devices (robustness.py)."""
    if not n or n < 2 or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    import jax
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:  # JAX has started (an in-process caller): use the devices it has
        pass


def register(sub):
    p = sub.add_parser("robustness", help="Monte Carlo robustness study over plant uncertainty",
                       description=__doc__.splitlines()[0])
    add_setup_args(p, default_preset="realistic")
    p.add_argument("--spec", metavar="FILE", help="uncertainty spec (JSON, or TOML if .toml); default: the preset's")
    p.add_argument("--sampling", choices=("random", "lhs", "sobol"), help="sampling method (default: the spec's, random)")
    p.add_argument("--realizations", default="256", metavar="N",
                   help="plant realizations (default %(default)s)")
    p.add_argument("--devices", default="auto", metavar="N",
                   help="devices to shard realizations over; on CPU each is one core's thread "
                        "(default %(default)s: every device, one per core on a CPU-only machine)")
    p.add_argument("--chunk", default="32", metavar="N",
                   help="realizations per device per compiled call, >= 2 (default %(default)s)")
    p.add_argument("--compare", default=None, metavar="LIST",
                   help=f"configurations, comma separated, from {', '.join(CONFIGURATIONS)} "
                        f"(default {DEFAULT_COMPARE}, with tuned first when --gains is given)")
    p.add_argument("--pid-gains", metavar="FILE", help='PID gains JSON {"kp":..,"ki":..,"kd":..} for pid (default: PID_TUNED_GAINS)')
    p.add_argument("--bound", default="1e-3", metavar="M",
                   help="|y - r| above this counts as diverged [m] (default %(default)s)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="report (JSON)")
    p.add_argument("--plot", metavar="FILE.png", help="CDF, error envelope and sensitivity figure")
    p.add_argument("--samples", metavar="FILE.npz", help="also save per-realization parameters and metrics")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="multi-host: jax.distributed coordinator address")
    p.add_argument("--num-processes", metavar="N", help="multi-host: process count")
    p.add_argument("--process-id", metavar="I", help="multi-host: this process's index")
    p.set_defaults(func=run)


def _configurations(args, preset, names):
    from ..baseline import PID_DEFAULT_GAINS, PID_TUNED_GAINS, read_pid_gains, validate_pid_gains
    from ..gains import replace_gain
    from ..robustness import Configuration
    gains, plant, cfg = preset
    ctrl = cfg.controller
    shape = ctrl.shape
    out = []
    for name in names:
        if name == "paper":
            out.append(Configuration(name, CONFIGURATIONS[name], gains, cfg))
        elif name == "tuned":
            from ..gainsfile import read_gains_file
            gf = read_gains_file(args.gains)
            try:
                tuned_cfg = dataclasses.replace(cfg, controller=gf.controller)
            except ValueError as exc:  # e.g. the file's dt makes too many periods of this run
                raise _Error(f"{args.gains}: {exc}") from None
            out.append(Configuration(name, f"{CONFIGURATIONS[name]} ({args.gains})", gf.gains, tuned_cfg))
        elif name == "nocomp":
            out.append(Configuration(name, CONFIGURATIONS[name], gains,
                                     dataclasses.replace(cfg, controller=dataclasses.replace(ctrl, compensation=False))))
        elif name == "gaussian":
            c = dataclasses.replace(ctrl, shape=shape._replace(adapt_sigma=False, adapt_gamma=False))
            out.append(Configuration(name, CONFIGURATIONS[name], replace_gain(gains, "gamma0", 2.0),
                                     dataclasses.replace(cfg, controller=c)))
        elif name == "adaptive":
            c = dataclasses.replace(ctrl, shape=shape._replace(adapt_sigma=True, adapt_gamma=True))
            out.append(Configuration(name, CONFIGURATIONS[name], gains, dataclasses.replace(cfg, controller=c)))
        elif name in ("dob", "eso"):
            out.append(Configuration(name, CONFIGURATIONS[name], gains,
                                     dataclasses.replace(cfg, controller=dataclasses.replace(ctrl, observer=name))))
        elif name == "pid":
            pg = read_pid_gains(args.pid_gains) if args.pid_gains else validate_pid_gains(PID_TUNED_GAINS)
            label = CONFIGURATIONS[name] + (f" ({args.pid_gains})" if args.pid_gains else "")
            out.append(Configuration(name, label, pg, dataclasses.replace(cfg, law="pid")))
        elif name == "pid_rule":
            out.append(Configuration(name, CONFIGURATIONS[name], validate_pid_gains(PID_DEFAULT_GAINS),
                                     dataclasses.replace(cfg, law="pid")))
    return out


def _reference_note(path, run_ref) -> str | None:
    """A line saying that the gains file `path` was written for another reference than the study's
    `run_ref` (every configuration runs the study's, so that all do the same task); None if the same."""
    from ..gainsfile import read_gains_file
    ref = read_gains_file(path).reference
    if ref == run_ref:
        return None
    diff = ", ".join(f"{k} {getattr(ref, k)!r} (study: {getattr(run_ref, k)!r})"
                     for k in ref.__dataclass_fields__ if getattr(ref, k) != getattr(run_ref, k))
    return (f"note: {path} was written for another reference ({diff}); the study runs every configuration, "
            f"tuned included, on its own reference (change it with --set reference.NAME=VALUE)")


def _parse_compare(args) -> list[str]:
    raw = args.compare if args.compare is not None else (("tuned," if args.gains else "") + DEFAULT_COMPARE)
    names = [x.strip() for x in raw.split(",") if x.strip()]
    if not names:
        raise _Error("--compare: empty list")
    for n in names:
        if n not in CONFIGURATIONS:
            raise _Error(f"--compare: unknown configuration '{n}' (allowed: {', '.join(CONFIGURATIONS)})")
    if len(set(names)) != len(names):
        raise _Error(f"--compare: '{next(n for n in names if names.count(n) > 1)}' is listed twice")
    if "tuned" in names and not args.gains:
        raise _Error("--compare tuned needs --gains FILE")
    return names


def _finite_or_none(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj


def check_args(args) -> None:
    """Check and normalise the numeric options in place (what the Python function and the verb share)."""
    args.realizations = _int_option("--realizations", args.realizations, 1, MAX_REALIZATIONS)
    if args.devices != "auto":
        try:
            args.devices = _int_option("--devices", args.devices, 1)
        except _Error:
            raise _Error(f"--devices = {str(args.devices)[:40]!r} must be 'auto' or an integer >= 1") from None
    args.chunk = _int_option("--chunk", args.chunk, 2)
    try:
        args.bound = float(args.bound)
    except ValueError:
        raise _Error(f"--bound '{args.bound}' is not a number") from None
    if not (math.isfinite(args.bound) and args.bound > 0):
        raise _Error(f"--bound = {args.bound} must be finite and > 0 [m]")


class StudyResult:
    """A robustness study: `report` (the JSON dict), `raw` (per-realization parameters and metrics),
    `text` (the table the verb prints), `plot(path)` and `save(out, plot=None, samples=None)`."""

    def __init__(self, report: dict, raw: dict, title: str, seconds: float):
        self.report, self.raw, self.title, self.seconds = report, raw, title, seconds

    @property
    def text(self) -> str:
        return _table(self.report)

    def plot(self, path=None):
        """The CDF, error envelope and sensitivity figure (robustness_plots.figure): written as PNG
        to path, or returned as a matplotlib Figure."""
        from ..robustness_plots import figure
        plotted, note = _plottable(self.report)
        if plotted["configurations"]:
            return figure(plotted, path, title=self.title)
        return _note_figure(path, self.title, note)

    def save(self, out: str, plot: str | None = None, samples: str | None = None) -> list:
        """Write the report (JSON) and, if asked, the figure and the per-realization samples (npz):
        all or nothing (atomic_write_many). Returns the paths written."""
        from ..atomic import atomic_write_many
        text = json.dumps(self.report, indent=1, allow_nan=False)
        writes = [(out, lambda f: f.write(text + "\n"), False)]
        if samples:
            import numpy as np
            arrays = {f"param_{k}": np.asarray(v) for k, v in self.raw["plants"].items()}
            for cname, m in self.raw["metrics"].items():
                arrays.update({f"{cname}_{k}": np.asarray(v) for k, v in m.items()})
            writes.append((samples, lambda f: np.savez(f, **arrays), True))
        if plot:
            writes.append((plot, lambda f: self.plot(f), True))
        atomic_write_many(writes)
        return [w[0] for w in writes]


def study(args, say=None) -> StudyResult | None:
    """Run the study the (checked) arguments describe; None on a multi-host process other than 0."""
    import jax

    from ..robustness import StudyConfig, run_study, study_keys
    from ..uncertainty import load_spec, sample_values

    names = _parse_compare(args)
    base_args = copy.copy(args)
    base_args.gains = None  # 'paper' keeps the preset's gains; 'tuned' reads the file itself
    preset = setup_from_args(base_args)
    spec = load_spec(args.spec) if args.spec else default_spec_for(args)
    if args.devices == "auto":
        args.devices = len(jax.devices())
    if args.devices > len(jax.devices()):
        hint = ("; on CPU start with XLA_FLAGS=--xla_force_host_platform_device_count=N"
                if jax.devices()[0].platform == "cpu" else "")
        raise _Error(f"--devices {args.devices}: only {len(jax.devices())} device(s) visible{hint}")
    if jax.process_count() > 1 and args.devices != len(jax.devices()):
        raise _Error(f"--devices {args.devices}: a multi-host run must use every device ({len(jax.devices())} "
                     f"over {jax.process_count()} processes)")
    configs = _configurations(args, preset, names)
    from ..loop import check_run_size
    in_flight = max(2, min(args.chunk, -(-args.realizations // args.devices))) * args.devices
    for c in configs:  # one compiled call holds chunk x devices rollouts of one configuration
        check_run_size(c.config, in_flight, f"configuration {c.name}", fewer="a smaller --chunk")
    try:
        sampled = sample_values(spec, preset.plant, study_keys(args.seed)[0], args.realizations, args.sampling)
    except ValueError as exc:  # SpecError: the spec's draws do not fit this plant; name the file
        raise _Error(f"{args.spec}: {exc}" if args.spec else str(exc)) from None
    main = jax.process_index() == 0
    say = say if main else None
    cfg = preset.config
    if say:
        say(f"robustness: {setup_label(args)}, {args.realizations} realizations x {len(configs)} configurations, "
            f"{cfg.duration:g} s at {cfg.controller.dt:g} s, {args.devices} device(s), chunk {args.chunk}")
        note = _reference_note(args.gains, cfg.reference) if args.gains else None
        if note:
            say(note)
    t0 = time.perf_counter()
    report, raw = run_study(configs, preset.plant, spec, args.realizations, args.seed,
                            study=StudyConfig(error_bound=args.bound), chunk=args.chunk, n_devices=args.devices,
                            method=args.sampling, progress=main and not args.no_progress, log=say, sampled=sampled)
    report = {"preset": None if args.stage else args.preset, "stage_file": args.stage,
              "overrides": list(args.overrides), "gains_file": args.gains, "spec_file": args.spec, **report}
    if not main:
        return None
    return StudyResult(_finite_or_none(report), raw, f"jaxslider robustness --{setup_label(args)}",
                       time.perf_counter() - t0)


def run(args) -> int:
    # every output checked before the run: a bad one leaves nothing written
    outputs = (("--out", args.out, ".json"), ("--plot", args.plot, ".png"), ("--samples", args.samples, ".npz"))
    for option, path, ext in outputs:
        check_output(option, path, ext)
    check_distinct_outputs(*((o, p) for o, p, _ in outputs))
    check_args(args)
    if args.num_processes is not None:
        args.num_processes = _int_option("--num-processes", args.num_processes, 1)
    if args.process_id is not None:
        args.process_id = _int_option("--process-id", args.process_id, 0)
    multi = (args.coordinator, args.num_processes, args.process_id)
    if any(v is not None for v in multi) and not all(v is not None for v in multi):
        raise _Error("multi-host needs all of --coordinator, --num-processes and --process-id")
    from ..robustness import cpu_cores
    _cpu_devices(cpu_cores() if args.devices == "auto" else args.devices)
    if args.coordinator:
        import jax
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
    res = study(args, say=lambda s: print(s, file=sys.stderr))
    if res is None:
        return 0
    written = res.save(args.out, plot=args.plot, samples=args.samples)
    print(res.text)
    print(f"wrote {args.out} ({res.seconds:.1f} s)")
    for path in written[1:]:
        print(f"wrote {path}")
    note = _plottable(res.report)[1]
    if args.plot and note:
        print(note, file=sys.stderr)
    return 0


def robustness(preset: str = "realistic", *, stage: str | None = None, gains: str | None = None, spec: str | None = None,
               overrides=(), log=print, **options) -> StudyResult:
    """`jaxslider robustness` in one call, with its defaults: keyword `options` are the verb's options
    by their Python names (realizations=256, compare='paper,tuned', seed=0, sampling, devices,
    chunk, pid_gains, bound, duration, dt, y0, magnetics, no_progress). Returns a `StudyResult`
    (`report`, `text`, `plot(path)`, `save(out, plot=..., samples=...)`). Raises ValueError naming
    the first bad option."""
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["robustness", "--out", "unused.json"])
    args.preset, args.stage, args.gains, args.spec, args.overrides = preset, stage, gains, spec, list(overrides)
    for k, v in options.items():
        if k in ("out", "plot", "samples", "func", "coordinator", "num_processes", "process_id") or not hasattr(args, k):
            raise ValueError(f"robustness: unknown option '{k}'")
        setattr(args, k, v)
    check_args(args)
    from ..robustness import cpu_cores
    _cpu_devices(cpu_cores() if args.devices == "auto" else args.devices)
    return study(args, say=log)


def _plottable(report):
    """(report for the figure, note): configurations whose every realization diverged have no
    finite data to draw (matplotlib would warn on the empty panels); they are left out, and said so."""
    confs = report["configurations"]
    empty = [n for n, c in confs.items() if "same_as" not in c and not c.get("rms_cdf", {}).get("rms")]
    if not empty:
        return report, ""
    kept = {n: c for n, c in confs.items() if n not in empty and c.get("same_as") not in empty}
    note = f"note: not in the figure, every realization diverged: {', '.join(empty)}"
    return {**report, "configurations": kept}, note


def _note_figure(f, title: str, note: str):
    """The figure when no configuration has a realization left to draw: the note, as text (PNG to f,
    or the Figure if f is None)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(8, 2.5))
    fig.suptitle(title)
    fig.text(0.5, 0.45, note.removeprefix("note: ").capitalize() + "\n(nothing to draw; see the report)",
             ha="center", va="center")
    if f is None:
        return fig
    fig.savefig(f, format="png", dpi=100)
    return None


def _fmt(v, scale=1.0):
    return "-" if v is None else f"{v * scale:.3g}"


def _table(report) -> str:
    w = max([14, *(len(n) + 1 for n in report["configurations"])])
    lines = [f"{'configuration':<{w}}{'RMS mean':>10}{'p50':>9}{'p95':>9}{'p99':>9}{'worst':>9}"
             f"{'max|e| p99':>11}{'max|u| p99':>11}{'sat':>7}{'div':>7}   (nm, V, fractions)"]
    for name, c in report["configurations"].items():
        r, e, u = c["tracking_rms"], c["max_abs_error"], c["max_abs_voltage"]
        lines.append(f"{name:<{w}}{_fmt(r['mean'], 1e9):>10}{_fmt(r['p50'], 1e9):>9}{_fmt(r['p95'], 1e9):>9}"
                     f"{_fmt(r['p99'], 1e9):>9}{_fmt(r['max'], 1e9):>9}{_fmt(e['p99'], 1e9):>11}{_fmt(u['p99']):>11}"
                     f"{c['saturated_fraction']:>7.3f}{c['diverged_fraction']:>7.3f}")
    return "\n".join(lines)
