"""Issue 30's done-when over every hidden set of the recovery study (slow: about 3 minutes a
set; ``pytest -m slow tests/test_identify_recovery.py``; the same as
``python -m pneuarm.study.recovery --sets 21 --closed-loop``): each determined parameter
within its tolerance and the identified plant's closed-loop results (1 Hz sine RMSE with PID and MPC v1, the
impedance experiment's stiffness) within 10 % of the hidden plant's."""

import pytest

from pneuarm.study.recovery import (
    CLOSED_LOOP_TOLERANCE,
    TOLERANCE,
    case_doc,
    closed_loop,
    hidden_keys,
    identified_keys,
    run_case,
)

SETS = 21


@pytest.mark.slow
@pytest.mark.parametrize("index", range(SETS))
def test_recovery_set(index):
    case = case_doc(run_case(index))
    for name, tol in TOLERANCE.items():
        if name not in case["undetermined"]:
            assert abs(case["errors"][name]) <= tol, (name, case["errors"][name])
    for row in closed_loop(hidden_keys(case["hidden"]), identified_keys(case)):
        assert abs(row["relative_difference"]) <= CLOSED_LOOP_TOLERANCE, row
