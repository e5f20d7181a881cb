"""Solver labels (issue 14): each user-selectable solver meets its bar on the MCML dev set or is labelled so.

The dev-set error is recomputed here from the 20 external MCML stacks (../shared/data/reference, skipped when
absent) and compared with the numbers and labels recorded in :mod:`skinoptics.solvers.labels`: the label must
follow from the bar, and the recorded numbers must be the measured ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from skinoptics.solvers import METHODS, reflectance
from skinoptics.solvers.labels import BELOW, COMPARISON, MEETS, SOLVER_LABELS, comparison_only, label_text

from helpers import load_mcml_dev, mcml_case_props, registry_solvers

# the Kubelka-Munk fast modes: the "below bar" exception is the most accurate of them (the default image solver)
FAST = ("km", "km-calibrated")


def dev_errors(shared_dir, method):
    cases = load_mcml_dev(shared_dir)
    rel = []
    for c in cases:
        r = reflectance(mcml_case_props(c), method, "collimated")
        rel.append(abs(float(r.diffuse) / c["diffuse_reflectance"] - 1.0))
    a = np.array(rel)
    return float(np.median(a)), float(np.percentile(a, 95))


def test_every_method_has_a_label():
    assert set(METHODS) == set(SOLVER_LABELS)


@pytest.mark.parametrize("method", registry_solvers(only=lambda s: not s.comparison_only))
def test_label_follows_from_the_measured_dev_set_error(shared_dir, method):
    lab = SOLVER_LABELS[method]
    med, p95 = dev_errors(shared_dir, method)
    # the recorded numbers are the measured ones (same code, same data: only rounding to 4 digits differs)
    assert med == pytest.approx(lab.dev_median, abs=6e-4) and p95 == pytest.approx(lab.dev_p95, abs=6e-4), (
        f"{method}: measured {med:.4f}/{p95:.4f}, recorded {lab.dev_median}/{lab.dev_p95}"
    )
    meets = med <= lab.bar_median and p95 <= lab.bar_p95
    if meets:
        assert lab.status == MEETS
    else:
        assert lab.status in (COMPARISON, BELOW), f"{method} misses its bar but is labelled {lab.status!r}"
    if lab.status == BELOW:
        # the one allowed exception: the most accurate fast mode (the default) is kept, labelled with its numbers
        others = [dev_errors(shared_dir, m)[0] for m in FAST if m != method]
        assert method in FAST and all(med < o for o in others)


@pytest.mark.slow
def test_adding_doubling_label_follows_from_the_measured_dev_set_error(shared_dir):
    lab = SOLVER_LABELS["adding-doubling"]
    med, p95 = dev_errors(shared_dir, "adding-doubling")
    assert med == pytest.approx(lab.dev_median, abs=6e-4) and p95 == pytest.approx(lab.dev_p95, abs=6e-4)
    assert (med <= lab.bar_median and p95 <= lab.bar_p95) == (lab.status == MEETS)


def test_diffusion_and_star_km_are_comparison_only_and_say_so():
    # recorded dev-set errors: diffusion 10.6 %/53 %, km 12.8 %/85 %, against 5 %/15 % and 2 %/5 %
    assert comparison_only("diffusion") and comparison_only("km")
    assert not comparison_only("km-calibrated") and not comparison_only("adding-doubling")
    assert not comparison_only("adding-table")
    assert "comparison only" in label_text("diffusion")
    assert "%" not in label_text("diffusion")  # safe in argparse help


@pytest.mark.parametrize("command", ["render", "sweep", "fit"])
def test_cli_help_labels_the_solvers(command, capsys):
    from skinoptics.cli import build_parser
    from skinoptics.solvers import image_solvers

    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())
    # every solver the command offers carries its label with the recorded numbers
    for m in image_solvers():
        status = SOLVER_LABELS[m].status
        assert f"[{status} (MCML dev-set Rd error" in out, (command, m)
    assert out.count("[comparison only (MCML dev-set") == sum(comparison_only(m) for m in image_solvers())


def test_adding_table_meets_the_fast_bar_on_the_dev_set(shared_dir):
    # issue 14: the best fast mode within 2 % median / 5 % p95 on the MCML dev stacks (recorded 0.42 %/2.63 %)
    med, p95 = dev_errors(shared_dir, "adding-table")
    assert med <= 0.02 and p95 <= 0.05, (med, p95)
    assert SOLVER_LABELS["adding-table"].status == MEETS
