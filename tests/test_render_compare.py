"""The image comparator: OpenImageIO's three-threshold rule, PSNR, failure files, CLI."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from render.compare import compare
from render.images import read_image, write_image


def textured(h=60, w=80, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([np.sin(xx / 5.0), np.cos(yy / 7.0), np.sin((xx + yy) / 9.0)], axis=2) * 0.4 + 0.5
    return np.clip(img + rng.normal(0, 0.02, img.shape), 0, 1).astype(np.float32)


def test_identical_images_pass_with_infinite_psnr():
    img = textured()
    r = compare(img, img)
    assert r.passed and not r.warned and r.n_fail == 0 and r.max_error == 0 and r.psnr == math.inf
    assert "PASS" in r.message


def test_shifted_image_fails_and_writes_actual_reference_diff(tmp_path):
    img = textured()
    shifted = np.roll(img, 3, axis=1)
    r = compare(shifted, img, diff_dir=tmp_path, name="shift")
    assert not r.passed and r.fail_percent > 1.0
    assert set(r.files) == {"actual", "reference", "diff"}
    for p in r.files.values():
        assert p.is_file() and str(p) in r.message
    diff, _ = read_image(r.files["diff"])
    expect = np.clip(np.abs(shifted - img) * 10, 0, 1)
    np.testing.assert_allclose(diff, expect, atol=1 / 255 + 1e-6)


def test_one_changed_pixel_is_within_tolerance_unless_hardfail():
    img = textured()
    one = img.copy()
    one[10, 20] = 1.0 - one[10, 20]
    r = compare(one, img)
    assert r.passed and r.n_fail == 1 and r.max_pixel == (20, 10)
    assert not compare(one, img, hardfail=0.05).passed
    assert not compare(one, img, failpercent=0.0).passed


def test_size_and_channel_mismatch_fail_with_a_clear_message(tmp_path):
    img = textured()
    r = compare(img[:-1], img, diff_dir=tmp_path, name="size")
    assert not r.passed and "size mismatch" in r.message and "80x59" in r.message and "80x60" in r.message
    assert r.files["actual"].is_file() and "diff" not in r.files
    r = compare(img[..., :1], img)
    assert not r.passed and "channel mismatch" in r.message


def test_psnr_of_a_uniform_offset_is_closed_form():
    img = np.full((20, 30, 3), 0.5, np.float32)
    r = compare(img + 0.1, img)
    assert r.psnr == pytest.approx(20 * math.log10(1 / 0.1), abs=1e-3)
    assert r.mean_error == pytest.approx(0.1, abs=1e-6) and not r.passed


def test_files_and_uint8_arrays_compare_alike(tmp_path):
    img = (textured() * 255).round().astype(np.uint8)
    p = write_image(tmp_path / "a.png", img)
    assert compare(p, img).max_error < 1e-6  # OpenImageIO and x/255 differ in the last bit


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.2), st.floats(0.0, 100.0))
def test_failing_pixel_count_agrees_with_numpy(seed, fail, failpercent):
    rng = np.random.default_rng(seed)
    a = rng.random((12, 16, 3)).astype(np.float32)
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, 1).astype(np.float32)
    r = compare(a, b, fail=fail, failpercent=failpercent)
    n_fail = int((np.abs(a - b).max(axis=2) > fail).sum())
    assert r.n_fail == n_fail
    assert r.passed == (100.0 * n_fail / (12 * 16) <= failpercent)


def test_bad_thresholds_are_rejected():
    with pytest.raises(ValueError, match="non-negative"):
        compare(textured(), textured(), failpercent=120)


def test_compare_command_exit_status(tmp_path, capsys):
    from mhvcsp.cli import main

    img = (textured() * 255).astype(np.uint8)
    a = write_image(tmp_path / "a.png", img)
    b = write_image(tmp_path / "b.png", np.roll(img, 4, axis=0))
    assert main(["compare", str(a), str(a)]) == 0
    assert "PASS" in capsys.readouterr().out
    assert main(["compare", str(a), str(b)]) == 1
    assert "FAIL" in capsys.readouterr().out
    assert main(["compare", str(a), str(b), "--failpercent", "100"]) == 0
    assert main(["compare", str(tmp_path / "missing.png"), str(a)]) != 0
    assert "does not exist" in capsys.readouterr().err
