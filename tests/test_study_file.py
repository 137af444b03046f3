"""The study file's modules: the draws of its distributions (mpfc.files.sampling), the public names
by concept and in one import, and what importing the studies engine loads."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mpfc.files.sampling import SAMPLINGS, Distribution, draw


def test_draws_have_one_column_per_distribution_and_follow_the_seed():
    dists = [Distribution("uniform", 2.0, 3.0), Distribution("normal", -1.0, 0.5), Distribution("lognormal", 0.0, 0.25)]
    for sampling in SAMPLINGS:
        d = draw(dists, 64, seed=3, sampling=sampling)
        assert d.shape == (64, 3)
        assert np.all((d[:, 0] >= 2.0) & (d[:, 0] <= 3.0)) and np.all(d[:, 2] > 0)
        np.testing.assert_array_equal(d, draw(dists, 64, seed=3, sampling=sampling))  # the seed fixes them
        assert not np.array_equal(d, draw(dists, 64, seed=4, sampling=sampling))
    assert draw([], 5, seed=0, sampling="sobol").shape == (5, 0)


def test_draws_have_the_distributions_moments():
    d = draw([Distribution("normal", -1.0, 0.5), Distribution("lognormal", 0.0, 0.25)], 4096, seed=0, sampling="sobol")
    # Sobol points: measured errors 3.1e-5 (mean), 1.1e-4 (std, relative), 3.7e-5 (log mean) and 6.7e-5
    # (median, relative); independent random draws of the same size are off by ~2e-3
    assert d[:, 0].mean() == pytest.approx(-1.0, abs=1e-4) and d[:, 0].std() == pytest.approx(0.5, rel=4e-4)
    assert np.log(d[:, 1]).mean() == pytest.approx(0.0, abs=1e-4)
    assert np.median(d[:, 1]) == pytest.approx(1.0, rel=2e-4)  # exp(mu)


def test_latin_hypercube_draws_one_point_per_stratum():
    d = draw([Distribution("uniform", 0.0, 1.0)], 10, seed=1, sampling="lhs")
    assert sorted(np.floor(d[:, 0] * 10).astype(int).tolist()) == list(range(10))


def test_the_public_names_are_one_object_by_concept_and_in_one_import():
    import mpfc.studies
    from mpfc.files import study_file
    from mpfc.studies import directory, report, run, store, study

    assert sorted(mpfc.studies.__all__) == sorted(mpfc.studies._HOMES) == sorted(study.__all__)
    for name in mpfc.studies.__all__:
        assert getattr(study, name) is getattr(mpfc.studies, name), name
    assert study.Study is study_file.Study and study.Distribution is Distribution
    assert study.sweep is directory.sweep and study.run_cases is run.run_cases
    assert study.summarize is report.summarize and study.RUN_STATUSES is store.RUN_STATUSES


def test_importing_the_studies_engine_loads_neither_scipy_pyarrow_dask_nor_matplotlib():
    code = ("import sys, mpfc.studies; print(*(m in sys.modules for m in "
            "('scipy', 'pyarrow', 'dask', 'matplotlib', 'tqdm')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False"] * 5  # a worker process imports it: what a run needs is imported when it runs
    code = "import sys, mpfc.studies.worker; print(sorted(m for m in sys.modules if m.startswith('mpfc.studies')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "['mpfc.studies', 'mpfc.studies.worker']"  # a worker loads neither executors, store nor report
