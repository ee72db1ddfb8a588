"""A stage against a log: does the model do what the stage did? (`jaxslider compare`)

    res = compare(log, stage, gains=None)        # paths or objects
    res.report, res.text, res.plot(path), res.save(plot=..., report=...)

Two comparisons:

- **Replay** (the model alone): the logged command through the stage's plant, segment by segment
  from fitted initial states (`identify.replay`, as identification's hold-out): measured and
  simulated y, the residual, its spectrum against the white level of the stage's sensor noise, and
  the fit % (NRMSE). Structure the model lacks shows as residual above the noise, often at the
  frequencies it concerns (a resonance, the ripple's spatial frequency times the speed).
- **Closed loop** (model and controller), when the controller is known (`gains`, or a simulated log
  of a preset's Table 1 gains): the stage simulated with that controller over the log's duration,
  its command u and tracking error y_meas - r beside the logged ones. With sensor noise in both,
  they agree in level and shape, not sample by sample.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .identify import Replay, replay
from .logs import Log, file_sha256, read_log
from .stage import Stage, read_stage_file, stage_preset


class CompareResult(NamedTuple):
    log: Log
    stage: Stage
    replay: Replay
    closed_loop: object  # loop.Trajectory of the closed-loop simulation, or None
    report: dict
    text: str

    def plot(self, path=None):
        """Four panels: y measured and replayed; the residual; its spectrum against the noise level;
        u logged and simulated in closed loop (or the replayed input). Saved as PNG if path is given."""
        import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures
        rp, dt = self.replay, self.log.dt
        t = self.log.signals["t"][rp.index]
        fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
        a = ax[0, 0]
        a.plot(t.ravel(), rp.y_meas.ravel() * 1e3, lw=1.2, label="measured")
        a.plot(t.ravel(), rp.y_sim.ravel() * 1e3, lw=0.8, ls="--", label="replayed (model)")
        a.set(xlabel="t [s]", ylabel="y [mm]", title=f"(a) position: fit {self.report['replay']['fit_percent']:.4f} %")
        a.legend()
        a = ax[0, 1]
        for k in range(len(t)):
            a.plot(t[k], rp.residual[k] * 1e9, lw=0.5, color="C0")
        noise = self.report["replay"]["noise_level_m"]
        a.axhline(2 * noise * 1e9, color="k", ls=":", lw=0.8, label="±2σ sensor")
        a.axhline(-2 * noise * 1e9, color="k", ls=":", lw=0.8)
        a.set(xlabel="t [s]", ylabel="y_meas - y_sim [nm]",
              title=f"(b) residual: RMS {self.report['replay']['residual_rms_m'] * 1e9:.3g} nm")
        a.legend(loc="upper right")
        a = ax[1, 0]
        f, pxx = _psd(rp.residual, dt)
        a.loglog(f[1:], pxx[1:], lw=0.8, label="residual")
        a.axhline(2 * noise**2 * dt, color="k", ls=":", lw=0.8, label="white sensor noise")
        a.set(xlabel="f [Hz]", ylabel="PSD [m²/Hz]", title="(c) residual spectrum (Welch)")
        a.legend()
        a = ax[1, 1]
        ts = self.log.signals["t"]
        a.plot(ts, self.log.signals["u"], lw=0.8, label="logged u")
        if self.closed_loop is not None:
            a.plot(np.asarray(self.closed_loop.t), np.asarray(self.closed_loop.u), lw=0.8, ls="--",
                   label="closed-loop simulation")
        unit = self.log.meta["u_unit"]
        a.set(xlabel="t [s]", ylabel=f"u [{unit}]", title="(d) command")
        a.legend()
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, format="png", dpi=110)
            plt.close(fig)
        return fig

    def save(self, plot=None, report=None) -> None:
        """Write the figure (PNG) and the report (JSON), all or nothing."""
        import json
        from .atomic import atomic_write_many
        items = []
        if plot:
            items.append((plot, lambda f: self.plot(f), True))
        if report:
            text = json.dumps(self.report, indent=1, allow_nan=False) + "\n"
            items.append((report, lambda f: f.write(text), False))
        atomic_write_many(items)


def _psd(residual: np.ndarray, dt: float):
    """One-sided Welch PSD [m^2/Hz] averaged over segments (K, S)."""
    from scipy.signal import welch
    nper = min(256, residual.shape[1])
    f, p = welch(residual, fs=1.0 / dt, nperseg=nper, axis=1)
    return f, p.mean(axis=0)


def compare(log, stage, gains=None, segment: int = 500, n_substeps: int = 4) -> CompareResult:
    """Compare a stage with a log. log: `Log` or path; stage: `Stage` or path; gains: the gains file
    that ran (path), for the closed-loop comparison (else a simulated log of Table 1 gains uses them)."""
    import dataclasses
    if not isinstance(log, Log):
        log = read_log(log)
    if not isinstance(stage, Stage):
        stage = read_stage_file(stage)
    if (log.meta["u_unit"] == "N") != (stage.actuator == "force"):
        raise ValueError(f"the log's u is in {log.meta['u_unit']} but the stage's actuator is '{stage.actuator}'")
    rp = replay(log, stage, segment, 0, n_substeps)
    noise = math.sqrt(float(stage.plant.noise_std) ** 2 + float(stage.plant.quantum) ** 2 / 12)
    f, pxx = _psd(rp.residual, log.dt)
    white = 2 * noise**2 * log.dt
    excess = f[np.argmax(pxx[1:]) + 1] if len(f) > 1 else 0.0
    report = {"format": "jaxslider.compare-report/1", "periods": len(log), "dt_s": log.dt,
              "replay": {"segments": int(rp.index.shape[0]), "segment_periods": segment,
                         "periods": int(rp.index.size), "fit_percent": rp.fit_percent,
                         "worst_segment_fit_percent": rp.worst_segment_fit_percent,
                         "residual_rms_m": rp.residual_rms, "noise_level_m": noise,
                         "residual_over_noise": rp.residual_rms / noise if noise else math.inf,
                         "psd_peak_hz": float(excess), "psd_peak_over_white": float(pxx[1:].max() / white) if white else None},
              "closed_loop": None, "warnings": []}
    traj = None
    g_file = gains
    if g_file is not None or (log.meta["gains_sha256"] is None and log.meta["source"] == "simulate"):
        from .loop import simulate
        import jax
        # the controller that ran: the gains file's, or the one the simulated log records (Table 1 gains
        # with the logged stage's nominal model), never one rebuilt from the compared stage's estimates
        from .stage import parse_stage_dict
        ran = stage_preset(parse_stage_dict(log.meta["stage"])) if log.meta["stage"] else stage_preset(stage)
        cfg = dataclasses.replace(ran.config, force_actuator=stage.actuator == "force",
                                  max_delay=max(ran.config.max_delay, int(stage.plant.delay)))
        g = ran.gains
        if g_file is not None:
            from .gainsfile import read_gains_file
            gf = read_gains_file(g_file)
            sha = log.meta["gains_sha256"]
            if sha is not None and sha != file_sha256(g_file):
                report["warnings"].append(f"{g_file} is not the gains file the log records (SHA-256 differs)")
            g, cfg = gf.gains, dataclasses.replace(cfg, controller=gf.controller, reference=gf.reference)
        cfg = dataclasses.replace(cfg, duration=len(log) * log.dt)
        seed = log.meta["seed"] if log.meta["seed"] is not None else 0
        traj = simulate(g, stage.plant, cfg, jax.random.PRNGKey(seed))
        n = min(len(log), int(traj.t.shape[0]))
        r_gap = float(np.max(np.abs(np.asarray(traj.r)[:n] - log.signals["r"][:n])))
        if r_gap > 1e-12:
            report["warnings"].append(f"the simulated reference differs from the logged one by up to {r_gap:.3g} m")
        e_log = log.signals["y_meas"][:n] - log.signals["r"][:n]
        e_sim = np.asarray(traj.y_meas)[:n] - np.asarray(traj.r)[:n]
        u_log, u_sim = log.signals["u"][:n], np.asarray(traj.u)[:n]
        report["closed_loop"] = {"gains": str(g_file) if g_file else "Table 1 (the log is a simulation of them)",
                                 "error_rms_logged_m": float(np.sqrt(np.mean(e_log**2))),
                                 "error_rms_simulated_m": float(np.sqrt(np.mean(e_sim**2))),
                                 "u_rms_logged": float(np.sqrt(np.mean(u_log**2))),
                                 "u_rms_simulated": float(np.sqrt(np.mean(u_sim**2))),
                                 "u_fit_percent": float(100 * (1 - np.linalg.norm(u_log - u_sim)
                                                               / np.linalg.norm(u_log - u_log.mean())))}
    res = CompareResult(log, stage, rp, traj, report, "")
    return res._replace(text=format_report(res))


def format_report(res: CompareResult) -> str:
    r = res.report["replay"]
    lines = [f"replay of {r['periods']} periods in {r['segments']} segments of {r['segment_periods']}: fit "
             f"{r['fit_percent']:.4f} % (worst segment {r['worst_segment_fit_percent']:.4f} %), residual RMS "
             f"{r['residual_rms_m']:.3g} m = {r['residual_over_noise']:.2f} x the sensor's noise level "
             f"({r['noise_level_m']:.3g} m); residual PSD peak {r['psd_peak_over_white']:.3g} x white at "
             f"{r['psd_peak_hz']:.4g} Hz"]
    c = res.report["closed_loop"]
    if c:
        lines.append(f"closed loop ({c['gains']}): tracking error RMS logged {c['error_rms_logged_m']:.3g} m, simulated "
                     f"{c['error_rms_simulated_m']:.3g} m; u RMS logged {c['u_rms_logged']:.4g}, simulated "
                     f"{c['u_rms_simulated']:.4g}; u fit {c['u_fit_percent']:.2f} %")
    lines += [f"warning: {w}" for w in res.report["warnings"]]
    return "\n".join(lines)
