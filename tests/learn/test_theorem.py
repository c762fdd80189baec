"""Theorem 1 check: passes on every study map, fails when the residual is omitted."""

import pytest

from iamx.cli import main
from iamx.learn.distributions import MaskForm
from iamx.learn.theorem import verify_gradients

STUDY = ["4x4", "10x10", "16x16", "24x24"]


def test_theorem_holds_on_every_study_map():
    results = verify_gradients(STUDY, seed=1, tol=1e-9)
    assert [r.map_name for r in results] == STUDY
    for r in results:
        assert r.passed, r
        assert r.max_rel_diff < 1e-12
        # Non-trivial: masking changes the gradient by a sizeable fraction of its scale.
        assert r.max_abs_correction > 0.1 * r.max_abs_grad


def test_theorem_check_fails_without_the_residual_term():
    results = verify_gradients(STUDY, seed=1, tol=1e-9, include_residual=False)
    assert not any(r.passed for r in results)
    assert all(r.max_rel_diff > 1e-2 for r in results)


@pytest.mark.parametrize("form", list(MaskForm))
def test_theorem_holds_for_every_mask_form_and_other_maps(form):
    results = verify_gradients(["6x5", "4x4"], seed=3, form=form, batch_size=8)
    assert all(r.passed for r in results)


def test_cli_entry_point_prints_a_table_and_sets_the_exit_status(capsys):
    assert main(["verify-gradients", "--maps", "4x4", "10x10"]) == 0
    out = capsys.readouterr().out
    assert "4x4" in out and "10x10" in out and "pass" in out
    assert main(["verify-gradients", "--maps", "4x4", "--omit-residual"]) == 1
    assert "FAIL" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "culprit"),
    [
        (["--maps", "four"], "four"),
        (["--form", "weird"], "logit, action, action-paper"),
        (["--tol", "-1"], "--tol -1.0"),
        (["--batch-size", "0"], "--batch-size 0"),
    ],
)
def test_cli_refuses_bad_options_in_one_line_before_computing(capsys, argv, culprit):
    assert main(["verify-gradients", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # refused before any map is checked
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and culprit in lines[0], captured.err
