"""The command line: the demo runs end to end and bad arguments exit with code 2."""

import json
import subprocess
import sys

import pytest

from rattlejax._cli.cli import main


def test_demo_quick_writes_figure_and_summary(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "fig4.png").stat().st_size > 10_000
    assert summary["success"] is True
    # zero mean load, large forcing and the paper's backlash: the gear crosses the gap (the paper's Fig. 4)
    assert summary["impact_class"] in ("single-sided", "double-sided")
    fr = summary["contact_fractions"]
    assert fr["drive_flank"] + fr["gap"] + fr["back_flank"] == pytest.approx(1.0)
    # the strongest line of the response is the first engine order f* = 2 f*_mesh / z1 (paper: 0.00155),
    # within one frequency bin of the record (3 excitation periods saved -> bin = f*_engine / 3)
    spec = summary["spectrum"]
    assert spec["peak_relative_frequency"] == pytest.approx(spec["engine_relative_frequency"], rel=0.34)


def test_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--periods", "1"])
    assert exc.value.code == 2
    assert "--periods" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2


def test_console_script_help():
    res = subprocess.run([sys.executable, "-m", "rattlejax", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "demo" in res.stdout


def test_modes_prints_the_default_frequencies(capsys):
    assert main(["modes"]) == 0
    out = capsys.readouterr().out
    assert "10.000" in out and "470.0" in out and "360.000 Hz" in out


def test_a_study_that_does_not_rattle_says_so(tmp_path, capsys):
    """Issue 12: a heavily loaded, well damped gear keeps its teeth in contact: the study warns (one stderr
    line, ``rattle_warning`` in summary.json) instead of presenting damper numbers as rattle; a rattling one does
    not warn."""
    out = tmp_path / "loaded"
    assert main(["simulate", "paper_fig4", "--quick", "--no-progress", "--out", str(out),
                 "--set", "parameters.mean_force=30.0", "--set", "parameters.zeta=0.1"]) == 0
    err = capsys.readouterr().err
    assert err.count("does not rattle") == 1
    summary = json.loads((out / "summary.json").read_text())
    assert "does not rattle" in summary["rattle_warning"] and summary["metrics"]["rattles"] == 0.0
    out = tmp_path / "rattling"
    assert main(["simulate", "paper_fig4", "--quick", "--no-progress", "--out", str(out)]) == 0
    assert "does not rattle" not in capsys.readouterr().err
    assert "rattle_warning" not in json.loads((out / "summary.json").read_text())


HOST_DEVICES = """
import os, sys, jax
from rattlejax._cli.cli import host_devices
if sys.argv[1] == "late":
    jax.numpy.zeros(1).block_until_ready()  # a backend runs: too late to change its device count
host_devices()
print(jax.local_device_count(), "xla_force_host_platform_device_count=3" in os.environ.get("XLA_FLAGS", ""))
"""


@pytest.mark.parametrize("when, expected", [("early", "3 True"), ("late", "1 False")])
def test_host_devices_splits_the_cpu_before_jax_starts_and_leaves_a_running_backend_alone(when, expected):
    import os

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["RATTLEJAX_HOST_DEVICES"] = "3"
    out = subprocess.run([sys.executable, "-c", HOST_DEVICES, when], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[-2] == expected


def test_reproduce_summary_names_the_impact_classes_as_the_other_commands_do():
    from rattlejax._cli.commands import _class_names

    tree = {"fig4": {"metrics": {"impact_class": 2.0, "rms_dynamic_force": 0.5}},
            "cases": [{"metrics": {"impact_class": 1.0}}], "regime_map": {"impact_class": [[0, 2]]}}
    assert _class_names(tree) == {"fig4": {"metrics": {"impact_class": "double-sided", "rms_dynamic_force": 0.5}},
                                  "cases": [{"metrics": {"impact_class": "single-sided"}}],
                                  "regime_map": {"impact_class": [[0, 2]]}}  # a grid stays numeric
