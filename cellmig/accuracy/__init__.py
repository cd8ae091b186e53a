"""The error of what a run reports, estimated; and the discretisation that meets a target.

Pure parts (nothing here runs a simulation: cellmig/app/accuracy_runs.py does):
orders (Richardson extrapolation with observed orders, on sampled runs), companions (the
plan of the runs an estimate compares), estimation (the estimate, a pure function of the
sampled runs), choice (the candidate discretisation and its cost model), report (run.json's
record, the log, the warnings).
The method and the measurements behind its constants: docs/accuracy.md.
"""
from cellmig.accuracy.choice import (C_H, C_T, CHOSEN_KEYS, DEFAULT_SCENE_TARGET, NEWTON_FRACTION,  # noqa: F401
                                     Choice, described, estimate_requested, given_keys, grading_span, target_of)
from cellmig.accuracy.estimation import Failed, estimate, finer_time, missing  # noqa: F401
from cellmig.accuracy.companions import DEFAULT_SAMPLES, Plan, companion_key, plan, two_steps_per_interval  # noqa: F401
from cellmig.accuracy.report import record, summary_line, warnings_of  # noqa: F401
from cellmig.accuracy.orders import (PROFILES, QUANTITIES, SERIES, common_order, difference,  # noqa: F401
                                     extrapolated, measure, nominal_orders, one_dimensional, richardson, scales)
