"""`python -m monitor.sim.truth_diff`: which arrays of two same-spec datasets differ, and how the truth moved."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.sim.impacts import ImpactSpec, save_dataset, simulate_impacts
from monitor.sim.truth_diff import compare, main


@pytest.fixture(scope="module")
def impacts():  # type: ignore[no-untyped-def]
    specs = [ImpactSpec("planar_foot", "quartz_sand", 0.0, 0.0, 0.1 + 0.02 * i, 40.0) for i in range(3)]
    return simulate_impacts(specs, seed=4)


def _saved(tmp_path, impacts):  # type: ignore[no-untyped-def]
    """``old/nm.npz`` of the impacts, an empty ``new/``, and the arrays of the saved dataset."""
    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir()
    new.mkdir()
    save_dataset(old / "nm.npz", impacts)
    with np.load(old / "nm.npz") as z:
        return old, new, {k: z[k] for k in z.files}


def test_reports_the_moved_truth_and_the_identical_arrays(tmp_path, impacts, capsys) -> None:
    old, new, arrays = _saved(tmp_path, impacts)
    n_arrays = len(arrays)
    arrays["meta_d2_m"] = arrays["meta_d2_m"] + np.array([0.0, 2e-3, 1e-4])  # two moved, one by > 0.5 mm
    np.savez(new / "nm.npz", **arrays)
    lines = compare(old, new)
    assert lines[0] == f"== nm: 3 impacts; identical arrays: {n_arrays - 1} of {n_arrays}"
    assert lines[1] == "   differ: meta_d2_m"
    assert lines[2] == "   D2: moved on 2, by > 0.5 mm on 1, largest 2.000 mm"
    assert "moved   2, > 0.5 mm   1, mean +0.700 mm" in lines[3]
    assert len(lines) == 4  # D1 and H did not move
    assert main([str(old), str(new)]) == 0
    assert "D2: moved on 2" in capsys.readouterr().out


def test_refuses_other_impacts_and_empty_directories(tmp_path, impacts) -> None:
    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir()
    new.mkdir()
    with pytest.raises(ValueError, match="no dataset"):
        compare(old, new)
    save_dataset(old / "nm.npz", impacts)
    save_dataset(new / "nm.npz", impacts[:2])
    with pytest.raises(ValueError, match="same impacts"):
        compare(old, new)
    with pytest.raises(SystemExit):
        main([str(old), str(new)])
    np.savez(new / "nm.npz", ft=np.zeros((3, 6)))  # some other .npz
    with pytest.raises(ValueError, match="not an impact dataset"):
        compare(old, new)


def test_nan_arrays_compare_equal(tmp_path, impacts) -> None:
    old, new, arrays = _saved(tmp_path, impacts)
    arrays["meta_omega_rad_s"] = np.full_like(arrays["meta_omega_rad_s"], np.nan)  # the same NaNs on both sides
    np.savez(old / "nm.npz", **arrays)
    np.savez(new / "nm.npz", **arrays)
    assert compare(old, new)[1] == "   differ: none"
