"""Speed of the simulator on the machine it runs on (issue 7): `jaxslider bench [--json] [--quick]`.

Every figure comes from one run of this module, on this machine, now. Times are the median of
`repeat` timed calls after a warm-up call; compilation is timed separately (lower + compile).

    rollout_steps_per_s          one rollout of the `paper` preset (N = 100 centres, 10 kHz, 4 RK4
                                 substeps, float64), the whole `Trajectory` returned
    mc_realization_steps_per_s   jax.vmap over plant realizations (uncertainty.default_spec('paper')),
                                 per-realization metrics returned; realization-periods per second,
                                 the best of the batch sizes tried, on one device and split over
                                 one device per core (a child process; all rows are in `mc`)
    grad_over_forward            value_and_grad of the tuning loss over the forward loss
    grad_peak_rss_gib            peak RSS of a fresh process computing the gradient of a 1e5-period,
                                 16-realization run
    ad_over_fd_speedup           central differences over all gains / the AD gradient
        (these three: benchmarks/bench_grad.py, each part in a fresh subprocess; its times are
        the best of its repeats)
    scan_over_numpy_loop         rollout_steps_per_s / steps per second of the same closed loop as a
                                 Python loop: realtime.Controller driving the numpy plant below
    realtime_step_us             realtime.step_time: median time of one Controller.step
    float32_*                    the rollout with jax_enable_x64 off (a subprocess), and its error
                                 against float64: max |y32 - y64| and the change in RMS |y - r|

`--quick` shrinks horizons and batches (under a minute; for tests); the figures then measure the
harness, not the goals. The default run takes a few minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

# Goals of issue 7 on a 2-core CPU: (key, comparison, value).
GOALS = {
    "rollout_steps_per_s": (">=", 500_000.0),
    "mc_realization_steps_per_s": (">=", 2_000_000.0),
    "grad_over_forward": ("<=", 3.0),
    "grad_peak_rss_gib": ("<=", 2.0),
    "scan_over_numpy_loop": (">=", 100.0),
    "ad_over_fd_speedup": (">=", 10.0),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of one benchmark run."""

    rollout_duration: float = 2.0  # [s] the paper preset's whole run (20 000 periods)
    repeat: int = 15  # timed calls of the rollouts (median reported; one takes ~20 ms)
    mc_duration: float = 0.2  # [s] horizon of the Monte Carlo batches
    mc_batches: tuple = (256, 4096)
    mc_repeat: int = 3
    numpy_periods: int = 4000  # periods of the Python/numpy loop
    realtime_steps: int = 20000
    grad_duration: float = 10.0  # [s] 1e5 periods: the time and memory parts of bench_grad
    grad_realizations: int = 16
    grad_block: int = 100  # checkpoint block [periods] (bench_grad's and the tuner's default)
    grad_repeat: int = 3  # timed runs of each gradient part (best reported)
    fd_duration: float = 0.5  # [s] the tuning horizon
    fd_realizations: int = 8
    grad_subprocesses: bool = True  # False: bench_grad's 'time' part in this process only (see bench_gradient)


FULL = Settings()
QUICK = Settings(rollout_duration=0.2, repeat=3, mc_duration=0.01, mc_batches=(16,), mc_repeat=2,
                 numpy_periods=300, realtime_steps=2000, grad_duration=0.06, grad_realizations=2,
                 grad_block=30, grad_repeat=2, fd_duration=0.06, fd_realizations=2, grad_subprocesses=False)
# (the tuning loss needs a horizon past its 0.05 s settling window)


