"""`analyse` subcommand: arguments, printed table, verdict, JSON file and exit status."""

import argparse
import json
import re

import numpy as np
import pytest

from groundstation import config
from groundstation.analysis import cli
from groundstation.analysis.near_hover import analyse

UNSTABLE_CASCADE = ["controller.attitude_time_constant_s=1.0", "controller.position_time_constant_s=0.3"]


def parse(argv):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_arguments_default_to_x_without_json():
    args = parse([])
    assert args.axis == "x" and args.json is None
    with pytest.raises(SystemExit):
        parse(["--axis", "y"])


@pytest.mark.parametrize("axis", ["x", "z"])
def test_defaults_print_the_table_and_the_verdict(axis, capsys):
    assert cli.run(parse(["--axis", axis]), config.load()) == 0
    out = capsys.readouterr().out
    for label in ("controller (A+BK1)", "admittance (A_ad)", "filter (A_K−LC_K)", "closed loop (A_CL)",
                  "marginal (integrator)", "A_CL eigenvalue", "construction check"):
        assert label in out
    verdict = out.strip().splitlines()[-1]
    assert verdict.startswith("separation holds: mismatch ") and verdict.endswith(" relative")
    assert float(verdict.split()[3]) < 1e-9
    # one table row per eigenvalue of A_CL
    n = len(analyse(config.load(), axis).closed_loop.eigenvalues)
    assert len(re.findall(r"^(?:controller|admittance|filter) +[+-]", out, re.MULTILINE)) == n


def test_unstable_gains_are_reported_and_exit_1(capsys, tmp_path):
    cfg = config.load(None, UNSTABLE_CASCADE)
    path = tmp_path / "unstable.json"
    assert cli.run(parse(["--json", str(path)]), cfg) == 1
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].startswith("UNSTABLE: ")
    assert "controller" in out.strip().splitlines()[-1]
    data = json.loads(path.read_text())
    assert data["unstable"] is True
    assert data["blocks"]["controller"]["stability"] == "unstable"
    assert data["blocks"]["controller"]["slowest_time_constant_s"] is None


@pytest.mark.parametrize("axis", ["x", "z"])
def test_json_file_holds_the_results(axis, tmp_path, capsys):
    path = tmp_path / "analysis.json"
    cfg = config.load()
    assert cli.run(parse(["--axis", axis, "--json", str(path)]), cfg) == 0
    data = json.loads(path.read_text(encoding="utf-8"))
    r = analyse(cfg, axis)
    assert data["axis"] == axis
    assert data["states"] == list(r.plant.state_names)
    assert data["feedforward"] is True and data["force_compensation"] is True
    assert set(data["blocks"]) == {"controller", "admittance", "filter"}
    for spectrum in (*r.blocks, r.closed_loop):
        got = data["closed_loop"] if spectrum.name == "closed loop" else data["blocks"][spectrum.name]
        pairs = np.array(got["eigenvalues"])
        assert pairs.shape == (len(spectrum.eigenvalues), 2)  # [re, im]
        np.testing.assert_array_equal(pairs[:, 0] + 1j * pairs[:, 1], spectrum.eigenvalues)
        assert got["stability"] == spectrum.stability
        assert got["slowest_time_constant_s"] == spectrum.slowest_time_constant_s
        assert got["damping_ratios"] == list(spectrum.damping_ratios)
    assert data["mismatch_rel"] == r.mismatch_rel < 1e-9
    assert data["mismatch_abs_per_s"] == r.mismatch_abs_per_s
    assert data["construction_mismatch_rel"] == r.construction_mismatch_rel
    assert data["separation_holds"] is True and data["unstable"] is False
    assert data["verdict"] == capsys.readouterr().out.strip().splitlines()[-1]


def test_unwritable_json_is_a_one_line_error(tmp_path, capsys):
    assert cli.run(parse(["--json", str(tmp_path / "missing" / "a.json")]), config.load()) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("groundstation: error: cannot write") and "\n" not in err
