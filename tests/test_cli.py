"""The command line: help, errors for bad input, a tiny render, the experiment runner."""

import numpy as np
import pytest

from mcrender import cli, image


def test_help_documents_every_render_option(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["render", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for option in ("--integrator", "--spp", "--resolution", "--max-depth", "--seed", "--out"):
        assert option in out


def test_bad_arguments_are_refused_with_a_message(capsys, tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["render", "--resolution", "12by7"])
    assert "256x256" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no such scene"):
        cli.main(["render", str(tmp_path / "missing.obj")])
    assert cli.main(["experiment", "no-such-study"]) == 2


def test_tiny_render_writes_png_and_exr(tmp_path, capsys):
    out = tmp_path / "ao.png"
    code = cli.main(
        [
            "render",
            "--integrator",
            "ao",
            "--resolution",
            "8x6",
            "--spp",
            "2",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    exr = image.read_exr(tmp_path / "ao.exr")
    assert exr.shape == (6, 8, 3) and np.all(np.isfinite(exr))
    assert np.all((exr >= 0) & (exr <= 1)) and exr.max() > 0  # cosine AO lies in [0, 1]
    assert out.stat().st_size > 0
    assert "8x6, 2 spp, ao" in capsys.readouterr().out


def test_experiment_list_names_the_studies(capsys):
    assert cli.main(["experiment", "list"]) == 0
    names = capsys.readouterr().out.split()
    assert "mc_1d" in names and "ao_estimators" in names
