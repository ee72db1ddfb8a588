"""Named starting points: `paper`, `nominal`, `realistic`.

Each preset is a `Preset(gains, plant, config)`; the reasons for every value are in
docs/model.md ("Presets").
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp

from .controller import ControllerConfig
from .gains import PAPER_GAINS, Gains, make_gains
from .plant import MU0_LITERAL, PlantParams, w_scale_calibrated, w_scale_literal
from .loop import SimConfig

# Table 1 plant (PAPER-NOTES 8).
TABLE1 = dict(m=0.0755, c=0.105, k=2.5, R=17.5, L=27.5e-3, a_hat=31.7, b_hat=12.0, k_hat=100.0,
              L_x=0.01, L_z=0.05, l_y=0.05, mu_f=6.3e-3, mu0=MU0_LITERAL)

# PAPER-NOTES 2: W' keeps the shape of Eq. 9 and is scaled so that its stiffness at y = 0
# equals the nominal model's k = 2.5 N/m (the paper chooses f0 so that f0 ~ f).
MAGNETIC_STIFFNESS = TABLE1["k"]


class Preset(NamedTuple):
    gains: Gains
    plant: PlantParams
    config: SimConfig


def magnetic_w_scale(magnetics: str = "calibrated") -> float:
    """Prefactor of Eq. 9 [m/H]: 'calibrated' (dW'/dy(0) = MAGNETIC_STIFFNESS) or 'literal' (Table 1)."""
    t = TABLE1
    if magnetics == "calibrated":
        return w_scale_calibrated(MAGNETIC_STIFFNESS, t["a_hat"], t["b_hat"], t["k_hat"], t["l_y"])
    if magnetics == "literal":
        return w_scale_literal(t["L_x"], t["L_z"], t["mu0"], t["mu_f"])
    raise ValueError(f"magnetics = '{magnetics}' is unknown (allowed: calibrated, literal)")


def plant_params(magnetics: str = "calibrated", **overrides) -> PlantParams:
    """Table 1 plant with all beyond-paper effects off; `overrides` set any field by name.

    magnetics: 'calibrated' (W' stiffness at 0 = MAGNETIC_STIFFNESS) or 'literal' (Eq. 9 as printed).
    """
    t = TABLE1
    w = magnetic_w_scale(magnetics)
    values = dict(m=t["m"], c=t["c"], R=t["R"], L=t["L"], a_hat=t["a_hat"], b_hat=t["b_hat"], k_hat=t["k_hat"],
                  l_y=t["l_y"], w_scale=w, k_spring=t["k"], ripple_amp=0.0, ripple_pitch=0.01, ripple_phase=0.0,
                  coulomb=0.0, coulomb_v=1e-4, cable_k=0.0, dist_const=0.0, dist_amp=0.0, dist_freq=0.0, u_max=math.inf,
                  noise_std=0.0, quantum=0.0, delay=0.0)
    for k, v in overrides.items():
        if k not in values:
            raise ValueError(f"unknown plant parameter '{k}' (known: {', '.join(PlantParams._fields)})")
        values[k] = v
    return PlantParams(**{k: jnp.asarray(float(values[k]), jnp.float64) for k in PlantParams._fields})


def paper() -> Preset:
    """Table 1 gains and plant, Eq. 45 reference for 2 s, 10 kHz, the consistent surface."""
    return Preset(make_gains(**PAPER_GAINS), plant_params(), SimConfig())


def nominal() -> Preset:
    """The plant is exactly m y'' = f0(y, y') + f_u with an ideal force actuator, so Delta = 0."""
    cfg = SimConfig(controller=ControllerConfig(force_to_voltage="none"), force_actuator=True)
    return Preset(make_gains(**PAPER_GAINS), plant_params(), cfg)


# realistic: what a real stage adds (reasons in docs/model.md, "Presets / realistic").
REALISTIC_PLANT = dict(
    m=0.0755 * 1.03, c=0.105 * 1.2, R=17.5 * 1.04, L=27.5e-3 * 0.95, a_hat=31.7 * 0.98, b_hat=12.0 * 1.05,
    k_hat=100.0 * 1.02, ripple_amp=2e-4, ripple_pitch=5e-3, ripple_phase=0.3, coulomb=5e-5, coulomb_v=1e-4,
    u_max=10.0, noise_std=2e-9, quantum=1e-9, delay=1.0)
# The magnetic spring's stiffness dW'/dy(0) is 20 % above the nominal k. The scale is calibrated
# against the perturbed a_hat, b_hat, k_hat: the bracket's slope at 0 is a difference of two large
# terms, so scaling the nominal calibration by 1.2 instead gave +70 % (4.24 N/m; issue 14 item 1).
REALISTIC_STIFFNESS_ERROR = 1.2


def realistic() -> Preset:
    t = REALISTIC_PLANT
    w = w_scale_calibrated(REALISTIC_STIFFNESS_ERROR * MAGNETIC_STIFFNESS, t["a_hat"], t["b_hat"], t["k_hat"],
                           TABLE1["l_y"])
    return Preset(make_gains(**PAPER_GAINS), plant_params(**REALISTIC_PLANT, w_scale=w), SimConfig(max_delay=1))


# disturbed: a stage whose uncertainty dominates (issue 16; reasons in docs/model.md, "Presets / disturbed")
# the peak force the driver can give, Phi u_max / R = 31.7 N/A x 10 V / 17.5 ohm = 18.1 N; an iron-core
# motor's cogging is a few per cent of it: 2 %
PEAK_FORCE = TABLE1["a_hat"] * 10.0 / TABLE1["R"]
DISTURBED_PLANT = dict(
    REALISTIC_PLANT, m=0.0755 * 1.3, c=0.105 * 2.0, ripple_amp=0.02 * PEAK_FORCE, ripple_pitch=2e-3,
    ripple_phase=0.3, coulomb=3e-4, coulomb_v=1e-4, cable_k=5.0)
DISTURBED_STIFFNESS_ERROR = 4.0  # W' stiffness 4 x the nominal k


def disturbed() -> Preset:
    t = DISTURBED_PLANT
    w = w_scale_calibrated(DISTURBED_STIFFNESS_ERROR * MAGNETIC_STIFFNESS, t["a_hat"], t["b_hat"], t["k_hat"],
                           TABLE1["l_y"])
    return Preset(make_gains(**PAPER_GAINS), plant_params(**DISTURBED_PLANT, w_scale=w), SimConfig(max_delay=1))


PRESETS = {"paper": paper, "nominal": nominal, "realistic": realistic, "disturbed": disturbed}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"preset '{name}' is unknown (allowed: {', '.join(PRESETS)})")
    return PRESETS[name]()


def with_controller(preset: Preset, **changes) -> Preset:
    cfg = preset.config
    return preset._replace(config=dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, **changes)))
