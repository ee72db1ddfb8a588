"""C99 export (issue 4): compiles cleanly, and reproduces the numpy real loop.

Compiled with the system C compiler as `cc -std=c99 -Wall -Werror -O2 ... -lm` and driven by a
small program that reads y_meas (binary doubles) and writes u, the generated controller must give
the numpy controller's commands to 1e-9 relative over whole `paper` and `realistic` runs.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess

import numpy as np
import pytest
import scipy.special

import jaxslider as js
from jaxslider import realtime
from jaxslider.export_c import HEADER_NAME, SOURCE_NAME, c_sources, write_c
from jaxslider.gainsfile import gains_file_dict

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
TOL = 1e-9
CFLAGS = ["-std=c99", "-Wall", "-Werror", "-O2"]

DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include "jaxslider_ctrl.h"

/* driver ctrl|digamma IN OUT: IN and OUT are native binary doubles, one per period */
int main(int argc, char **argv)
{
    static jaxslider_ctrl_t c;
    FILE *fi, *fo;
    double x, y;
    int digamma;
    if (argc != 4)
        return 2;
    digamma = strcmp(argv[1], "digamma") == 0;
    fi = fopen(argv[2], "rb");
    fo = fopen(argv[3], "wb");
    if (!fi || !fo)
        return 3;
    jaxslider_ctrl_init(&c);
    while (fread(&x, sizeof x, 1, fi) == 1) {
        y = digamma ? jaxslider_digamma(x) : jaxslider_ctrl_step(&c, x);
        if (fwrite(&y, sizeof y, 1, fo) != 1)
            return 4;
    }
    fclose(fi);
    return fclose(fo) != 0 ? 5 : 0;
}
"""


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))