def _median_time(fn, repeat: int) -> float:
    """Median wall time [s] of `repeat` calls of fn() (after one warm-up call not counted)."""
    import jax
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _compile(fn, *args):
    """(compiled executable, compile seconds) of jax.jit(fn) for these arguments."""
    import jax
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def paper_setup(duration: float):
    """The `paper` preset (float64 leaves) with `duration`; checks it is the issue's configuration."""
    import jax.numpy as jnp

    from .presets import get_preset
    gains, plant, cfg = get_preset("paper")
    cfg = dataclasses.replace(cfg, duration=duration)
    cc = cfg.controller
    assert (cc.n_centres, cc.dt, cfg.n_substeps) == (100, 1e-4, 4), "the paper preset changed"
    gains, plant = (type(t)(*(jnp.asarray(a, jnp.float64) for a in t)) for t in (gains, plant))
    return gains, plant, cfg


# ---------------------------------------------------------------------------------------------
# JAX: one rollout, and vmapped realizations

def bench_rollout(s: Settings) -> dict:
    import jax

    from .loop import rollout
    gains, plant, cfg = paper_setup(s.rollout_duration)
    key = jax.random.PRNGKey(0)
    run, compile_s = _compile(lambda g, p, k: rollout(g, p, cfg, k), gains, plant, key)
    sec = _median_time(lambda: run(gains, plant, key), s.repeat)
    traj = run(gains, plant, key)
    return {"rollout_steps_per_s": cfg.n_periods / sec, "rollout_compile_s": compile_s,
            "rollout_periods": cfg.n_periods, "rollout_s": sec,
            "_y64": np.asarray(traj.y), "_r": np.asarray(traj.r)}


