"""Table 1 of Crawley & O'Donnell (1987), reproduced and beaten."""

import pytest

from forcestate.studies.table1 import PAPER_RMS_PERCENT, PAPER_TABLE1, table1_study

# floors of the issue: RMS error of K within 0.05 %, B within 0.5 %, K3 within 0.2 %
FLOORS_PERCENT = {"k": 0.05, "b": 0.5, "k3": 0.2}


@pytest.mark.parametrize("estimator", ["observer", "smoother"])
def test_table1_floors_through_the_estimation_filter(estimator):
    # the paper's observer and the Kalman/RTS smoother, both from force, a and x only
    result = table1_study(estimator=estimator)
    assert result.estimator == estimator
    assert len(result.rows) == len(PAPER_TABLE1) == 8
    rms = dict(zip(("k", "b", "k3"), result.rms_error_percent, strict=True))
    for name, floor in FLOORS_PERCENT.items():
        assert rms[name] <= floor, f"RMS error of {name} is {rms[name]:.4f} % > {floor} %"
    paper = dict(zip(("k", "b", "k3"), PAPER_RMS_PERCENT, strict=True))
    for name in rms:
        assert rms[name] < paper[name], f"{name} does not beat the paper's {paper[name]} %"
    assert "Table 1" in result.summary()