def build(tmp_path, obj, tag="ctrl"):
    folder = tmp_path / tag
    write_c(obj, folder, source="test.json")
    (folder / "driver.c").write_text(DRIVER)
    exe = folder / "driver"
    cmd = [CC, *CFLAGS, "-pedantic", "-I", str(folder), str(folder / SOURCE_NAME), str(folder / "driver.c"),
           "-o", str(exe), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, " ".join(cmd) + "\n" + res.stderr
    assert res.stderr == ""  # no warnings at all
    return exe


def run_driver(exe, mode, x, tmp_path):
    xin, xout = tmp_path / f"{mode}.in", tmp_path / f"{mode}.out"
    np.ascontiguousarray(x, dtype=np.float64).tofile(xin)
    subprocess.run([str(exe), mode, str(xin), str(xout)], check=True, timeout=60)
    return np.fromfile(xout, dtype=np.float64)


def preset_obj(preset):
    gains, _, cfg = preset
    return gains_file_dict(gains, cfg.controller, cfg.reference, {"preset": "test"})


@pytest.mark.parametrize("name", ["paper", "realistic"])
def test_whole_run_reproduces_the_numpy_loop(tmp_path, name):
    preset = js.get_preset(name)
    traj = js.simulate(*preset)
    y = np.asarray(traj.y_meas)
    assert y.size == 20000
    obj = preset_obj(preset)
    u_c = run_driver(build(tmp_path, obj), "ctrl", y, tmp_path)
    u_np = realtime.Controller.from_dict(obj).run(y)
    err = rel(u_c, u_np)
    print(f"{name}: C vs numpy {err:.3g}, C vs JAX {rel(u_c, traj.u):.3g} over {y.size} periods")
    assert err <= TOL
    assert rel(u_c, traj.u) <= TOL


@pytest.mark.parametrize("observer", ["dob", "eso"])
def test_new_observers_whole_run_reproduce_the_jax_simulation(tmp_path, observer):
    """The DOB and ESO in the closed loop (a 2 s paper run): C against JAX and numpy."""
    preset = js.get_preset("paper")
    preset = preset._replace(config=dataclasses.replace(preset.config, controller=_ctrl(observer=observer)))
    traj = js.simulate(*preset)
    y = np.asarray(traj.y_meas)
    assert y.size == 20000
    obj = preset_obj(preset)
    u_c = run_driver(build(tmp_path, obj), "ctrl", y, tmp_path)
    u_np = realtime.Controller.from_dict(obj).run(y)
    print(f"{observer}: C vs numpy {rel(u_c, u_np):.3g}, C vs JAX {rel(u_c, traj.u):.3g} over {y.size} periods")
    assert rel(u_c, u_np) <= TOL
    assert rel(u_c, traj.u) <= TOL


def test_a_near_sign_law_agrees_from_the_start(tmp_path):
    """gamma1 = 0.001 (the tuner's lower box bound, reached by a quick tuning run): Eq. 37 is then nearly
    sign(s), so a rounding residue of s (1e-17) becomes a kick of ~K1. Started at rest on the reference,
    s = 0 exactly in the first period, in JAX as in C, and the three loops agree (they differed by 4e-4
    relative when e*'' was a* - r'' and XLA's rounding left s = -7.7e-17)."""
    preset = js.get_preset("realistic")
    preset = preset._replace(gains=preset.gains._replace(gamma1=np.float64(1e-3)),
                             config=dataclasses.replace(preset.config, duration=0.03))
    traj = js.simulate(*preset)
    assert float(traj.s[0]) == 0.0
    y = np.asarray(traj.y_meas)
    obj = preset_obj(preset)
    u_c = run_driver(build(tmp_path, obj), "ctrl", y, tmp_path)
    u_np = realtime.Controller.from_dict(obj).run(y)
    assert rel(u_c, u_np) <= TOL and rel(u_c, traj.u) <= TOL, (rel(u_c, u_np), rel(u_c, traj.u))


def _ctrl(**changes):
    return dataclasses.replace(js.get_preset("paper").config.controller, **changes)


VARIANTS = {
    "filtered": dict(differentiator="filtered"),
    "literal": dict(surface="literal"),
    "static": dict(force_to_voltage="static"),
    "none": dict(force_to_voltage="none"),
    "plant init": dict(ideal_init="plant"),
    "zoh": dict(ideal_model="zoh"),
    "zoh plant init": dict(ideal_model="zoh", ideal_init="plant"),
    "filtered sine": dict(differentiator="filtered"),
    "no compensation": dict(compensation=False),
    "adapt": dict(shape=js.get_preset("paper").config.controller.shape._replace(adapt_sigma=True, adapt_gamma=True)),
    "adapt pooled": dict(shape=js.get_preset("paper").config.controller.shape._replace(adapt_sigma=True, adapt_gamma=True,
                                                                                       statistic="pooled")),
    "normal centres": dict(centres="normal", n_centres=37, centre_seed=5),
    "dob": dict(observer="dob"),
    "eso": dict(observer="eso"),
    "dob filtered": dict(observer="dob", differentiator="filtered"),
}
REFS = {"sine": js.Reference(kind="sine", amplitude=3e-4, offset=1e-4, freq=3.0),
        "scurve": js.Reference(kind="scurve", start=0.2, move_time=0.4, distance=-1e-3)}
VARIANT_REFS = {"filtered sine": REFS["sine"]}  # the filter starts on the ramp of slope -r'(0)


@pytest.fixture(scope="module")
def paper_y():
    return np.asarray(js.simulate(*js.get_preset("paper")).y_meas)


@pytest.mark.parametrize("name", sorted(VARIANTS) + sorted(REFS))
def test_every_branch_reproduces_the_numpy_loop(tmp_path, paper_y, name):
    """Open loop: the paper run's positions fed to each variant (the controller need not be stable)."""
    gains = js.get_preset("paper").gains
    if name.startswith("adapt"):
        gains = gains._replace(eta_gamma=np.float64(100.0))
    cfg = _ctrl(**VARIANTS.get(name, {}))
    ref = REFS.get(name, VARIANT_REFS.get(name, js.Reference()))
    obj = gains_file_dict(gains, cfg, ref, {})
    u_c = run_driver(build(tmp_path, obj), "ctrl", paper_y, tmp_path)
    np_ctrl = realtime.Controller.from_dict(obj)
    u_np = np_ctrl.run(paper_y)
    assert np.all(np.isfinite(u_np))
    assert rel(u_c, u_np) <= TOL, rel(u_c, u_np)
    if name.startswith("adapt"):
        assert np_ctrl.gamma != 2.0  # Eq. 42 moved gamma


def test_digamma_matches_scipy(tmp_path):
    exe = build(tmp_path, preset_obj(js.get_preset("paper")))
    # negative arguments (reflection) at least 0.1 from a pole: nearer, scipy itself is off by ~1e-10
    negative = -(np.arange(0, 21)[:, None] + np.array([0.1, 0.25, 0.5, 0.75, 0.9])).ravel()
    x = np.concatenate([np.logspace(-3, 3, 3001), np.linspace(0.1, 17.0, 2001),  # Eq. 42 uses 1/gamma * (1, 3, 5)
                        negative, [1.4616321449683622]])  # the last: near the positive root
    got = run_driver(exe, "digamma", x, tmp_path)
    want = scipy.special.digamma(x)
    err = np.abs(got - want) / np.maximum(1.0, np.abs(want))
    print(f"digamma: max |C - scipy| / max(1, |psi|) = {err.max():.3g} over {x.size} points")
    assert err.max() <= 1e-13
    poles = run_driver(exe, "digamma", np.array([0.0, -1.0, -7.0]), tmp_path)
    assert np.all(np.isnan(poles))


def test_generated_code_is_self_contained(tmp_path):
    files = c_sources(preset_obj(js.get_preset("paper")), "paper.json")
    src, hdr = files[SOURCE_NAME], files[HEADER_NAME]
    includes = sorted({line.strip() for line in src.splitlines() + hdr.splitlines() if line.startswith("#include")})
    assert includes == ['#include "jaxslider_ctrl.h"', "#include <math.h>"]
    for word in ("malloc", "calloc", "realloc", "free(", "printf", "FILE"):
        assert word not in src, word  # no allocation, no I/O
    assert not re.search(r"^static (?!const )[^(]*[=;\[]", src, re.M)  # no mutable globals
    assert "typedef struct" in hdr and "jaxslider_ctrl_t" in hdr
    assert "void jaxslider_ctrl_init(jaxslider_ctrl_t *c);" in hdr
    assert "double jaxslider_ctrl_step(jaxslider_ctrl_t *c, double y_meas);" in hdr
    # the dictionary is written out as constants, equal to the file's
    ctrl = realtime.Controller.from_dict(preset_obj(js.get_preset("paper")))
    assert f"({float(ctrl.centres[17, 1])!r})" in src
    # a note with a comment terminator cannot break out of the comment
    obj = preset_obj(js.get_preset("paper"))
    obj["provenance"]["preset"] = "x */ int evil; /*"
    assert "x */ int" not in c_sources(obj, "a*/b.json")[SOURCE_NAME]


def test_written_files_are_replaced_atomically(tmp_path):
    obj = preset_obj(js.get_preset("paper"))
    paths = write_c(obj, tmp_path / "out")
    assert sorted(os.path.basename(p) for p in paths) == sorted([HEADER_NAME, SOURCE_NAME])
    again = write_c(obj, tmp_path / "out")
    assert paths == again and sorted(os.listdir(tmp_path / "out")) == sorted([HEADER_NAME, SOURCE_NAME])
