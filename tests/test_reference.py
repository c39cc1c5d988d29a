"""The learners compute what they computed when tests/fixtures/reference_run.json was written
(tests/reference_run.py): the same losses per epoch and the same parameters at the end, to 1e-4."""
import json

import numpy as np
import pytest

import reference_run

REFERENCE = json.loads(reference_run.FIXTURE.read_text())
TOLERANCE = 1e-4


@pytest.mark.parametrize("name", sorted(REFERENCE["runs"]))
def test_same_numbers_as_the_reference(name):
    if reference_run.versions() != {"jax": REFERENCE["jax"], "jaxlib": REFERENCE["jaxlib"]}:
        pytest.skip(f"the reference was written with jax {REFERENCE['jax']} / jaxlib {REFERENCE['jaxlib']}, "
                    f"this is {reference_run.versions()}: rounding may differ")
    want, got = REFERENCE["runs"][name], reference_run.all_runs([name])[name]
    assert got["metrics"].keys() == want["metrics"].keys()
    for key, values in want["metrics"].items():
        w = np.array([np.nan if v is None else v for v in values])
        g = np.array([np.nan if v is None else v for v in got["metrics"][key]])
        np.testing.assert_allclose(g, w, rtol=TOLERANCE, atol=1e-6, err_msg=f"{name}: {key} per epoch")
    assert got["leaves"].keys() == want["leaves"].keys()
    for leaf, (w_sum, w_norm) in want["leaves"].items():
        g_sum, g_norm = got["leaves"][leaf]
        np.testing.assert_allclose([g_sum, g_norm], [w_sum, w_norm], rtol=TOLERANCE, atol=TOLERANCE,
                                   err_msg=f"{name}: the sum and norm of {leaf}")
