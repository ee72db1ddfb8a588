"""`jaxslider simulate` through `jaxslider.cli.main`: the saved signals, and one-line refusals."""
import re

import numpy as np
import pytest

from jaxslider.cli import main

SIGNALS = ("t", "r", "y", "y_ideal", "y_meas", "u", "f_u", "delta", "delta_hat", "s", "sigma", "gamma")


def test_simulate_writes_npz_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "run.npz", tmp_path / "fig.png"
    rc = main(["simulate", "--preset", "paper", "--duration", "0.05", "--out", str(out), "--plot", str(plot)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "Traceback" not in captured.out + captured.err
    data = np.load(out)
    n = 500  # 0.05 s at the paper preset's 10 kHz
    for name in SIGNALS:
        assert name in data.files, name
        assert data[name].shape == (n,), name
        assert np.all(np.isfinite(data[name])), name
    t = data["t"]
    np.testing.assert_allclose(t, np.arange(n) * 1e-4, rtol=0, atol=1e-15)
    np.testing.assert_allclose(data["r"], 1e-3 * (1 - np.cos(4 * np.pi * t)), rtol=0, atol=1e-16)  # Eq. 45
    assert np.max(np.abs(data["y"][1:] - data["r"][1:])) <= 1e-6
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("setting,pattern", [
    ("foo=1", r"\bfoo\b"),  # unknown name
    ("K1=abc", r"\bK1\b.*abc"),  # not a number
    ("gamma1=1.5", r"\bgamma1\b"),  # outside (0, 1]
    ("plant.m=-1", r"\bplant[. ]m\b"),  # outside (0, inf)
    ("m=1", r"\bm\b.*plant\.m.*controller\.m|\bm\b.*controller\.m.*plant\.m"),  # ambiguous
    ("reference.kind=zigzag", r"reference kind 'zigzag' is unknown"),
    ("reference.freq=-1", r"freq"),
    ("reference.amplitude=nan", r"reference amplitude = nan must be finite"),
])
def test_bad_set_is_refused(tmp_path, capsys, setting, pattern):
    out = tmp_path / "never.npz"
    rc = main(["simulate", "--preset", "paper", "--duration", "0.05", "--out", str(out), "--set", setting])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert re.search(pattern, lines[0]), lines[0]
    assert "Traceback" not in captured.out + captured.err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary left behind either


def test_reference_is_set_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "run.npz"
    rc = main(["simulate", "--preset", "paper", "--duration", "0.05", "--out", str(out), "--set", "reference.kind=sine",
               "--set", "reference.amplitude=5e-4", "--set", "reference.freq=3", "--set", "reference.offset=1e-4"])
    assert rc == 0, capsys.readouterr().err
    data = np.load(out)
    np.testing.assert_allclose(data["r"], 1e-4 + 5e-4 * np.sin(2 * np.pi * 3 * data["t"]), rtol=0, atol=1e-16)


def test_bad_out_suffix_is_refused(tmp_path, capsys):
    out = tmp_path / "run.txt"
    rc = main(["simulate", "--duration", "0.05", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 2 and len(captured.err.strip().splitlines()) == 1 and "run.txt" in captured.err
    assert not out.exists()


def test_diverging_run_reports_and_writes_nothing(tmp_path, capsys):
    # dt = 2 ms is far too slow for the -3500 rad/s error pole: the loop blows up to inf.
    out = tmp_path / "never.npz"
    rc = main(["simulate", "--preset", "nominal", "--dt", "2e-3", "--duration", "1", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 1
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and re.search(r"signal '\w+' is not finite at t = [0-9.e+-]+ s", lines[0]), captured.err
    assert "Traceback" not in captured.out + captured.err
    assert not out.exists()
