"""`jaxslider validate FILE`: check a gains file strictly and print what it holds."""
from __future__ import annotations

from ..gainsfile import SCHEMA, read_gains_file
from ..gains import Gains


def register(sub):
    p = sub.add_parser("validate", help=f"check a gains file ({SCHEMA}) and print a summary")
    p.add_argument("file", metavar="FILE")
    p.set_defaults(func=run)


def _onoff(b: bool) -> str:
    return "on" if b else "off"


def run(args) -> int:
    gf = read_gains_file(args.file)
    g, c, r, pv = gf.gains, gf.controller, gf.reference, gf.provenance
    print(f"{args.file}: valid {SCHEMA}")
    print("  gains:      " + ", ".join(f"{n} {float(getattr(g, n)):g}" for n in Gains._fields))
    print(f"  controller: dt {c.dt:g} s ({1 / c.dt:g} Hz), surface {c.surface}, differentiator {c.differentiator}, "
          f"compensation {_onoff(c.compensation)}, force_to_voltage {c.force_to_voltage}, ideal_init {c.ideal_init}, "
          f"ideal_model {c.ideal_model}, observer {c.observer}")
    print(f"  nominal:    m {c.m:g} kg, c {c.c:g} N s/m, k {c.k:g} N/m; R {c.R:g} ohm, L {c.L:g} H, "
          f"a_hat {c.a_hat:g}, b_hat {c.b_hat:g}, k_hat {c.k_hat:g}")
    extent = f"extent {c.grid_extent:g}" if c.centres == "grid" else f"seed {c.centre_seed}"
    print(f"  kernel:     {c.n_centres} centres ({c.centres}, {extent}), eps_norm {c.eps_norm:g}; "
          f"adapt sigma {_onoff(c.shape.adapt_sigma)}, adapt gamma {_onoff(c.shape.adapt_gamma)} ({c.shape.statistic} kurtosis)")
    if r.kind == "scurve":
        ref = f"scurve: distance {r.distance:g} m over {r.move_time:g} s from t = {r.start:g} s, offset {r.offset:g} m"
    else:
        ref = f"{r.kind}: amplitude {r.amplitude:g} m, {r.freq:g} Hz, offset {r.offset:g} m"
    print(f"  reference:  {ref}")
    losses = pv["tuning_losses"]
    tuned = f"{len(losses)} tuning losses (last {losses[-1]:g})" if losses else "not tuned"
    print(f"  provenance: jaxslider {pv['jaxslider_version']}, preset {pv['preset'] or '-'}, "
          f"seed {'-' if pv['seed'] is None else pv['seed']}, created {pv['created']}, {tuned}")
    return 0