def mc_rows(duration: float, batches, repeat: int) -> list:
    """Monte Carlo throughput over every device of this process: jit(shard_map(vmap(rollout))), the
    batch split evenly over a 1-D mesh (robustness.py's layout), metrics reduced per realization."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import PartitionSpec as P

    from .robustness import make_mesh
    from .loop import rollout
    from .uncertainty import default_spec, sample_plants
    gains, plant, cfg = paper_setup(duration)
    n_dev = len(jax.devices())

    def metrics(g, plants, keys):
        traj = jax.vmap(lambda p, k: rollout(g, p, cfg, k))(plants, keys)
        e = traj.y - traj.r
        return jnp.sqrt(jnp.mean(e**2, axis=1)), jnp.max(jnp.abs(traj.u), axis=1)

    fn = metrics
    if n_dev > 1:  # check_vma=False: see robustness.make_chunk_fn
        fn = jax.shard_map(metrics, mesh=make_mesh(n_dev), in_specs=(P(), P("r"), P("r")),
                           out_specs=(P("r"), P("r")), check_vma=False)
    rows = []
    for batch in batches:
        batch -= batch % n_dev  # an equal share per device
        plants = sample_plants(plant, jax.random.PRNGKey(1), batch, default_spec("paper"))
        keys = jax.random.split(jax.random.PRNGKey(2), batch)
        run, compile_s = _compile(fn, gains, plants, keys)
        sec = _median_time(lambda: run(gains, plants, keys), repeat)
        rms, _ = run(gains, plants, keys)
        rows.append({"batch": batch, "devices": n_dev, "periods": cfg.n_periods,
                     "steps_per_s": batch * cfg.n_periods / sec, "compile_s": compile_s, "seconds": sec,
                     "finite_fraction": float(np.mean(np.isfinite(rms)))})
    return rows


def bench_mc(s: Settings) -> dict:
    """The batches on one device (this process), then on one CPU device per core (a child process,
    as `jaxslider robustness` runs by default: XLA:CPU runs one device's loop on one thread).
    Headline: the best row."""
    from .robustness import cpu_cores
    rows = mc_rows(s.mc_duration, s.mc_batches, s.mc_repeat)
    cores = cpu_cores()
    if cores > 1:
        cmd = [sys.executable, "-m", "jaxslider.bench", "--child-mc", str(cores), "--duration", str(s.mc_duration),
               "--repeat", str(s.mc_repeat), "--batches", ",".join(str(b) for b in s.mc_batches)]
        rows += _run_child(cmd, "Monte Carlo child")
    best = max(rows, key=lambda r: r["steps_per_s"])
    return {"mc_realization_steps_per_s": best["steps_per_s"], "mc_best_batch": best["batch"],
            "mc_best_devices": best["devices"], "mc": rows}


def _run_child(cmd, what: str):
    """The JSON value a `python -m jaxslider.bench --child-...` process prints last."""
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{what} failed: {res.stderr.strip().splitlines()[-1:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------
# The same closed loop as a plain Python loop: realtime.Controller + this numpy plant

class NumpyPlant:
    """plant.derivatives / rk4_period / measure of the voltage-driven plant in numpy, one period per
    call: the state is a (3,) array, as in plant.py. `scalar=True` runs the same arithmetic on Python
    floats with `math` instead (no arrays: the fastest plain-Python form, reported beside it)."""

    def __init__(self, p, n_substeps: int, scalar: bool = False):
        f = {name: float(getattr(p, name)) for name in p._fields}
        self.p = f
        self.n = n_substeps
        self.scalar = scalar
        self.sinh_kl = math.sinh(f["k_hat"] * f["l_y"])
        self.sinh_kl2 = math.sinh(0.5 * f["k_hat"] * f["l_y"])

    def derivatives(self, t, x, u):
        """dx/dt (Eq. 6-9 and the extra forces of plant.extra_force). x: (3,) (y [m], v [m/s], i [A])."""
        p = self.p
        m = math if self.scalar else np
        y, v, i = x
        a, b, k = p["a_hat"], p["b_hat"], p["k_hat"]
        phi = a - b * (m.cosh(k * y) - 1.0)  # Eq. 8
        w = p["w_scale"] * (-(b * b) * self.sinh_kl * m.sinh(2 * k * y)
                            + 4 * (a * b + b * b) * self.sinh_kl2 * m.sinh(k * y))  # Eq. 9
        extra = (p["ripple_amp"] * m.sin(2 * math.pi * y / p["ripple_pitch"] + p["ripple_phase"])
                 - p["coulomb"] * m.tanh(v / p["coulomb_v"]) - p["cable_k"] * y
                 + p["dist_const"] + p["dist_amp"] * m.sin(2 * math.pi * p["dist_freq"] * t))
        acc = (-p["c"] * v + phi * i - w + extra) / p["m"]  # Eq. 6
        di = (-p["R"] * i - phi * v + u) / p["L"]  # Eq. 7
        return (v, acc, di) if self.scalar else np.array([v, acc, di])

    def period(self, t0, x, u, dt):
        """RK4 over [t0, t0 + dt] with u held, n_substeps steps (plant.rk4_period)."""
        h = dt / self.n
        f = self.derivatives
        for j in range(self.n):
            t = t0 + j * h
            if self.scalar:
                k1 = f(t, x, u)
                k2 = f(t + 0.5 * h, tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k1)), u)
                k3 = f(t + 0.5 * h, tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k2)), u)
                k4 = f(t + h, tuple(xi + h * ki for xi, ki in zip(x, k3)), u)
                x = tuple(xi + (h / 6.0) * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))
            else:
                k1 = f(t, x, u)
                k2 = f(t + 0.5 * h, x + 0.5 * h * k1, u)
                k3 = f(t + 0.5 * h, x + 0.5 * h * k2, u)
                k4 = f(t + h, x + h * k3, u)
                x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def initial(self, y0):
        return (float(y0), 0.0, 0.0) if self.scalar else np.array([y0, 0.0, 0.0])

    def measure(self, y, noise):
        """plant.measure: y + noise_std * noise, quantised to `quantum` (0: none)."""
        y_n = float(y) + self.p["noise_std"] * noise
        q = self.p["quantum"]
        return round(y_n / q) * q if q > 0 else y_n


def numpy_closed_loop(ctrl, plant: NumpyPlant, cfg, n: int, noise) -> np.ndarray:
    """n periods of sensor -> realtime controller -> delay line -> driver clip -> RK4 plant
    (loop.make_step, period by period). Returns the true positions y (n,)."""
    dt = cfg.controller.dt
    delay = int(plant.p["delay"])
    u_max = plant.p["u_max"]
    pending = [0.0] * (cfg.max_delay + 1)
    x = plant.initial(float(cfg.reference(np.zeros(())).r) + cfg.y0)
    ctrl.reset()
    ys = np.empty(n)
    for k in range(n):
        ys[k] = x[0]
        u = ctrl.step(plant.measure(x[0], float(noise[k])))
        pending = [u] + pending[:-1]
        applied = min(max(pending[delay], -u_max), u_max)
        x = plant.period(k * dt, x, applied, dt)
    return ys


def bench_numpy_loop(s: Settings, rollout_steps_per_s: float, y64) -> dict:
    from . import realtime
    from .gainsfile import write_gains_file
    gains, plant, cfg = paper_setup(s.rollout_duration)
    assert not cfg.force_actuator and float(plant.noise_std) == 0.0  # no sensor noise draws needed
    n = min(s.numpy_periods, cfg.n_periods)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "paper.json")
        write_gains_file(path, gains, cfg.controller, cfg.reference, {"note": "jaxslider bench"})
        ctrl = realtime.Controller.from_json(path)
    noise = np.zeros(n)
    out = {"numpy_loop_periods": n}
    for scalar, name in ((False, "numpy_loop"), (True, "python_float_loop")):
        pl = NumpyPlant(plant, cfg.n_substeps, scalar=scalar)
        numpy_closed_loop(ctrl, pl, cfg, min(n, 200), noise)  # warm-up
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            ys = numpy_closed_loop(ctrl, pl, cfg, n, noise)
            times.append(time.perf_counter() - t0)
        out[f"{name}_steps_per_s"] = n / statistics.median(times)
        out[f"{name}_max_abs_dy_m"] = float(np.max(np.abs(ys - y64[:n])))  # same loop: rounding only
    out["scan_over_numpy_loop"] = rollout_steps_per_s / out["numpy_loop_steps_per_s"]
    out["scan_over_python_float_loop"] = rollout_steps_per_s / out["python_float_loop_steps_per_s"]
    st = realtime.step_time(ctrl, s.realtime_steps)
    out["realtime_step_us"] = st["median"] * 1e6
    out["realtime_step_p99_us"] = st["p99"] * 1e6
    return out


# ---------------------------------------------------------------------------------------------
# float32: the rollout with x64 disabled, in a child process

def float32_child(duration: float, repeat: int, out_path: str) -> dict:
    import warnings

    import jax
    warnings.filterwarnings("ignore", message="Explicitly requested dtype")
    import jaxslider  # noqa: F401  (turns x64 on)
    jax.config.update("jax_enable_x64", False)
    import jax.numpy as jnp

    from .presets import get_preset
    from .loop import rollout
    gains, plant, cfg = get_preset("paper")
    cfg = dataclasses.replace(cfg, duration=duration)
    gains, plant = (type(t)(*(jnp.asarray(a, jnp.float32) for a in t)) for t in (gains, plant))
    key = jax.random.PRNGKey(0)
    run, compile_s = _compile(lambda g, p, k: rollout(g, p, cfg, k), gains, plant, key)
    sec = _median_time(lambda: run(gains, plant, key), repeat)
    traj = run(gains, plant, key)
    assert traj.y.dtype == jnp.float32, traj.y.dtype
    np.save(out_path, np.asarray(traj.y))
    return {"float32_rollout_steps_per_s": cfg.n_periods / sec, "float32_compile_s": compile_s}


def bench_float32(s: Settings, y64, r) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "y32.npy")
        cmd = [sys.executable, "-m", "jaxslider.bench", "--child-float32", out, "--duration", str(s.rollout_duration),
               "--repeat", str(s.repeat)]
        fig = _run_child(cmd, "float32 child")
        y32 = np.load(out).astype(np.float64)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))
    fig["float32_max_abs_dy_m"] = float(np.max(np.abs(y32 - y64)))
    fig["float32_rms_error_m"] = rms(y32 - r)
    fig["float64_rms_error_m"] = rms(y64 - r)
    fig["float32_rms_error_diff_m"] = abs(fig["float32_rms_error_m"] - fig["float64_rms_error_m"])
    return fig


# ---------------------------------------------------------------------------------------------
# Gradient: benchmarks/bench_grad.py (the tuning engineer's measurement, reused)

def _bench_grad_module():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.path.join(root, "benchmarks", "bench_grad.py")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found (bench needs the source tree for the gradient figures)")
    spec = importlib.util.spec_from_file_location("_jaxslider_bench_grad", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bench_gradient(s: Settings) -> dict:
    """The three gradient figures. Full run: bench_grad's 'time', 'memory' and 'fd' parts, each in a
    fresh subprocess. Quick run: only its 'time' part, in this process (compiling a gradient is
    most of the cost, and the 'fd' part compiles the forward loss once per gain); there the peak RSS
    is this process's and the FD time is estimated as fd_evaluations forward losses."""
    bg = _bench_grad_module()
    args = argparse.Namespace(duration=s.grad_duration, realizations=s.grad_realizations, block=s.grad_block,
                              repeat=s.grad_repeat, what="grad", part="time")
    out = {}
    if not s.grad_subprocesses:
        import resource

        from .gains import Gains
        t = bg.child(args)
        evaluations = 2 * len(Gains._fields)
        out["grad_over_forward"] = t["grad_s"] / t["forward_s"]
        out["ad_over_fd_speedup"] = evaluations * t["forward_s"] / t["grad_s"]
        out["grad_peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        out["grad_time"] = t
        out["fd"] = {"fd_evaluations": evaluations, "estimated": True}
        out["grad_memory"] = {"periods": t["periods"], "realizations": t["realizations"], "in_process": True}
        return out

    def child(part, **extra):
        try:
            return bg.run_child(part, args, **extra)
        except SystemExit as exc:
            raise RuntimeError(f"bench_grad {part}: {exc}") from None

    t = child("time")
    out["grad_over_forward"] = t["grad_s"] / t["forward_s"]
    out["grad_time"] = t
    m = child("memory", what="grad")
    out["grad_peak_rss_gib"] = m["peak_rss_mib"] / 1024.0
    out["grad_memory"] = m
    fd = child("fd", duration=s.fd_duration, realizations=s.fd_realizations, block=s.grad_block)
    out["ad_over_fd_speedup"] = fd["fd_s"] / fd["grad_s"]
    out["fd"] = fd
    return out


# ---------------------------------------------------------------------------------------------

def machine() -> dict:
    import jax
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from .robustness import cpu_cores
    return {"cpu": model, "nproc": cpu_cores(), "jax": jax.__version__, "device": str(jax.devices()[0]),
            "python": platform.python_version(), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def run(quick: bool = False, progress=None) -> dict:
    """All figures of the issue as one dict (JSON-serialisable)."""
    s = QUICK if quick else FULL
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    phases = {}

    def phase(name, fn, *a):
        say(name)
        t = time.perf_counter()
        res.update(fn(*a))
        phases[name] = time.perf_counter() - t
    res = {"quick": quick, "settings": dataclasses.asdict(s), "machine": machine(),
           "load_average_start": list(os.getloadavg())}
    phase("rollout", bench_rollout, s)
    y64, r = res.pop("_y64"), res.pop("_r")
    phase("numpy loop", bench_numpy_loop, s, res["rollout_steps_per_s"], y64)
    phase("float32", bench_float32, s, y64, r)
    phase("Monte Carlo", bench_mc, s)
    phase("gradient (benchmarks/bench_grad.py)", bench_gradient, s)
    res["phase_s"] = phases
    res["load_average_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - t0
    res["goals"] = {k: {"goal": f"{op} {v:g}", "met": bool(res[k] >= v if op == ">=" else res[k] <= v)}
                    for k, (op, v) in GOALS.items()}
    return res


def _fmt(v) -> str:
    if isinstance(v, float):
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-2):
            return f"{v:.3g}"
        return f"{v:.3g}" if abs(v) >= 100 else f"{v:.3f}"
    return str(v)


def table(res: dict) -> str:
    """The figures as a plain-text table."""
    m = res["machine"]
    lines = [f"jaxslider bench{' --quick' if res['quick'] else ''}: {m['nproc']} x {m['cpu']}, {m['device']}, "
             f"jax {m['jax']}, XLA_FLAGS '{m['xla_flags']}'; load average {res['load_average_start'][0]:.2f} at start, "
             f"{res['load_average_end'][0]:.2f} at end; {res['wall_s']:.0f} s"]
    rows = [("rollout_steps_per_s", "periods/s, one paper rollout (N=100, 10 kHz, 4 RK4, f64)"),
            ("rollout_compile_s", "s, its compilation"),
            ("mc_realization_steps_per_s", f"realization-periods/s, best: batch {res['mc_best_batch']} "
                                           f"on {res['mc_best_devices']} device(s)")]
    rows += [(None, f"  batch {r['batch']}, {r['devices']} device(s): {_fmt(r['steps_per_s'])} realization-periods/s, "
                    f"compile {r['compile_s']:.1f} s") for r in res["mc"]]
    rows += [("grad_over_forward", "value_and_grad / forward loss time"),
             ("grad_peak_rss_gib", f"GiB, gradient of {res['grad_memory']['periods']} periods x "
                                   f"{res['grad_memory']['realizations']} realizations "
                                   f"({'this process' if res['grad_memory'].get('in_process') else 'fresh process'})"),
             ("ad_over_fd_speedup", f"central differences ({res['fd']['fd_evaluations']} losses"
                                    f"{', estimated from the forward time' if res['fd'].get('estimated') else ''}) / AD"),
             ("scan_over_numpy_loop", f"JAX scan / numpy loop ({_fmt(res['numpy_loop_steps_per_s'])} periods/s)"),
             ("scan_over_python_float_loop", f"JAX scan / the loop on Python floats "
                                             f"({_fmt(res['python_float_loop_steps_per_s'])} periods/s)"),
             ("realtime_step_us", "us, median realtime.Controller.step"),
             ("float32_rollout_steps_per_s", "periods/s, the rollout with x64 off"),
             ("float32_max_abs_dy_m", "m, max |y32 - y64|"),
             ("float32_rms_error_diff_m", f"m, |RMS(y32 - r) - RMS(y64 - r)| (RMS f64 "
                                          f"{_fmt(res['float64_rms_error_m'])} m)")]
    w = max(len(k) for k, _ in rows if k)
    lines.append(f"{'figure':<{w}}  {'value':>10}  {'goal':>12}  notes")
    for key, note in rows:
        if key is None:
            lines.append(f"{'':<{w}}  {'':>10}  {'':>12}  {note}")
            continue
        goal = res["goals"].get(key)
        g = f"{goal['goal']} {'ok' if goal['met'] else 'NO'}" if goal else ""
        lines.append(f"{key:<{w}}  {_fmt(res[key]):>10}  {g:>12}  {note}")
    return "\n".join(lines)


def _child_main(argv) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--child-float32")
    p.add_argument("--child-mc", type=int, metavar="DEVICES")
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--repeat", type=int, required=True)
    p.add_argument("--batches", default="")
    a = p.parse_args(argv)
    if a.child_mc:
        import jax
        jax.config.update("jax_num_cpu_devices", a.child_mc)  # before JAX starts (as `jaxslider robustness`)
        import jaxslider  # noqa: F401  (x64 on, XLA options set)
        print(json.dumps(mc_rows(a.duration, [int(b) for b in a.batches.split(",")], a.repeat)))
    else:
        print(json.dumps(float32_child(a.duration, a.repeat, a.child_float32)))
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
