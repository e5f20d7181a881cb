"""CLI: the phantom commands print the tables; --help works everywhere; errors are one clear line."""

import subprocess
import sys

import pytest

from skinoptics.cli import build_parser, main


def test_phantoms_lists_builtins(capsys):
    assert main(["phantoms"]) == 0
    out = capsys.readouterr().out
    assert "vct-derma-model2" in out and "fitzpatrick-vi" in out


def test_phantom_show_prints_table2(capsys):
    assert main(["phantom", "show", "vct-derma-model2", "--wavelength", "600"]) == 0
    out = capsys.readouterr().out
    lines = {
        l.split()[0]: l.split()
        for l in out.splitlines()
        if l
        and l.split()[0]
        in (
            "stratum_corneum",
            "living_epidermis",
            "papillary_dermis",
            "upper_blood_net_dermis",
            "dermis",
            "deep_blood_net_dermis",
            "lesion",
        )
    }
    # thickness [µm], mus, mua, g, n of Table 2
    assert lines["stratum_corneum"][1:6] == ["20.0", "100", "0.02", "0.900", "1.530"]
    assert lines["dermis"][1:6] == ["1500.0", "20", "0.07", "0.760", "1.400"]
    assert lines["deep_blood_net_dermis"][1:6] == ["170.0", "35", "0.1", "0.950", "1.390"]
    assert lines["lesion"][1] == "1000.0" and lines["lesion"][5] == "1.700"


def test_phantom_show_csv(capsys):
    assert main(["phantom", "show", "vct-derma-model1", "--format", "csv", "--no-lesion"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[2].startswith("layer,thickness_um") and len(out) == 3 + 6


def test_bad_phantom_is_one_line_error(capsys):
    assert main(["phantom", "show", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "vct-derma-model2" in err


@pytest.mark.parametrize(
    "argv", [["--help"], ["phantoms", "--help"], ["phantom", "--help"], ["phantom", "show", "--help"]]
)
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_console_script_runs():
    out = subprocess.run(
        [sys.executable, "-m", "skinoptics.cli", "phantoms"], capture_output=True, text=True, check=True
    )
    assert "vct-derma-model1" in out.stdout


def test_a_command_module_that_fails_to_import_is_a_loud_error(monkeypatch):
    import skinoptics.cli as cli

    monkeypatch.setattr(cli, "COMMAND_MODULES", cli.COMMAND_MODULES + ("skinoptics.experiments.no_such_command",))
    with pytest.raises(cli.CommandImportError, match=r"skinoptics\.experiments\.no_such_command.*ModuleNotFoundError"):
        cli.build_parser()


def test_every_listed_command_is_registered():
    import skinoptics.cli as cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    expected = {"sweep", "render", "validate", "compare", "fit", "bench"}
    assert expected <= set(sub.choices), sorted(expected - set(sub.choices))


def test_import_and_help_load_no_heavy_dependency():
    # `import skinoptics` and building the CLI parser (what `skinoptics --help` does) must not import torch,
    # colour-science or matplotlib: they are imported inside the functions that need them (fast CLI start).
    code = (
        "import sys, skinoptics, skinoptics.cli; skinoptics.cli.build_parser(); "
        "print(','.join(m for m in ('torch', 'colour', 'matplotlib', 'kornia') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"imported at CLI start: {out}"
